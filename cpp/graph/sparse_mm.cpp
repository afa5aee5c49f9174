#include "graph/sparse_mm.hpp"

#include <algorithm>
#include <string>

#if defined(__linux__)
#include <sys/mman.h>
#endif

#include "common/parallel.hpp"

namespace pymeshpose {

void advise_huge_pages(const void* data, size_t bytes) {
#if defined(__linux__) && defined(MADV_HUGEPAGE)
  constexpr uintptr_t kHuge = uintptr_t(1) << 21;
  if (bytes < (size_t(4) << 20)) return;
  const uintptr_t begin = (reinterpret_cast<uintptr_t>(data) + kHuge - 1) & ~(kHuge - 1);
  const uintptr_t end = (reinterpret_cast<uintptr_t>(data) + bytes) & ~(kHuge - 1);
  if (end > begin) madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);  // a hint: errors ignored
#else
  (void)data;
  (void)bytes;
#endif
}

template <typename T>
CsrView<T> check_csr(const Array<int64_t>& indptr, const Array<int64_t>& indices, const Array<T>& values,
                     int64_t cols, const char* name) {
  const std::string n(name);
  require(indptr.ndim() == 1 && indptr.shape(0) >= 1,
          n + ": expected indptr of shape (rows + 1,), got " + shape_string(indptr));
  require(indices.ndim() == 1, n + ": expected indices of shape (nnz,), got " + shape_string(indices));
  require(values.ndim() == 1, n + ": expected values of shape (nnz,), got " + shape_string(values));
  CsrView<T> a;
  a.rows = indptr.shape(0) - 1;
  a.cols = cols;
  a.indptr = indptr.data();
  a.indices = indices.data();
  a.values = values.data();
  const int64_t nnz = indices.shape(0);
  require(values.shape(0) == nnz, n + ": expected as many values as indices (" + std::to_string(nnz) + "), got " +
                                      std::to_string(values.shape(0)));
  require(a.indptr[0] == 0, n + ": expected indptr[0] == 0, got " + std::to_string(a.indptr[0]));
  // The message is built only on failure: building it per row cost more than the product itself.
  for (int64_t i = 0; i < a.rows; ++i)
    if (a.indptr[i + 1] < a.indptr[i])
      throw std::invalid_argument(n + ": expected a nondecreasing indptr, got indptr[" + std::to_string(i + 1) +
                                  "] < indptr[" + std::to_string(i) + "]");
  require(a.indptr[a.rows] == nnz, n + ": expected indptr[-1] == nnz == " + std::to_string(nnz) + ", got " +
                                       std::to_string(a.indptr[a.rows]));
  for (int64_t p = 0; p < nnz; ++p)
    if (a.indices[p] < 0 || a.indices[p] >= cols)
      throw std::invalid_argument(n + ": expected column indices in [0, " + std::to_string(cols) + "), got " +
                                  std::to_string(a.indices[p]));
  require(all_finite(a.values, nnz), n + ": expected finite values, got NaN or inf");
  return a;
}

template <typename T>
CsrMatrix<T> transpose(const CsrView<T>& a) {
  CsrMatrix<T> t;
  t.rows = a.cols;
  t.cols = a.rows;
  const int64_t nnz = a.nnz();
  t.indptr.assign(static_cast<size_t>(t.rows + 1), 0);
  t.indices.resize(static_cast<size_t>(nnz));
  t.values.resize(static_cast<size_t>(nnz));
  for (int64_t p = 0; p < nnz; ++p) ++t.indptr[a.indices[p] + 1];
  for (int64_t j = 0; j < t.rows; ++j) t.indptr[j + 1] += t.indptr[j];
  std::vector<int64_t> next(t.indptr.begin(), t.indptr.end() - 1);
  for (int64_t i = 0; i < a.rows; ++i)
    for (int64_t p = a.indptr[i]; p < a.indptr[i + 1]; ++p) {
      const int64_t q = next[a.indices[p]]++;
      t.indices[q] = i;
      t.values[q] = a.values[p];
    }
  return t;
}

template <typename T>
void csr_times_dense(const CsrView<T>& a, const T* x, T* out, int64_t batch, int64_t features, bool accumulate) {
  const int64_t m = a.rows, n = a.cols, f = features;
  const int64_t items = batch * m;
  // Below ~64k multiply-adds a parallel region costs more than it saves.
  const bool parallel = batch * a.nnz() * f > (1 << 16);
#pragma omp parallel for schedule(static) if (parallel)
  for (int64_t r = 0; r < items; ++r) {
    const int64_t b = r / m, i = r % m;
    T* o = out + r * f;
    if (!accumulate) std::fill(o, o + f, T(0));
    const T* xb = x + b * n * f;
    for (int64_t p = a.indptr[i]; p < a.indptr[i + 1]; ++p) {
      const T v = a.values[p];
      const T* xr = xb + a.indices[p] * f;
#pragma omp simd
      for (int64_t c = 0; c < f; ++c) o[c] += v * xr[c];
    }
  }
}

template <typename T>
void sparse_mm_forward(const Array<int64_t>& indptr, const Array<int64_t>& indices, const Array<T>& values,
                       const Array<T>& x, const Array<T>& out) {
  check_shape(x, "x", {-1, -1, -1});
  const int64_t batch = x.shape(0), n = x.shape(1), f = x.shape(2);
  const CsrView<T> a = check_csr(indptr, indices, values, n, "a");
  T* o = out_ptr(out, "out", {batch, a.rows, f});
  advise_huge_pages(o, sizeof(T) * batch * a.rows * f);
  csr_times_dense(a, x.data(), o, batch, f, false);
}

template <typename T>
void sparse_mm_backward(const Array<int64_t>& indptr, const Array<int64_t>& indices, const Array<T>& values,
                        const Array<T>& grad_out, const Array<T>& grad_x) {
  check_shape(grad_x, "grad_x", {-1, -1, -1});
  const int64_t batch = grad_x.shape(0), n = grad_x.shape(1), f = grad_x.shape(2);
  const CsrView<T> a = check_csr(indptr, indices, values, n, "a");
  const T* g = in_ptr(grad_out, "grad_out", {batch, a.rows, f});
  T* gx = out_ptr(grad_x, "grad_x", {batch, n, f});
  advise_huge_pages(gx, sizeof(T) * batch * n * f);
  const CsrMatrix<T> at = transpose(a);
  csr_times_dense(at.view(), g, gx, batch, f, false);
}

#define PYMESHPOSE_INSTANTIATE(T)                                                                                   \
  template CsrView<T> check_csr(const Array<int64_t>&, const Array<int64_t>&, const Array<T>&, int64_t,             \
                                const char*);                                                                      \
  template CsrMatrix<T> transpose(const CsrView<T>&);                                                               \
  template void csr_times_dense(const CsrView<T>&, const T*, T*, int64_t, int64_t, bool);                           \
  template void sparse_mm_forward(const Array<int64_t>&, const Array<int64_t>&, const Array<T>&, const Array<T>&,  \
                                  const Array<T>&);                                                                 \
  template void sparse_mm_backward(const Array<int64_t>&, const Array<int64_t>&, const Array<T>&, const Array<T>&, \
                                   const Array<T>&);
PYMESHPOSE_INSTANTIATE(float)
PYMESHPOSE_INSTANTIATE(double)
#undef PYMESHPOSE_INSTANTIATE

}  // namespace pymeshpose
