// Compressed sparse row (CSR) matrices on numpy buffers, and their product with dense features.
//
// A CSR (M, N) matrix is three arrays: indptr (M + 1,) int64, indices (nnz,) int64, values (nnz,) T;
// row i holds the entries values[p] at columns indices[p] for indptr[i] <= p < indptr[i + 1]. Columns
// within a row need not be sorted and may repeat (repeats add up, as in torch and scipy).
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "common/array.hpp"

namespace pymeshpose {

// Asks the OS to back a large output buffer with transparent huge pages before its first write: on
// some (virtualised) machines faulting in 4 KiB pages costs more than the kernel's arithmetic. A hint
// (madvise on Linux, nothing elsewhere); buffers under 4 MiB are left alone.
void advise_huge_pages(const void* data, size_t bytes);

template <typename T>
struct CsrView {
  int64_t rows = 0;
  int64_t cols = 0;
  const int64_t* indptr = nullptr;
  const int64_t* indices = nullptr;
  const T* values = nullptr;
  int64_t nnz() const { return indptr[rows]; }
};

// An owning CSR matrix (the transpose of a view, built once per call).
template <typename T>
struct CsrMatrix {
  int64_t rows = 0;
  int64_t cols = 0;
  std::vector<int64_t> indptr;
  std::vector<int64_t> indices;
  std::vector<T> values;
  CsrView<T> view() const { return {rows, cols, indptr.data(), indices.data(), values.data()}; }
};

// Checks a CSR matrix with `cols` columns in O(nnz): 1-D arrays, indptr[0] == 0, indptr
// nondecreasing, indptr[rows] == nnz == len(indices) == len(values), 0 <= indices < cols. Throws
// std::invalid_argument naming `name`, so a malformed matrix can never index out of bounds.
template <typename T>
CsrView<T> check_csr(const Array<int64_t>& indptr, const Array<int64_t>& indices, const Array<T>& values,
                     int64_t cols, const char* name);

// A^T as a CSR matrix (a counting sort of the entries by column; entries keep their row order).
template <typename T>
CsrMatrix<T> transpose(const CsrView<T>& a);

// out[b] = A x[b] for every batch item: A (M, N) CSR, x (B, N, F), out (B, M, F), all row-major.
// When `accumulate` is true, out[b] += A x[b] instead. Threads over (item, row) pairs.
template <typename T>
void csr_times_dense(const CsrView<T>& a, const T* x, T* out, int64_t batch, int64_t features, bool accumulate);

// Python entry points. out (B, M, F) = A x with A (M, N) CSR and x (B, N, F).
template <typename T>
void sparse_mm_forward(const Array<int64_t>& indptr, const Array<int64_t>& indices, const Array<T>& values,
                       const Array<T>& x, const Array<T>& out);

// grad_x (B, N, F) = A^T grad_out, grad_out (B, M, F); the gradient of sparse_mm_forward for x.
template <typename T>
void sparse_mm_backward(const Array<int64_t>& indptr, const Array<int64_t>& indices, const Array<T>& values,
                        const Array<T>& grad_out, const Array<T>& grad_x);

}  // namespace pymeshpose
