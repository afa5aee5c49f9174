#include "metrics/pose_error.hpp"

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <limits>
#include <shared_mutex>
#include <string>
#include <vector>

namespace pymeshpose {

namespace {

// Points per work item: a pose's points are split into chunks of this size so that a single pose
// (or a few) still spreads over all threads; fixed, so sums do not depend on the thread count.
constexpr std::int64_t kChunk = 512;

template <typename T>
using Mat3 = Eigen::Matrix<T, 3, 3, Eigen::RowMajor>;
template <typename T>
using Vec3 = Eigen::Matrix<T, 3, 1>;

template <typename T>
Eigen::Map<const Mat3<T>> mat3(const T* p) {
  return Eigen::Map<const Mat3<T>>(p);
}
template <typename T>
Eigen::Map<const Vec3<T>> vec3(const T* p) {
  return Eigen::Map<const Vec3<T>>(p);
}

template <typename T>
struct Poses {
  const T *R_gt, *t_gt, *R_est, *t_est;
  std::int64_t count;
};

template <typename T>
void require_finite(const T* x, std::int64_t n, const char* name) {
  for (std::int64_t i = 0; i < n; ++i)
    require(std::isfinite(x[i]), std::string(name) + ": expected finite values, got NaN or inf");
}

template <typename T>
Poses<T> check_poses(const Array<T>& R_gt, const Array<T>& t_gt, const Array<T>& R_est, const Array<T>& t_est) {
  Poses<T> p;
  p.R_gt = in_ptr(R_gt, "R_gt", {-1, 3, 3});
  p.count = R_gt.shape(0);
  p.t_gt = in_ptr(t_gt, "t_gt", {p.count, 3});
  p.R_est = in_ptr(R_est, "R_est", {p.count, 3, 3});
  p.t_est = in_ptr(t_est, "t_est", {p.count, 3});
  require_finite(p.R_gt, 9 * p.count, "R_gt");
  require_finite(p.t_gt, 3 * p.count, "t_gt");
  require_finite(p.R_est, 9 * p.count, "R_est");
  require_finite(p.t_est, 3 * p.count, "t_est");
  return p;
}

// out[p] = (sum over chunks c of chunk_sum(p, begin_c, end_c)) / n_points, chunk sums in order.
template <typename F>
void mean_over_points(std::int64_t n_poses, std::int64_t n_points, double* out, const F& chunk_sum) {
  const std::int64_t n_chunks = (n_points + kChunk - 1) / kChunk;
  std::vector<double> partial(static_cast<std::size_t>(n_poses * n_chunks));
  // Dynamic: adi's cost per chunk varies with the pose (how far the estimate is from the truth).
#pragma omp parallel for schedule(dynamic, 4)
  for (std::int64_t item = 0; item < n_poses * n_chunks; ++item) {
    const std::int64_t p = item / n_chunks, c = item % n_chunks;
    partial[item] = chunk_sum(p, c * kChunk, std::min(n_points, (c + 1) * kChunk));
  }
  for (std::int64_t p = 0; p < n_poses; ++p) {
    double s = 0.0;
    for (std::int64_t c = 0; c < n_chunks; ++c) s += partial[p * n_chunks + c];
    out[p] = s / static_cast<double>(n_points);
  }
}

template <typename T>
const T* check_points(const Array<T>& points) {
  const T* x = in_ptr(points, "points", {-1, 3});
  require(points.shape(0) >= 1, "points: expected at least one point, got shape (0, 3)");
  require_finite(x, 3 * points.shape(0), "points");
  return x;
}

template <typename T>
struct Symmetries {
  const T *R, *t;
  std::int64_t count;
};

template <typename T>
Symmetries<T> check_symmetries(const Array<T>& sym_R, const Array<T>& sym_t) {
  Symmetries<T> s;
  s.R = in_ptr(sym_R, "sym_R", {-1, 3, 3});
  s.count = sym_R.shape(0);
  require(s.count >= 1, "sym_R: expected at least one symmetry (the identity), got shape (0, 3, 3)");
  s.t = in_ptr(sym_t, "sym_t", {s.count, 3});
  require_finite(s.R, 9 * s.count, "sym_R");
  require_finite(s.t, 3 * s.count, "sym_t");
  return s;
}

template <typename T>
const T* check_intrinsics(const Array<T>& K, std::int64_t count) {
  const T* k = in_ptr(K, "K", {count, 3, 3});
  require_finite(k, 9 * count, "K");
  for (std::int64_t p = 0; p < count; ++p)
    require(std::abs(k[9 * p + 6]) <= T(1e-6) && std::abs(k[9 * p + 7]) <= T(1e-6) &&
                std::abs(k[9 * p + 8] - T(1)) <= T(1e-6),
            "K: expected a pinhole matrix with last row (0, 0, 1) in pose " + std::to_string(p));
  return k;
}

// out[p] = min over symmetries s of worst(p, s), the (pose, symmetry) pairs spread over threads.
// A max and a min do not depend on the order of their terms, so neither does the result.
template <typename F>
void min_over_symmetries(std::int64_t n_poses, std::int64_t n_syms, double* out, const F& worst) {
  std::vector<double> partial(static_cast<std::size_t>(n_poses * n_syms));
#pragma omp parallel for schedule(dynamic, 1)
  for (std::int64_t item = 0; item < n_poses * n_syms; ++item) partial[item] = worst(item / n_syms, item % n_syms);
  for (std::int64_t p = 0; p < n_poses; ++p) {
    double e = std::numeric_limits<double>::infinity();
    for (std::int64_t s = 0; s < n_syms; ++s) e = std::min(e, partial[p * n_syms + s]);
    out[p] = e;
  }
}

// The ground-truth pose composed with a symmetry: x -> R_gt (S_R x + S_t) + t_gt.
template <typename T>
void symmetric_pose(const Poses<T>& ps, const Symmetries<T>& sy, std::int64_t p, std::int64_t s, Mat3<T>& R,
                    Vec3<T>& t) {
  const auto Rg = mat3(ps.R_gt + 9 * p);
  R = Rg * mat3(sy.R + 9 * s);
  t = Rg * vec3(sy.t + 3 * s) + vec3(ps.t_gt + 3 * p);
}

}  // namespace

template <typename T>
void pose_error_add(const Array<T>& points, const Array<T>& R_gt, const Array<T>& t_gt, const Array<T>& R_est,
                    const Array<T>& t_est, const Array<double>& out) {
  const T* x = check_points(points);
  const Poses<T> ps = check_poses(R_gt, t_gt, R_est, t_est);
  double* e = out_ptr(out, "out", {ps.count});
  // (R_e x + t_e) - (R_g x + t_g) = (R_e - R_g) x + (t_e - t_g): one product per point, and exactly
  // 0 for identical poses.
  mean_over_points(ps.count, points.shape(0), e, [&](std::int64_t p, std::int64_t begin, std::int64_t end) {
    const Mat3<T> dR = mat3(ps.R_est + 9 * p) - mat3(ps.R_gt + 9 * p);
    const Vec3<T> dt = vec3(ps.t_est + 3 * p) - vec3(ps.t_gt + 3 * p);
    double s = 0.0;
    for (std::int64_t i = begin; i < end; ++i) s += static_cast<double>((dR * vec3(x + 3 * i) + dt).norm());
    return s;
  });
}

template <typename T>
void pose_error_adi(CellLists<T>& cells, const Array<T>& R_gt, const Array<T>& t_gt, const Array<T>& R_est,
                    const Array<T>& t_est, const Array<double>& out) {
  const KDTree<T>& tree = cells.tree();
  const Poses<T> ps = check_poses(R_gt, t_gt, R_est, t_est);
  double* e = out_ptr(out, "out", {ps.count});
  const std::int64_t n_points = tree.size();
  const std::int64_t n_chunks = (n_points + kChunk - 1) / kChunk;
  // Query of model point x: R_e^T (R_g x + t_g - t_e) = R_rel x + t_rel.
  const auto relative = [&](std::int64_t p, Mat3<T>& R_rel, Vec3<T>& t_rel) {
    const auto Re = mat3(ps.R_est + 9 * p);
    R_rel = Re.transpose() * mat3(ps.R_gt + 9 * p);
    t_rel = Re.transpose() * (vec3(ps.t_gt + 3 * p) - vec3(ps.t_est + 3 * p));
  };

  // Pass 1: how many queries reach each grid cell that has no list yet; cells.record() builds the
  // lists of those reached often enough.
  {
    CellTally tally(cells.num_cells());
    {
      std::shared_lock<std::shared_mutex> lock(cells.mutex());
#pragma omp parallel for schedule(static)
      for (std::int64_t item = 0; item < ps.count * n_chunks; ++item) {
        const std::int64_t p = item / n_chunks, c = item % n_chunks;
        Mat3<T> R_rel;
        Vec3<T> t_rel;
        relative(p, R_rel, t_rel);
        for (std::int64_t k = c * kChunk; k < std::min(n_points, (c + 1) * kChunk); ++k) {
          const Vec3<T> q = R_rel * vec3(tree.point(k)) + t_rel;
          const std::int64_t cell = cells.cell_of(q.data());
          if (cell >= 0 && cells.pending(cell)) tally.add(cell);
        }
      }
    }
    cells.record(tally.merge());
  }

  // Pass 2: the sum runs over the model points in tree order: consecutive queries are close to
  // each other, and so are their nearest points.
  std::shared_lock<std::shared_mutex> lock(cells.mutex());
  mean_over_points(ps.count, n_points, e, [&](std::int64_t p, std::int64_t begin, std::int64_t end) {
    const auto Rg = mat3(ps.R_gt + 9 * p);
    const auto tg = vec3(ps.t_gt + 3 * p);
    const auto Re = mat3(ps.R_est + 9 * p);
    const auto te = vec3(ps.t_est + 3 * p);
    Mat3<T> R_rel;
    Vec3<T> t_rel;
    relative(p, R_rel, t_rel);
    double s = 0.0;
    std::int64_t previous = -1;
    for (std::int64_t k = begin; k < end; ++k) {
      const auto xk = vec3(tree.point(k));
      const Vec3<T> q = R_rel * xk + t_rel;
      std::int64_t best = -1;
      T best_d2;
      const std::int64_t cell = cells.cell_of(q.data());
      if (cell < 0 || !cells.nearest(cell, q.data(), best_d2, best)) {
        // Two candidates bound the tree search from the start: the query's own source point
        // (nearest when the estimate is close to the truth) and the previous query's nearest point.
        best = k;
        best_d2 = (q - xk).squaredNorm();
        if (previous >= 0) {
          const T d2 = (q - vec3(tree.point(previous))).squaredNorm();
          if (d2 < best_d2) {
            best_d2 = d2;
            best = previous;
          }
        }
        tree.nearest(q.data(), best_d2, best);
      }
      previous = best;
      const Vec3<T> y = Rg * xk + tg;
      const Vec3<T> z = Re * vec3(tree.point(best)) + te;
      s += static_cast<double>((y - z).norm());
    }
    return s;
  });
}

template <typename T>
void pose_error_proj(const Array<T>& points, const Array<T>& K, const Array<T>& R_gt, const Array<T>& t_gt,
                     const Array<T>& R_est, const Array<T>& t_est, const Array<double>& out) {
  const T* x = check_points(points);
  const Poses<T> ps = check_poses(R_gt, t_gt, R_est, t_est);
  const T* k = check_intrinsics(K, ps.count);
  double* e = out_ptr(out, "out", {ps.count});
  mean_over_points(ps.count, points.shape(0), e, [&](std::int64_t p, std::int64_t begin, std::int64_t end) {
    const auto Kp = mat3(k + 9 * p);
    const auto Rg = mat3(ps.R_gt + 9 * p);
    const auto tg = vec3(ps.t_gt + 3 * p);
    const auto Re = mat3(ps.R_est + 9 * p);
    const auto te = vec3(ps.t_est + 3 * p);
    double s = 0.0;
    for (std::int64_t i = begin; i < end; ++i) {
      const auto xi = vec3(x + 3 * i);
      const Vec3<T> a = Rg * xi + tg;
      const Vec3<T> b = Re * xi + te;
      // projected as the toolkit does, behind the camera too; only the camera plane has no image
      if (a.z() == T(0) || b.z() == T(0)) return std::numeric_limits<double>::infinity();
      const Vec3<T> pa = Kp * a;
      const Vec3<T> pb = Kp * b;
      const T du = pa.x() / a.z() - pb.x() / b.z();
      const T dv = pa.y() / a.z() - pb.y() / b.z();
      s += static_cast<double>(std::sqrt(du * du + dv * dv));
    }
    return s;
  });
}

template <typename T>
void pose_error_mssd(const Array<T>& points, const Array<T>& sym_R, const Array<T>& sym_t, const Array<T>& R_gt,
                     const Array<T>& t_gt, const Array<T>& R_est, const Array<T>& t_est, const Array<double>& out) {
  const T* x = check_points(points);
  const Symmetries<T> sy = check_symmetries(sym_R, sym_t);
  const Poses<T> ps = check_poses(R_gt, t_gt, R_est, t_est);
  double* e = out_ptr(out, "out", {ps.count});
  const std::int64_t n = points.shape(0);
  min_over_symmetries(ps.count, sy.count, e, [&](std::int64_t p, std::int64_t s) {
    Mat3<T> Rs;
    Vec3<T> ts;
    symmetric_pose(ps, sy, p, s, Rs, ts);
    // (R_e x + t_e) - (R_s x + t_s) = (R_e - R_s) x + (t_e - t_s)
    const Mat3<T> dR = mat3(ps.R_est + 9 * p) - Rs;
    const Vec3<T> dt = vec3(ps.t_est + 3 * p) - ts;
    T worst2 = T(0);
    for (std::int64_t i = 0; i < n; ++i) worst2 = std::max(worst2, (dR * vec3(x + 3 * i) + dt).squaredNorm());
    return std::sqrt(static_cast<double>(worst2));
  });
}

template <typename T>
void pose_error_mspd(const Array<T>& points, const Array<T>& K, const Array<T>& sym_R, const Array<T>& sym_t,
                     const Array<T>& R_gt, const Array<T>& t_gt, const Array<T>& R_est, const Array<T>& t_est,
                     const Array<double>& out) {
  const T* x = check_points(points);
  const Symmetries<T> sy = check_symmetries(sym_R, sym_t);
  const Poses<T> ps = check_poses(R_gt, t_gt, R_est, t_est);
  const T* k = check_intrinsics(K, ps.count);
  double* e = out_ptr(out, "out", {ps.count});
  const std::int64_t n = points.shape(0);
  min_over_symmetries(ps.count, sy.count, e, [&](std::int64_t p, std::int64_t s) {
    Mat3<T> Rs;
    Vec3<T> ts;
    symmetric_pose(ps, sy, p, s, Rs, ts);
    // K (R x + t) = (K R) x + K t: one product per pose and point
    const auto Kp = mat3(k + 9 * p);
    const Mat3<T> A = Kp * Rs, B = Kp * mat3(ps.R_est + 9 * p);
    const Vec3<T> a0 = Kp * ts, b0 = Kp * vec3(ps.t_est + 3 * p);
    T worst2 = T(0);
    for (std::int64_t i = 0; i < n; ++i) {
      const auto xi = vec3(x + 3 * i);
      const Vec3<T> a = A * xi + a0;
      const Vec3<T> b = B * xi + b0;
      if (a.z() == T(0) || b.z() == T(0)) return std::numeric_limits<double>::infinity();
      const T du = a.x() / a.z() - b.x() / b.z();
      const T dv = a.y() / a.z() - b.y() / b.z();
      worst2 = std::max(worst2, du * du + dv * dv);
    }
    return std::sqrt(static_cast<double>(worst2));
  });
}

#define PYMESHPOSE_INSTANTIATE(T)                                                                              \
  template void pose_error_add<T>(const Array<T>&, const Array<T>&, const Array<T>&, const Array<T>&,          \
                                  const Array<T>&, const Array<double>&);                                      \
  template void pose_error_adi<T>(CellLists<T>&, const Array<T>&, const Array<T>&, const Array<T>&,         \
                                  const Array<T>&, const Array<double>&);                                      \
  template void pose_error_proj<T>(const Array<T>&, const Array<T>&, const Array<T>&, const Array<T>&,         \
                                   const Array<T>&, const Array<T>&, const Array<double>&);                  \
  template void pose_error_mssd<T>(const Array<T>&, const Array<T>&, const Array<T>&, const Array<T>&,         \
                                   const Array<T>&, const Array<T>&, const Array<T>&, const Array<double>&);  \
  template void pose_error_mspd<T>(const Array<T>&, const Array<T>&, const Array<T>&, const Array<T>&,         \
                                   const Array<T>&, const Array<T>&, const Array<T>&, const Array<T>&,         \
                                   const Array<double>&);
PYMESHPOSE_INSTANTIATE(float)
PYMESHPOSE_INSTANTIATE(double)
#undef PYMESHPOSE_INSTANTIATE

}  // namespace pymeshpose
