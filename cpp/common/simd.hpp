// Run-time choice of the AVX2 + FMA code paths. The wheel is built for baseline x86-64 (SSE2); the
// float hot loops that gain from FMA have a second copy compiled for that target only
// (__attribute__((target("avx2,fma")))), called when the CPU has it. Both copies are tested: the
// test hook allow_simd(false) forces the baseline everywhere.
#pragma once

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#define PYMESHPOSE_X86_SIMD 1
#include <immintrin.h>
#else
#define PYMESHPOSE_X86_SIMD 0
#endif

#include <type_traits>

namespace pymeshpose {

// True when this CPU has AVX2 and FMA and allow_simd has not forbidden them.
bool simd_avx2_fma();

// Test hook: allows (true) or forbids (false) the AVX2/FMA kernels of every op; returns
// simd_avx2_fma() from now on (false on a CPU without them).
bool allow_simd(bool allow);

// Whether the float kernels of T take their AVX2 + FMA copies: T is float and this CPU has them. double,
// and other CPUs, use plain loops and Eigen.
template <typename T>
bool use_simd() {
  return std::is_same<T, float>::value && simd_avx2_fma();
}

}  // namespace pymeshpose
