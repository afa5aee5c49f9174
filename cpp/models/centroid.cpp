#include "models/centroid.hpp"

#include <Eigen/Core>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <string>

namespace pymeshpose {

template <typename T>
void decode_centroid_forward(const Array<T>& heatmap, int64_t radius, const Array<T>& uv, const Array<T>& peak) {
  check_shape(heatmap, "heatmap", {-1, -1, -1});
  const py::ssize_t B = heatmap.shape(0), H = heatmap.shape(1), W = heatmap.shape(2);
  require(H >= 1 && W >= 1, "heatmap: expected a non-empty map, got " + std::to_string(H) + "x" + std::to_string(W));
  require(radius >= 1, "radius: expected an integer >= 1, got " + std::to_string(radius));
  T* uv_out = out_ptr(uv, "uv", {B, 2});
  T* peak_out = out_ptr(peak, "peak", {B});
  for (py::ssize_t b = 0; b < B; ++b) {
    const T* h = heatmap.data() + b * H * W;
    py::ssize_t best = 0;
    for (py::ssize_t i = 1; i < H * W && !std::isnan(static_cast<double>(h[best])); ++i)
      if (h[i] > h[best] || std::isnan(static_cast<double>(h[i]))) best = i;
    const py::ssize_t row = best / W, col = best % W;
    Eigen::Matrix<double, 5, 5> normal = Eigen::Matrix<double, 5, 5>::Zero();
    Eigen::Matrix<double, 5, 1> rhs = Eigen::Matrix<double, 5, 1>::Zero();
    int usable = 0;
    for (int64_t dv = -radius; dv <= radius; ++dv)
      for (int64_t du = -radius; du <= radius; ++du) {
        const py::ssize_t r = row + dv, c = col + du;
        if (r < 0 || r >= H || c < 0 || c >= W) continue;
        const double v = static_cast<double>(h[r * W + c]);
        if (!(v > 0)) continue;
        ++usable;
        const double x = static_cast<double>(du), y = static_cast<double>(dv);
        const Eigen::Matrix<double, 5, 1> basis(1.0, x, y, x * x, y * y);
        normal.noalias() += (v * v) * basis * basis.transpose();
        rhs.noalias() += (v * v * std::log(v)) * basis;
      }
    // a tiny ridge keeps degenerate windows solvable; they are rejected below
    const double ridge = 1e-9 * std::max(normal.diagonal().maxCoeff(), 1e-30);
    normal.diagonal().array() += ridge;
    const Eigen::Matrix<double, 5, 1> coef = normal.partialPivLu().solve(rhs);
    const double d = coef[3], e = coef[4];
    const bool ok = d < 0 && e < 0 && usable >= 5;
    const double lim = static_cast<double>(radius);
    const double du = ok ? std::clamp(-coef[1] / (2 * d), -lim, lim) : 0.0;
    const double dv = ok ? std::clamp(-coef[2] / (2 * e), -lim, lim) : 0.0;
    uv_out[2 * b] = static_cast<T>(static_cast<double>(col) + du);
    uv_out[2 * b + 1] = static_cast<T>(static_cast<double>(row) + dv);
    peak_out[b] = h[best];
  }
}

template void decode_centroid_forward<float>(const Array<float>&, int64_t, const Array<float>&, const Array<float>&);
template void decode_centroid_forward<double>(const Array<double>&, int64_t, const Array<double>&,
                                              const Array<double>&);

}  // namespace pymeshpose
