// Pinhole camera kernels: the rotation onto a pixel's ray (forward and analytic backward) and the
// projection of points. Conventions (pymeshpose/geometry/camera.py): K = [[fx, s, cx], [0, fy, cy],
// [0, 0, 1]], x_cam = R x + t, (u, v) = (K x_cam)_{0,1} / z_cam, integer (u, v) are pixel centres.
//
// Ray rotation, for pixel h = (u, v, 1):
//   p = K^-1 h,  r = p / |p|,  q = 1 / (1 + r_z),
//   R_c = I + [a x r]x + [a x r]x^2 q = [[1 - r_x^2 q, -r_x r_y q, r_x],
//                                        [-r_x r_y q, 1 - r_y^2 q, r_y],
//                                        [-r_x, -r_y, r_z]]      (a = (0, 0, 1)).
// Backward, for G = dL/dR_c and g_r = dL/dr (direct):
//   g_r += (-2 r_x q G00 - r_y q S + G02 - G20,  -2 r_y q G11 - r_x q S + G12 - G21,
//           q^2 (r_x^2 G00 + r_y^2 G11 + r_x r_y S) + G22),   S = G01 + G10,
//   g_p = (g_r - r (r . g_r)) / |p|,  g_h = K^-T g_p,  dL/d(u, v) = g_h[0:2],  dL/dK = -g_h p^T.
// Computation is in double whatever the input type.
#pragma once

#include "common/array.hpp"

namespace pymeshpose {

// K: count (3, 3) row-major matrices; throws std::invalid_argument unless each is finite, has the
// last row (0, 0, 1) and is invertible (the messages of pymeshpose.geometry.camera._check_intrinsics).
template <typename T>
void check_intrinsics(const T* K, py::ssize_t count);

// The unit ray r (3) through pixel (u, v) and R_c (9, row-major), the formula above; K row-major.
void ray_frame(const double* K, double u, double v, double* ray, double* rot);

// uv: (B, 2) pixels; K: (1, 3, 3) shared or (B, 3, 3). Validates K (finite, last row (0, 0, 1),
// invertible) and uv (finite), then writes rays (B, 3) (unit, camera frame) and rot (B, 3, 3).
template <typename T>
void ray_rotation_forward(const Array<T>& uv, const Array<T>& K, const Array<T>& rays, const Array<T>& rot);

// grad_rays (B, 3) or (0,) (no gradient through the rays), grad_rot (B, 3, 3); writes grad_uv (B, 2)
// and grad_K (like K; summed over the batch when K is shared), each skipped when given as (0,).
template <typename T>
void ray_rotation_backward(const Array<T>& uv, const Array<T>& K, const Array<T>& grad_rays,
                           const Array<T>& grad_rot, const Array<T>& grad_uv, const Array<T>& grad_K);

// points (Bp, N, 3), K (Bk, 3, 3), R (Br, 3, 3), t (Bt, 3), each leading size 1 (shared) or B;
// writes uv (B, N, 2); points with z_cam <= 0 get NaN. Validates K as above.
template <typename T>
void project_points(const Array<T>& points, const Array<T>& K, const Array<T>& R, const Array<T>& t,
                    const Array<T>& uv);

}  // namespace pymeshpose
