// Differentiable weighted orthogonal Procrustes (Kabsch) on batches of 3D point sets.
//
// For each batch item b, with weights w_i >= 0, W = sum_i w_i, centroids c = sum_i w_i p_i / W,
// x_i = src_i - c_src, y_i = dst_i - c_dst:
//   M = sum_i w_i y_i x_i^T = U S V^T (JacobiSVD),  d = det(U V^T),  D = diag(1, 1, d),
//   R = U D V^T  (the rotation maximising <R, M>, i.e. minimising sum_i w_i |R x_i - y_i|^2),
//   s' = (s_1, s_2, d s_3)  (the sign-fixed singular values, s'_1 >= s'_2 >= |s'_3|).
// Backward, for G = dL/dR:
//   B = V^T R^T G V,  K_ij = (B_ij - B_ji) / max(s'_i + s'_j, kProcrustesDamping s'_1),  dL/dM = R V K V^T,
//   dL/ddst_i = w_i (dL/dM) x_i,  dL/dsrc_i = w_i (dL/dM)^T y_i,  dL/dw_i = y_i^T (dL/dM) x_i.
// Accuracy: coordinates are taken relative to each item's first point (no cancellation far from
// the origin; coincident points give M = 0 exactly). Double input is computed in double; float
// input forms the per-point products and 64-point partial sums in float and everything else (block
// sums, SVD, the 3x3 backward algebra) in double: M's relative error stays ~1e-7, float32's own;
// its backward point loop (3-term dot products per output) runs in float.
// Items with M = 0 (W = 0, or all src or all dst points equal) give R = I and zero gradients.
// The forward also validates the values (NaN/inf, negative weights) in its single pass and throws
// std::invalid_argument (ValueError) naming the argument.
#pragma once

#include "common/array.hpp"

namespace pymeshpose {

// Relative floor of the denominators s'_i + s'_j of the backward (see above).
constexpr double kProcrustesDamping = 1e-6;
// Per-item auxiliary values saved by the forward for the backward (double, row-major):
// [0,3) c_src - src_0, [3,6) c_dst - dst_0 (centroids relative to the first point), [6,15) R,
// [15,24) V, [24,27) s', [27] 1 if degenerate (M = 0) else 0.
constexpr py::ssize_t kProcrustesAux = 28;

// src, dst: (B, N, 3); weights: (B, N), or shape (0,) for uniform weights w_i = 1.
// Writes rot: (B, 3, 3) and aux: (B, kProcrustesAux).
template <typename T>
void procrustes_forward(const Array<T>& src, const Array<T>& dst, const Array<T>& weights, const Array<T>& rot,
                        const Array<double>& aux);

// grad_rot: (B, 3, 3). Each of grad_src, grad_dst (B, N, 3) and grad_weights (B, N) is written when
// it has that shape and skipped when it has shape (0,) (gradient not needed).
template <typename T>
void procrustes_backward(const Array<T>& src, const Array<T>& dst, const Array<T>& weights,
                         const Array<double>& aux, const Array<T>& grad_rot, const Array<T>& grad_src,
                         const Array<T>& grad_dst, const Array<T>& grad_weights);

}  // namespace pymeshpose
