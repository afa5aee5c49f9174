cmake_minimum_required(VERSION 3.18)
project(pymeshpose LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

option(PYMESHPOSE_NATIVE_ARCH "Tune for the building machine's CPU (-march=native); the wheel is then not portable" OFF)
option(PYMESHPOSE_SANITIZE "Build the core with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)

find_package(Python REQUIRED COMPONENTS Interpreter Development.Module)
# pip's build env puts pybind11 on CMAKE_PREFIX_PATH; a developer build asks the interpreter.
find_package(pybind11 CONFIG QUIET)
if(NOT pybind11_FOUND)
  execute_process(COMMAND "${Python_EXECUTABLE}" -m pybind11 --cmakedir
    OUTPUT_VARIABLE pybind11_DIR OUTPUT_STRIP_TRAILING_WHITESPACE)
  find_package(pybind11 CONFIG REQUIRED)
endif()

# Eigen: a system install when CMake finds one, else the cmeel-eigen wheel (a build requirement).
find_package(Eigen3 3.3 CONFIG QUIET)
if(NOT Eigen3_FOUND)
  execute_process(
    COMMAND "${Python_EXECUTABLE}" -c
      "import os, sys; print(next(p for p in (os.path.join(s, 'cmeel.prefix', 'share', 'eigen3', 'cmake') for s in sys.path) if os.path.isdir(p)))"
    OUTPUT_VARIABLE _cmeel_eigen_dir OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE _cmeel_rc)
  if(NOT _cmeel_rc EQUAL 0)
    message(FATAL_ERROR "Eigen3 not found: install it system-wide or `pip install cmeel-eigen`")
  endif()
  find_package(Eigen3 3.3 CONFIG REQUIRED PATHS "${_cmeel_eigen_dir}" NO_DEFAULT_PATH)
endif()
message(STATUS "Eigen3 ${Eigen3_VERSION} from ${Eigen3_DIR}")

find_package(OpenMP REQUIRED COMPONENTS CXX)

file(GLOB_RECURSE PYMESHPOSE_SOURCES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/cpp/*.cpp")
pybind11_add_module(_core MODULE ${PYMESHPOSE_SOURCES})
target_include_directories(_core PRIVATE "${CMAKE_CURRENT_SOURCE_DIR}/cpp")
target_link_libraries(_core PRIVATE Eigen3::Eigen OpenMP::OpenMP_CXX)
# Eigen's own GEMM threading would nest inside our OpenMP loops; we parallelise explicitly.
target_compile_definitions(_core PRIVATE EIGEN_DONT_PARALLELIZE)
target_compile_options(_core PRIVATE $<$<CONFIG:Release>:-O3> -Wall -Wextra)
# Hot loops start on a 32-byte boundary: with the default (16) an unchanged loop's speed moved with the
# code around it (the 64-wide recursion step: 17% slower after an edit elsewhere in the file).
include(CheckCXXCompilerFlag)
check_cxx_compiler_flag(-falign-loops=32 PYMESHPOSE_HAS_ALIGN_LOOPS)
if(PYMESHPOSE_HAS_ALIGN_LOOPS)
  target_compile_options(_core PRIVATE -falign-loops=32)
endif()

if(PYMESHPOSE_NATIVE_ARCH)
  target_compile_options(_core PRIVATE -march=native)
endif()
if(PYMESHPOSE_SANITIZE)
  target_compile_options(_core PRIVATE -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  target_link_options(_core PRIVATE -fsanitize=address,undefined)
endif()

if(DEFINED SKBUILD)
  install(TARGETS _core LIBRARY DESTINATION pymeshpose)
else()
  # Developer build (cmake -S . -B build): put the module next to the Python sources.
  set_target_properties(_core PROPERTIES LIBRARY_OUTPUT_DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}/pymeshpose")
endif()
