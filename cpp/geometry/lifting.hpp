// The pose from the network's ROI outputs (pymeshpose/geometry/lifting.py, formulas there), forward only.
//
// mask_box_diagonal: over the pixels (row i, column j) with mask > threshold,
//   diag = sqrt((j1 - j0 + 1)^2 + (i1 - i0 + 1)^2)  (0 when there is none);
//   with min_fraction > 0, over the pixels of the 8-connected components of (mask > threshold)
//   whose area is >= min_fraction times the largest component's (speckle dropped).
// lift_mask_box: with the unit ray r through uv and R_c (cpp/geometry/camera.hpp),
//   R = R_c R_a,  d_0 = reference distance,  d_{k+1} = d_k l(d_k) / max(l^, 1),  t = d_n r,
//   l(d) = |box extent| of K (R x_i + d r) projected over the points x_i; a point at or behind the
//   camera (z <= 0) makes l NaN (as its projection is NaN), and a step from a non-finite d throws
//   (as projecting a non-finite t does). Computed in double whatever T.
#pragma once

#include <cstdint>

#include "common/array.hpp"

namespace pymeshpose {

// mask: (B, H, W); writes out (B,) (of the mask's dtype, or float64 for a float32 mask); min_fraction
// in [0, 1].
template <typename T, typename O>
void mask_box_diagonal(const Array<T>& mask, double threshold, const Array<O>& out, double min_fraction);

// R_allo (B, 3, 3), uv (B, 2), box_diagonal (B,), K (1 or B, 3, 3), points (N, 3); writes R (B, 3, 3)
// and t (B, 3). Validates K (pinhole, invertible), R_allo, uv and points (finite), iterations >= 1,
// reference_distance > 0.
template <typename T>
void lift_mask_box(const Array<T>& R_allo, const Array<T>& uv, const Array<T>& box_diagonal, const Array<T>& K,
                   const Array<T>& points, double reference_distance, int64_t iterations, const Array<T>& R,
                   const Array<T>& t);

// The three steps above in one call (pymeshpose.geometry.lifting.lift_network_outputs): R_a = the
// special polar factor of R_allo (cpp/geometry/rotations.hpp), l^ = the mask's box diagonal,
// (R, t) = lift_mask_box(R_a, uv, l^, ...), all in double. R_allo (B, 3, 3), uv (B, 2), mask
// (B, H, W) or (B, 1, H, W), K (1 or B, 3, 3), points (N >= 1, 3); writes R_a, R (B, 3, 3), t (B, 3).
template <typename T, typename M>
void lift_network_outputs(const Array<T>& R_allo, const Array<T>& uv, const Array<M>& mask, const Array<double>& K,
                          const Array<double>& points, double threshold, double reference_distance,
                          int64_t iterations, double min_fraction, const Array<double>& R_a, const Array<double>& R,
                          const Array<double>& t);

}  // namespace pymeshpose
