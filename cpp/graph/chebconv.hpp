// Chebyshev graph convolution (Defferrard et al., 2016) on a graph shared by a batch:
//
//   y = sum_{k<K} T_k W_k + b,   T_0 = x,  T_1 = L~ x,  T_k = 2 L~ T_{k-1} - T_{k-2}
//
// x (B, V, F_in), L~ (V, V) CSR, W (K, F_in, F_out), b (F_out,). T_1 .. T_{K-1} are stacked per vertex
// into Z (B, V, K-1, F_in), and y = [x | Z] W.reshape(K*F_in, F_out) + b is ONE dense product over the
// (B*V, K*F_in) matrix [T_0 | ... | T_{K-1}], its T_0 block read from x itself (no copy of x). x and Z
// are kept for the backward pass (dW = [x | Z]^T dy).
//
// When F_out < F_in (cheb_conv_output_space), the same sums run in output space instead, so that every
// sparse product is F_out wide rather than F_in: y = sum_k T_k(L~) Q_k with Q = x [W_0 | ... | W_{K-1}]
// (one dense product), summed by Clenshaw's recurrence; nothing but x is kept for the backward pass,
// which recurses on grad_y (S_k = T_k(L~^T) grad_y) and takes grad_x = [S] W^T, grad_W_k = x^T S_k.
// The flops of the dense products are the same either way. For B > 1 those recursions run with the
// batch folded into each vertex's row (B*F_out numbers a row, one visit of a neighbour for all items).
#pragma once

#include <cstdint>

#include "common/array.hpp"

namespace pymeshpose {

// Whether cheb_conv_forward / _backward use the output-space form (no Z; see above) for K terms and
// F_in -> F_out features. The Python caller applies the same rule to allocate Z.
inline bool cheb_conv_output_space(int64_t k, int64_t fin, int64_t fout) { return k > 1 && fout < fin; }

// Writes z (B, V, K-1, F_in) and y (B, V, F_out); in the output-space form z must be (0,) and is not
// written. bias is (F_out,) or (0,) for none. Threads over rows of the batch (B*V rows) for the
// recursion and over row blocks for the product.
template <typename T>
void cheb_conv_forward(const Array<int64_t>& indptr, const Array<int64_t>& indices, const Array<T>& values,
                       const Array<T>& x, const Array<T>& weight, const Array<T>& bias, const Array<T>& z,
                       const Array<T>& y);

// Gradients from x (B, V, F_in), z (B, V, K-1, F_in) (as cheb_conv_forward wrote it) and grad_y
// (B, V, F_out):
//   grad_b = sum_rows grad_y;   grad_W = [x | Z]^T grad_y;
//   grad_x = A_0 with A_k = grad_y W_k^T + c_k L~^T A_{k+1} - A_{k+2} (c_0 = 1, c_k = 2 for k >= 1,
//   A_K = A_{K+1} = 0), the transposed recursion; L~^T is built per call, L~ need not be symmetric.
// Each output of shape (0,) is skipped: grad_x (B, V, F_in), grad_weight (K, F_in, F_out), grad_bias
// (F_out,); x and z are read only for grad_weight (pass (0,) arrays otherwise).
// In the output-space form z must be (0,): grad_b as above; S_0 = grad_y, S_1 = L~^T grad_y,
// S_k = 2 L~^T S_{k-1} - S_{k-2}; grad_x = [S_0 | ... | S_{K-1}] [W_0^T; ...; W_{K-1}^T]; grad_W_k = x^T S_k.
template <typename T>
void cheb_conv_backward(const Array<int64_t>& indptr, const Array<int64_t>& indices, const Array<T>& values,
                        const Array<T>& x, const Array<T>& z, const Array<T>& weight, const Array<T>& grad_y,
                        const Array<T>& grad_x, const Array<T>& grad_weight, const Array<T>& grad_bias);

}  // namespace pymeshpose
