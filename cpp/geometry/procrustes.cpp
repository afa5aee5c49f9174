#include "geometry/procrustes.hpp"

#include <Eigen/LU>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <limits>


namespace pymeshpose {

namespace {

using Mat3 = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;
using Vec3 = Eigen::Vector3d;

struct Inputs {
  py::ssize_t B, N;
  bool weighted;
};

template <typename T>
Inputs check_inputs(const Array<T>& src, const Array<T>& dst, const Array<T>& weights) {
  check_shape(src, "src", {-1, -1, 3});
  const py::ssize_t B = src.shape(0), N = src.shape(1);
  check_shape(dst, "dst", {B, N, 3});
  const bool weighted = !(weights.ndim() == 1 && weights.shape(0) == 0);
  if (weighted) check_shape(weights, "weights", {B, N});
  return {B, N, weighted};
}

// Writes an optional gradient: shape (0,) means "not needed" (nullptr), else the full shape.
template <typename T>
T* optional_out(const Array<T>& a, const char* name, std::initializer_list<py::ssize_t> shape) {
  if (a.ndim() == 1 && a.shape(0) == 0) return nullptr;
  return out_ptr(a, name, shape);
}

// One item of the forward: centroids, covariance, SVD with the determinant fix.
template <typename T>
void forward_item(const T* s, const T* d, const T* w, py::ssize_t N, T* rot, double* aux) {
  double W = 0, ss = 0, sd = 0;
  Vec3 cs = Vec3::Zero(), cd = Vec3::Zero();
  for (py::ssize_t i = 0; i < N; ++i) {
    const double wi = w ? static_cast<double>(w[i]) : 1.0;
    const Vec3 p(s[3 * i], s[3 * i + 1], s[3 * i + 2]);
    const Vec3 q(d[3 * i], d[3 * i + 1], d[3 * i + 2]);
    W += wi;
    cs += wi * p;
    cd += wi * q;
    ss += wi * p.squaredNorm();
    sd += wi * q.squaredNorm();
  }
  Mat3 R = Mat3::Identity(), V = Mat3::Identity();
  Vec3 sv = Vec3::Zero();
  bool degenerate = !(W > 0);
  if (!degenerate) {
    cs /= W;
    cd /= W;
    // Two passes (centre, then accumulate) keep the covariance accurate far from the origin; the
    // item's points are still in cache for the second pass.
    double m[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
    for (py::ssize_t i = 0; i < N; ++i) {
      const double wi = w ? static_cast<double>(w[i]) : 1.0;
      const double x0 = s[3 * i] - cs[0], x1 = s[3 * i + 1] - cs[1], x2 = s[3 * i + 2] - cs[2];
      const double y0 = wi * (d[3 * i] - cd[0]), y1 = wi * (d[3 * i + 1] - cd[1]), y2 = wi * (d[3 * i + 2] - cd[2]);
      m[0] += y0 * x0; m[1] += y0 * x1; m[2] += y0 * x2;
      m[3] += y1 * x0; m[4] += y1 * x1; m[5] += y1 * x2;
      m[6] += y2 * x0; m[7] += y2 * x1; m[8] += y2 * x2;
    }
    const Mat3 M = Eigen::Map<const Mat3>(m);
    Eigen::JacobiSVD<Eigen::Matrix3d> svd(M, Eigen::ComputeFullU | Eigen::ComputeFullV);
    sv = svd.singularValues();
    // Below this, s_1 is rounding noise of the centring (|M| <= sqrt(ss sd) by Cauchy-Schwarz).
    const double tol = 32 * std::numeric_limits<double>::epsilon() * std::sqrt(ss * sd);
    degenerate = !(sv[0] > tol) || !std::isfinite(sv[0]);
    if (!degenerate) {
      Mat3 U = svd.matrixU();
      V = svd.matrixV();
      if (U.determinant() * V.determinant() < 0) {
        U.col(2) *= -1;
        sv[2] = -sv[2];
      }
      R = U * V.transpose();
    } else {
      sv.setZero();
    }
  }
  for (int k = 0; k < 9; ++k) rot[k] = static_cast<T>(R.data()[k]);
  for (int k = 0; k < 3; ++k) aux[k] = cs[k], aux[3 + k] = cd[k], aux[24 + k] = sv[k];
  for (int k = 0; k < 9; ++k) aux[6 + k] = R.data()[k], aux[15 + k] = V.data()[k];
  aux[27] = degenerate ? 1.0 : 0.0;
}

// dL/dM for one item from G = dL/dR (formula in the header).
Mat3 grad_covariance(const double* aux, const Mat3& G) {
  if (aux[27] != 0) return Mat3::Zero();
  const Mat3 R = Eigen::Map<const Mat3>(aux + 6);
  const Mat3 V = Eigen::Map<const Mat3>(aux + 15);
  const double* s = aux + 24;
  const Mat3 Bm = V.transpose() * R.transpose() * G * V;
  const double floor = kProcrustesDamping * s[0];
  Mat3 K = Mat3::Zero();
  for (int i = 0; i < 3; ++i)
    for (int j = i + 1; j < 3; ++j) {
      const double k = (Bm(i, j) - Bm(j, i)) / std::max(s[i] + s[j], floor);
      K(i, j) = k;
      K(j, i) = -k;
    }
  return R * V * K * V.transpose();
}

}  // namespace

template <typename T>
void procrustes_forward(const Array<T>& src, const Array<T>& dst, const Array<T>& weights, const Array<T>& rot,
                        const Array<double>& aux) {
  const Inputs in = check_inputs(src, dst, weights);
  const py::ssize_t B = in.B, N = in.N;
  T* r = out_ptr(rot, "rot", {B, 3, 3});
  double* a = out_ptr(aux, "aux", {B, kProcrustesAux});
  const T* s = src.data();
  const T* d = dst.data();
  const T* w = in.weighted ? weights.data() : nullptr;
#pragma omp parallel for schedule(static)
  for (py::ssize_t b = 0; b < B; ++b)
    forward_item(s + b * N * 3, d + b * N * 3, w ? w + b * N : nullptr, N, r + b * 9, a + b * kProcrustesAux);
}

template <typename T>
void procrustes_backward(const Array<T>& src, const Array<T>& dst, const Array<T>& weights,
                         const Array<double>& aux, const Array<T>& grad_rot, const Array<T>& grad_src,
                         const Array<T>& grad_dst, const Array<T>& grad_weights) {
  const Inputs in = check_inputs(src, dst, weights);
  const py::ssize_t B = in.B, N = in.N;
  const double* a = in_ptr(aux, "aux", {B, kProcrustesAux});
  const T* g = in_ptr(grad_rot, "grad_rot", {B, 3, 3});
  T* gs = optional_out(grad_src, "grad_src", {B, N, 3});
  T* gd = optional_out(grad_dst, "grad_dst", {B, N, 3});
  T* gw = optional_out(grad_weights, "grad_weights", {B, N});
  require(!gw || in.weighted, "grad_weights: expected shape (0,) when weights is (0,) (uniform)");
  const T* s0 = src.data();
  const T* d0 = dst.data();
  const T* w0 = in.weighted ? weights.data() : nullptr;
#pragma omp parallel for schedule(static)
  for (py::ssize_t b = 0; b < B; ++b) {
    const double* ab = a + b * kProcrustesAux;
    Mat3 G;
    for (int k = 0; k < 9; ++k) G.data()[k] = static_cast<double>(g[b * 9 + k]);
    const Mat3 GM = grad_covariance(ab, G);
    const Mat3 GMt = GM.transpose();
    const Vec3 cs(ab[0], ab[1], ab[2]), cd(ab[3], ab[4], ab[5]);
    const T* s = s0 + b * N * 3;
    const T* d = d0 + b * N * 3;
    const T* w = w0 ? w0 + b * N : nullptr;
    for (py::ssize_t i = 0; i < N; ++i) {
      const Vec3 x = Vec3(s[3 * i], s[3 * i + 1], s[3 * i + 2]) - cs;
      const Vec3 y = Vec3(d[3 * i], d[3 * i + 1], d[3 * i + 2]) - cd;
      const Vec3 gx = GM * x;  // dL/ddst_i / w_i
      const double wi = w ? static_cast<double>(w[i]) : 1.0;
      if (gd)
        for (int k = 0; k < 3; ++k) gd[(b * N + i) * 3 + k] = static_cast<T>(wi * gx[k]);
      if (gs) {
        const Vec3 gy = GMt * y;
        for (int k = 0; k < 3; ++k) gs[(b * N + i) * 3 + k] = static_cast<T>(wi * gy[k]);
      }
      if (gw) gw[b * N + i] = static_cast<T>(y.dot(gx));
    }
  }
}

template void procrustes_forward<float>(const Array<float>&, const Array<float>&, const Array<float>&,
                                        const Array<float>&, const Array<double>&);
template void procrustes_forward<double>(const Array<double>&, const Array<double>&, const Array<double>&,
                                         const Array<double>&, const Array<double>&);
template void procrustes_backward<float>(const Array<float>&, const Array<float>&, const Array<float>&,
                                         const Array<double>&, const Array<float>&, const Array<float>&,
                                         const Array<float>&, const Array<float>&);
template void procrustes_backward<double>(const Array<double>&, const Array<double>&, const Array<double>&,
                                          const Array<double>&, const Array<double>&, const Array<double>&,
                                          const Array<double>&, const Array<double>&);

}  // namespace pymeshpose
