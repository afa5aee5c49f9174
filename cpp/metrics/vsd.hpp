// VSD, the visible surface discrepancy of BOP19 (bop_toolkit_lib/pose_error.py `vsd`, visibility.py
// with visib_mode "bop19", cost "step"), from three depth images of one object in one image: the
// measured one and the renderings of the estimated and the ground-truth pose (mm, 0 = nothing).
//   distance of pixel (x, y) at depth d: d * sqrt(((x - cx) / fx)^2 + ((y - cy) / fy)^2 + 1)
//   visible(model)  = (dist_model - dist_test <= delta  or  dist_test == 0)  and  dist_model > 0
//                     (the difference in float32, as the toolkit takes it)
//   V_gt = visible(gt),  V_est = visible(est) or (V_gt and dist_est > 0)
//   e(tau) = (#{p in V_gt & V_est : |dist_gt - dist_est| / diameter >= tau} + #(V_gt ^ V_est)) / #(V_gt | V_est)
// and 1 for every tau when the union is empty.
#pragma once

#include "common/array.hpp"

namespace pymeshpose {

// depth_test, depth_est, depth_gt: (H, W) float32; K: (3, 3) float64; taus: (T,) float64;
// out: (T,) float64. Rows run over the threads; the counts are exact integers.
void vsd_errors(const Array<float>& depth_test, const Array<float>& depth_est, const Array<float>& depth_gt,
                const Array<double>& K, double delta, double diameter, const Array<double>& taus,
                const Array<double>& out);

}  // namespace pymeshpose
