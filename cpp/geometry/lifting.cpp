#include "geometry/lifting.hpp"

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "geometry/camera.hpp"
#include "geometry/rotations.hpp"

namespace pymeshpose {

namespace {

using Mat3 = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;
using Vec3 = Eigen::Vector3d;

// Diagonal of the box of the points x projected by K (R x + t); NaN when a point has z <= 0.
template <typename T>
double projected_diagonal(const T* points, py::ssize_t n, const Mat3& K, const Mat3& R, const Vec3& t) {
  const Mat3 KR = K * R;
  const Vec3 Kt = K * t;
  const double inf = std::numeric_limits<double>::infinity();
  double u0 = inf, u1 = -inf, v0 = inf, v1 = -inf;
  bool behind = false;
  for (py::ssize_t i = 0; i < n; ++i) {
    const double x = points[3 * i], y = points[3 * i + 1], z = points[3 * i + 2];
    const double zc = R(2, 0) * x + R(2, 1) * y + R(2, 2) * z + t[2];
    behind |= !(zc > 0);
    const double inv = 1.0 / zc;
    const double u = (KR(0, 0) * x + KR(0, 1) * y + KR(0, 2) * z + Kt[0]) * inv;
    const double v = (KR(1, 0) * x + KR(1, 1) * y + KR(1, 2) * z + Kt[1]) * inv;
    u0 = std::min(u0, u), u1 = std::max(u1, u), v0 = std::min(v0, v), v1 = std::max(v1, v);
  }
  if (behind || n == 0) return std::numeric_limits<double>::quiet_NaN();
  return std::hypot(u1 - u0, v1 - v0);
}

// Box of the pixels of mask m (H x W) above thr, scanning each row from both ends only.
template <typename T>
double plain_box_diagonal(const T* m, py::ssize_t H, py::ssize_t W, T thr) {
  py::ssize_t i0 = H, i1 = -1, j0 = W, j1 = -1;
  for (py::ssize_t i = 0; i < H; ++i) {
    const T* row = m + i * W;
    py::ssize_t first = 0;
    while (first < W && !(row[first] > thr)) ++first;
    if (first == W) continue;
    py::ssize_t last = W - 1;
    while (!(row[last] > thr)) --last;
    i0 = std::min(i0, i), i1 = i;
    j0 = std::min(j0, first), j1 = std::max(j1, last);
  }
  return i1 < 0 ? 0.0 : std::hypot(static_cast<double>(j1 - j0 + 1), static_cast<double>(i1 - i0 + 1));
}

// Box of the 8-connected components of (m > thr) whose area is >= min_fraction times the largest
// one's. Run-length labelling: each row's runs of object pixels, a union-find over the runs (a run
// touches those of the row above that overlap it or meet it at a corner); runs and parent are the
// caller's scratch buffers.
struct Run {
  py::ssize_t row, begin, end;  // columns [begin, end)
};

template <typename T>
double filtered_box_diagonal(const T* m, py::ssize_t H, py::ssize_t W, T thr, double min_fraction,
                             std::vector<Run>& runs, std::vector<int64_t>& parent) {
  runs.clear();
  parent.clear();
  auto find = [&parent](int64_t x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  };
  size_t above = 0, above_end = 0;  // the runs of the previous row: [above, above_end)
  for (py::ssize_t i = 0; i < H; ++i) {
    const T* row = m + i * W;
    const size_t first = runs.size();
    for (py::ssize_t j = 0; j < W;) {
      if (!(row[j] > thr)) {
        ++j;
        continue;
      }
      const py::ssize_t b = j;
      while (j < W && row[j] > thr) ++j;
      const int64_t id = static_cast<int64_t>(runs.size());
      runs.push_back({i, b, j});
      parent.push_back(id);
      // 8-connected: a run of the row above with begin <= j and end >= b (columns b - 1 .. j touch)
      while (above < above_end && runs[above].end < b) ++above;
      for (size_t k = above; k < above_end && runs[k].begin <= j; ++k) {
        const int64_t ra = find(static_cast<int64_t>(k)), rb = find(id);
        if (ra != rb) parent[std::max(ra, rb)] = std::min(ra, rb);
      }
    }
    above = first;
    above_end = runs.size();
  }
  const size_t n = runs.size();
  if (n == 0) return 0.0;
  std::vector<int64_t> area(n, 0);
  std::vector<py::ssize_t> i0(n, H), i1(n, -1), j0(n, W), j1(n, -1);
  for (size_t k = 0; k < n; ++k) {
    const int64_t r = find(static_cast<int64_t>(k));
    const Run& q = runs[k];
    area[r] += q.end - q.begin;
    i0[r] = std::min(i0[r], q.row), i1[r] = std::max(i1[r], q.row);
    j0[r] = std::min(j0[r], q.begin), j1[r] = std::max(j1[r], q.end - 1);
  }
  const double keep = min_fraction * static_cast<double>(*std::max_element(area.begin(), area.end()));
  py::ssize_t a0 = H, a1 = -1, b0 = W, b1 = -1;
  for (size_t r = 0; r < n; ++r) {
    if (area[r] == 0 || static_cast<double>(area[r]) < keep) continue;
    a0 = std::min(a0, i0[r]), a1 = std::max(a1, i1[r]), b0 = std::min(b0, j0[r]), b1 = std::max(b1, j1[r]);
  }
  return std::hypot(static_cast<double>(b1 - b0 + 1), static_cast<double>(a1 - a0 + 1));
}

// One pose: R = R_c R_a and t = d r after `iterations` distance steps (formulas in lifting.hpp).
template <typename P>
void lift_one(const double* K9, const double* Ra9, double u, double v, double box, const P* pts, py::ssize_t n,
              double reference_distance, int64_t iterations, double* R_out, double* t_out) {
  Mat3 Kb, Ra;
  for (int k = 0; k < 9; ++k) Kb.data()[k] = K9[k], Ra.data()[k] = Ra9[k];
  double ray[3];
  Mat3 Rc;
  ray_frame(Kb.data(), u, v, ray, Rc.data());
  const Mat3 Rb = Rc * Ra;
  const Vec3 r(ray[0], ray[1], ray[2]);
  const double target = std::max(box, 1.0);
  double d = reference_distance;
  for (int64_t k = 0; k < iterations; ++k) {
    // as the PyTorch path, whose projection refuses a translation made non-finite by a step before
    require(std::isfinite(d), "t: expected finite values, got NaN or inf");
    d = d * projected_diagonal(pts, n, Kb, Rb, d * r) / target;
  }
  for (int k = 0; k < 9; ++k) R_out[k] = Rb.data()[k];
  for (int k = 0; k < 3; ++k) t_out[k] = d * r[k];
}

template <typename T>
void require_finite(const T* x, py::ssize_t count, const char* message) {
  for (py::ssize_t i = 0; i < count; ++i) require(std::isfinite(static_cast<double>(x[i])), message);
}

// The argument checks lift_mask_box and lift_network_outputs share: shapes of R_allo (B, 3, 3),
// uv (B, 2), K (1 or B, 3, 3), points (N, 3), and the scalars; returns B.
template <typename T, typename P>
py::ssize_t check_lift_arguments(const Array<T>& R_allo, const Array<T>& uv, const Array<P>& K,
                                 const Array<P>& points, double reference_distance, int64_t iterations) {
  check_shape(R_allo, "R_allo", {-1, 3, 3});
  const py::ssize_t B = R_allo.shape(0);
  check_shape(uv, "uv", {B, 2});
  check_shape(K, "K", {-1, 3, 3});
  require(K.shape(0) == 1 || K.shape(0) == B,
          "K: expected leading size 1 or " + std::to_string(B) + ", got " + std::to_string(K.shape(0)));
  check_shape(points, "points", {-1, 3});
  require(iterations >= 1, "iterations: expected an integer >= 1, got " + std::to_string(iterations));
  require(reference_distance > 0 && std::isfinite(reference_distance),
          "reference_distance: expected a distance > 0 (mm), got " + std::to_string(reference_distance));
  return B;
}

// Their value checks: K a pinhole matrix, R_allo, uv and points finite.
template <typename T, typename P>
void check_lift_values(const Array<T>& R_allo, const Array<T>& uv, const Array<P>& K, const Array<P>& points) {
  check_intrinsics(K.data(), K.shape(0));
  require_finite(R_allo.data(), R_allo.size(), "R_allo: expected finite values, got NaN or inf");
  require_finite(uv.data(), uv.size(), "uv: expected finite values, got NaN or inf");
  require_finite(points.data(), points.size(), "points: expected finite values, got NaN or inf");
}

}  // namespace

template <typename T, typename O>
void mask_box_diagonal(const Array<T>& mask, double threshold, const Array<O>& out, double min_fraction) {
  check_shape(mask, "mask", {-1, -1, -1});
  const py::ssize_t B = mask.shape(0), H = mask.shape(1), W = mask.shape(2);
  O* o = out_ptr(out, "out", {B});
  require(min_fraction >= 0 && min_fraction <= 1,
          "min_fraction: expected a fraction in [0, 1], got " + std::to_string(min_fraction));
  const T thr = static_cast<T>(threshold);
  std::vector<Run> runs;
  std::vector<int64_t> parent;
  for (py::ssize_t b = 0; b < B; ++b) {
    const T* m = mask.data() + b * H * W;
    o[b] = static_cast<O>(min_fraction > 0 ? filtered_box_diagonal(m, H, W, thr, min_fraction, runs, parent)
                                           : plain_box_diagonal(m, H, W, thr));
  }
}

template <typename T>
void lift_mask_box(const Array<T>& R_allo, const Array<T>& uv, const Array<T>& box_diagonal, const Array<T>& K,
                   const Array<T>& points, double reference_distance, int64_t iterations, const Array<T>& R,
                   const Array<T>& t) {
  const py::ssize_t B = check_lift_arguments(R_allo, uv, K, points, reference_distance, iterations);
  check_shape(box_diagonal, "box_diagonal", {B});
  T* R_out = out_ptr(R, "R", {B, 3, 3});
  T* t_out = out_ptr(t, "t", {B, 3});
  check_lift_values(R_allo, uv, K, points);
  const T* ra = R_allo.data();
  const T* px = uv.data();
  const T* pts = points.data();
  const T* box = box_diagonal.data();
  const py::ssize_t n = points.shape(0);
  for (py::ssize_t b = 0; b < B; ++b) {
    double K9[9], Ra9[9], Rb[9], tb[3];
    const T* kp = K.data() + 9 * (K.shape(0) == 1 ? 0 : b);
    for (int k = 0; k < 9; ++k) K9[k] = kp[k], Ra9[k] = ra[9 * b + k];
    lift_one(K9, Ra9, px[2 * b], px[2 * b + 1], static_cast<double>(box[b]), pts, n, reference_distance, iterations,
             Rb, tb);
    for (int k = 0; k < 9; ++k) R_out[9 * b + k] = static_cast<T>(Rb[k]);
    for (int k = 0; k < 3; ++k) t_out[3 * b + k] = static_cast<T>(tb[k]);
  }
}

template <typename T, typename M>
void lift_network_outputs(const Array<T>& R_allo, const Array<T>& uv, const Array<M>& mask, const Array<double>& K,
                          const Array<double>& points, double threshold, double reference_distance,
                          int64_t iterations, double min_fraction, const Array<double>& R_a, const Array<double>& R,
                          const Array<double>& t) {
  const py::ssize_t B = check_lift_arguments(R_allo, uv, K, points, reference_distance, iterations);
  if (mask.ndim() == 4) check_shape(mask, "mask", {B, 1, -1, -1});
  else check_shape(mask, "mask", {B, -1, -1});
  const py::ssize_t H = mask.shape(mask.ndim() - 2), W = mask.shape(mask.ndim() - 1);
  require(points.shape(0) >= 1, "points: expected at least one model point, got shape (0, 3)");
  require(min_fraction >= 0 && min_fraction <= 1,
          "min_fraction: expected a fraction in [0, 1], got " + std::to_string(min_fraction));
  double* ra_out = out_ptr(R_a, "R_a", {B, 3, 3});
  double* R_out = out_ptr(R, "R", {B, 3, 3});
  double* t_out = out_ptr(t, "t", {B, 3});
  check_lift_values(R_allo, uv, K, points);
  const T* ra = R_allo.data();
  const T* px = uv.data();
  const double* pts = points.data();
  const py::ssize_t n = points.shape(0);
  const M thr = static_cast<M>(threshold);
  std::vector<Run> runs;
  std::vector<int64_t> parent;
  for (py::ssize_t b = 0; b < B; ++b) {
    double m9[9];
    for (int k = 0; k < 9; ++k) m9[k] = static_cast<double>(ra[9 * b + k]);
    special_polar_3x3(m9, ra_out + 9 * b);
    const M* m = mask.data() + b * H * W;
    const double box = min_fraction > 0 ? filtered_box_diagonal(m, H, W, thr, min_fraction, runs, parent)
                                        : plain_box_diagonal(m, H, W, thr);
    lift_one(K.data() + 9 * (K.shape(0) == 1 ? 0 : b), ra_out + 9 * b, static_cast<double>(px[2 * b]),
             static_cast<double>(px[2 * b + 1]), box, pts, n, reference_distance, iterations, R_out + 9 * b,
             t_out + 3 * b);
  }
}

#define PYMESHPOSE_LIFTING(T)                                                                              \
  template void mask_box_diagonal<T, T>(const Array<T>&, double, const Array<T>&, double);                \
  template void lift_mask_box<T>(const Array<T>&, const Array<T>&, const Array<T>&, const Array<T>&,      \
                                 const Array<T>&, double, int64_t, const Array<T>&, const Array<T>&);
PYMESHPOSE_LIFTING(float)
PYMESHPOSE_LIFTING(double)
#undef PYMESHPOSE_LIFTING
template void mask_box_diagonal<float, double>(const Array<float>&, double, const Array<double>&, double);
#define PYMESHPOSE_LIFT_OUTPUTS(T, M)                                                                            \
  template void lift_network_outputs<T, M>(const Array<T>&, const Array<T>&, const Array<M>&, const Array<double>&, \
                                           const Array<double>&, double, double, int64_t, double,                 \
                                           const Array<double>&, const Array<double>&, const Array<double>&);
PYMESHPOSE_LIFT_OUTPUTS(float, float)
PYMESHPOSE_LIFT_OUTPUTS(double, double)
#undef PYMESHPOSE_LIFT_OUTPUTS

}  // namespace pymeshpose
