// Pose error metrics of the BOP toolkit (bop_toolkit_lib/pose_error.py), for a batch of P poses.
// Points x_i (i = 1..N) are model points in mm; a pose maps model to camera, x_cam = R x + t.
//   add:  e = mean_i || (R_est x_i + t_est) - (R_gt x_i + t_gt) ||                      [mm]
//   adi:  e = mean_i min_j || (R_gt x_i + t_gt) - (R_est x_j + t_est) ||                [mm]
//   proj: e = mean_i || pi(K, R_est x_i + t_est) - pi(K, R_gt x_i + t_gt) ||            [px]
//         pi(K, X) = (K X)_{0,1} / X_z, with K's last row (0, 0, 1): u = fx x/z + s y/z + cx,
//         v = fy y/z + cy, for points behind the camera (z < 0) too, as the toolkit projects them;
//         a pose whose error involves a point with z = 0 gets e = +inf.
// The BOP19 errors (Hodan et al., ECCV'20 BOP challenge paper) take the object's symmetries
// S_s = (S_R, S_t), s = 1..S (model frame, identity included), g_i^s = R_gt (S_R x_i + S_t) + t_gt:
//   mssd: e = min_s max_i || (R_est x_i + t_est) - g_i^s ||                              [mm]
//   mspd: e = min_s max_i || pi(K, R_est x_i + t_est) - pi(K, g_i^s) ||                  [px]
//         projected as the toolkit does, for points behind the camera too; a point on the camera
//         plane (z = 0) gives +inf.
// Each pose's N terms are summed in double in fixed chunks, then the chunk sums in order, so a
// result does not depend on the thread count nor on the other poses in the batch. (adi's one
// exception: where two model points are exactly equally near a query, the grid and the tree may
// pick different ones, and the two camera-frame distances may differ in the last bit.)
#pragma once

#include <cstdint>

#include "common/array.hpp"
#include "metrics/cell_lists.hpp"
#include "metrics/kdtree.hpp"

namespace pymeshpose {

// points: (N, 3), N >= 1; R_gt, R_est: (P, 3, 3); t_gt, t_est: (P, 3); out: (P,) float64.
template <typename T>
void pose_error_add(const Array<T>& points, const Array<T>& R_gt, const Array<T>& t_gt, const Array<T>& R_est,
                    const Array<T>& t_est, const Array<double>& out);

// The nearest estimated point to y_i = R_gt x_i + t_gt is R_est x_j + t_est with x_j the model
// point nearest to R_est^T (y_i - t_est) (a rigid transform preserves distances), so one index over
// the model serves every pose: the grid of candidate lists (cell_lists.hpp) where it has them,
// the tree elsewhere. The call first counts the queries per grid cell still without a list and
// builds the lists of those reached often enough. R_est must be a rotation (orthonormal); the
// distance is then evaluated as written above, in the camera frame.
template <typename T>
void pose_error_adi(CellLists<T>& cells, const Array<T>& R_gt, const Array<T>& t_gt, const Array<T>& R_est,
                    const Array<T>& t_est, const Array<double>& out);

// K: (P, 3, 3), one intrinsic matrix per pose, last row (0, 0, 1).
template <typename T>
void pose_error_proj(const Array<T>& points, const Array<T>& K, const Array<T>& R_gt, const Array<T>& t_gt,
                     const Array<T>& R_est, const Array<T>& t_est, const Array<double>& out);

// sym_R: (S, 3, 3), sym_t: (S, 3) (mm), S >= 1; the other arguments as for add. out: (P,) float64.
template <typename T>
void pose_error_mssd(const Array<T>& points, const Array<T>& sym_R, const Array<T>& sym_t, const Array<T>& R_gt,
                     const Array<T>& t_gt, const Array<T>& R_est, const Array<T>& t_est, const Array<double>& out);

// K: (P, 3, 3) as for proj; the symmetries as for mssd.
template <typename T>
void pose_error_mspd(const Array<T>& points, const Array<T>& K, const Array<T>& sym_R, const Array<T>& sym_t,
                     const Array<T>& R_gt, const Array<T>& t_gt, const Array<T>& R_est, const Array<T>& t_est,
                     const Array<double>& out);

}  // namespace pymeshpose
