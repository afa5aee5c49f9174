// Shared helpers for kernels that work on numpy buffers (CPU torch tensors reach them through
// `tensor.numpy()`, which shares memory). Kernels are called with the GIL released, so they take
// arrays by const reference (no reference-count changes) and never create Python objects.
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <Eigen/Core>
#include <cstdint>
#include <initializer_list>
#include <sstream>
#include <stdexcept>
#include <string>

namespace pymeshpose {

namespace py = pybind11;

// Row-major, C-contiguous array of exactly T; bindings mark these arguments .noconvert(), so a
// float32 buffer never silently becomes float64 (or an int array a float one).
template <typename T>
using Array = py::array_t<T, py::array::c_style>;

template <typename T>
using RowMatrix = Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
template <typename T>
using MapMatrix = Eigen::Map<RowMatrix<T>>;
template <typename T>
using ConstMapMatrix = Eigen::Map<const RowMatrix<T>>;

// True when no element of data[0, n) is NaN or inf: x * 0 is 0 for finite x and NaN otherwise, so the
// sum is 0 exactly when all are finite. One vectorised pass (a branch per element costs ~4x more).
template <typename T>
bool all_finite(const T* data, int64_t n) {
  T acc = 0;
#pragma omp simd reduction(+ : acc)
  for (int64_t i = 0; i < n; ++i) acc += data[i] * T(0);
  return acc == T(0);
}

inline void require(bool condition, const std::string& message) {
  if (!condition) throw std::invalid_argument(message);
}

// A literal message is turned into a std::string only when the check fails: checks in per-element
// loops would otherwise allocate a string per element.
inline void require(bool condition, const char* message) {
  if (!condition) throw std::invalid_argument(message);
}

inline std::string shape_string(const py::array& a) {
  std::ostringstream s;
  s << "(";
  for (py::ssize_t i = 0; i < a.ndim(); ++i) s << (i ? ", " : "") << a.shape(i);
  if (a.ndim() == 1) s << ",";
  s << ")";
  return s.str();
}

// Checks ndim and every dimension given as >= 0 (-1 means any); throws std::invalid_argument
// (ValueError in Python) naming the argument, the expected and the actual shape.
inline void check_shape(const py::array& a, const char* name, std::initializer_list<py::ssize_t> shape) {
  bool ok = a.ndim() == static_cast<py::ssize_t>(shape.size());
  py::ssize_t i = 0;
  for (auto it = shape.begin(); ok && it != shape.end(); ++it, ++i)
    if (*it >= 0 && a.shape(i) != *it) ok = false;
  if (!ok) {
    std::ostringstream s;
    s << name << ": expected shape (";
    i = 0;
    for (auto d : shape) s << (i++ ? ", " : "") << (d < 0 ? std::string("*") : std::to_string(d));
    if (shape.size() == 1) s << ",";
    s << "), got " << shape_string(a);
    throw std::invalid_argument(s.str());
  }
}

template <typename T>
const T* in_ptr(const Array<T>& a, const char* name, std::initializer_list<py::ssize_t> shape) {
  check_shape(a, name, shape);
  return a.data();
}

template <typename T>
T* out_ptr(const Array<T>& a, const char* name, std::initializer_list<py::ssize_t> shape) {
  check_shape(a, name, shape);
  require(a.writeable(), std::string(name) + ": expected a writeable array");
  // The Python wrapper owns the buffer and hands it over for writing; the const on the handle
  // only avoids a reference-count change without the GIL.
  return const_cast<T*>(a.data());
}

}  // namespace pymeshpose
