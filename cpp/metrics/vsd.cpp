#include "metrics/vsd.hpp"

#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

namespace pymeshpose {

void vsd_errors(const Array<float>& depth_test, const Array<float>& depth_est, const Array<float>& depth_gt,
                const Array<double>& K, double delta, double diameter, const Array<double>& taus,
                const Array<double>& out) {
  const float* dt = in_ptr(depth_test, "depth_test", {-1, -1});
  const std::int64_t h = depth_test.shape(0), w = depth_test.shape(1);
  const float* de = in_ptr(depth_est, "depth_est", {h, w});
  const float* dg = in_ptr(depth_gt, "depth_gt", {h, w});
  const double* k = in_ptr(K, "K", {3, 3});
  const double* tau = in_ptr(taus, "taus", {-1});
  const std::int64_t n_tau = taus.shape(0);
  double* e = out_ptr(out, "out", {n_tau});
  require(std::isfinite(delta) && delta >= 0, "delta: expected a finite tolerance >= 0 (mm), got " + std::to_string(delta));
  require(std::isfinite(diameter) && diameter > 0, "diameter: expected a finite number > 0 (mm), got " + std::to_string(diameter));
  require(k[0] != 0 && k[4] != 0 && std::isfinite(k[0]) && std::isfinite(k[4]) && std::isfinite(k[2]) && std::isfinite(k[5]),
          "K: expected finite fx, fy != 0 and cx, cy");
  const double fx = k[0], fy = k[4], cx = k[2], cy = k[5];
  const float delta32 = static_cast<float>(delta);
  // per row: union, intersection and, per tau, the intersection pixels at or beyond tau
  std::vector<std::int64_t> counts(static_cast<std::size_t>(h * (2 + n_tau)), 0);
#pragma omp parallel for schedule(static)
  for (std::int64_t y = 0; y < h; ++y) {
    std::int64_t* c = counts.data() + y * (2 + n_tau);
    const double ry = (static_cast<double>(y) - cy) / fy;
    for (std::int64_t x = 0; x < w; ++x) {
      const double rx = (static_cast<double>(x) - cx) / fx;
      const double s = std::sqrt(rx * rx + ry * ry + 1.0);
      const std::int64_t i = y * w + x;
      const double t = static_cast<double>(dt[i]) * s, ge = static_cast<double>(de[i]) * s,
                   gg = static_cast<double>(dg[i]) * s;
      const bool no_test = t == 0.0;
      const bool vis_gt = gg > 0.0 && (no_test || static_cast<float>(gg) - static_cast<float>(t) <= delta32);
      const bool vis_est = (ge > 0.0 && (no_test || static_cast<float>(ge) - static_cast<float>(t) <= delta32)) ||
                           (vis_gt && ge > 0.0);
      if (!(vis_gt || vis_est)) continue;
      ++c[0];
      if (vis_gt && vis_est) {
        ++c[1];
        const double d = std::abs(gg - ge) / diameter;
        for (std::int64_t j = 0; j < n_tau; ++j) c[2 + j] += d >= tau[j];
      }
    }
  }
  std::vector<std::int64_t> total(static_cast<std::size_t>(2 + n_tau), 0);
  for (std::int64_t y = 0; y < h; ++y)
    for (std::int64_t j = 0; j < 2 + n_tau; ++j) total[j] += counts[y * (2 + n_tau) + j];
  const std::int64_t n_union = total[0], n_comp = total[0] - total[1];
  for (std::int64_t j = 0; j < n_tau; ++j)
    e[j] = n_union == 0 ? 1.0 : static_cast<double>(total[2 + j] + n_comp) / static_cast<double>(n_union);
}

}  // namespace pymeshpose
