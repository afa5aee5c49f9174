#include "geometry/camera.hpp"

#include <Eigen/LU>
#include <cmath>
#include <limits>
#include <sstream>
#include <stdexcept>
#include <vector>

namespace pymeshpose {

namespace {

using Mat3 = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;
using Vec3 = Eigen::Vector3d;

template <typename T>
Mat3 load3x3(const T* p) {
  Mat3 m;
  for (int k = 0; k < 9; ++k) m.data()[k] = static_cast<double>(p[k]);
  return m;
}

// Leading size of a broadcast argument: 1 (shared) or B.
void check_lead(const py::array& a, const char* name, py::ssize_t B) {
  if (a.shape(0) != 1 && a.shape(0) != B) {
    std::ostringstream s;
    s << name << ": expected leading size 1 or " << B << ", got " << a.shape(0);
    throw std::invalid_argument(s.str());
  }
}

template <typename T>
T* optional_out(const Array<T>& a, const char* name, std::initializer_list<py::ssize_t> shape) {
  if (a.ndim() == 1 && a.shape(0) == 0) return nullptr;
  return out_ptr(a, name, shape);
}

}  // namespace

template <typename T>
void check_intrinsics(const T* K, py::ssize_t count) {
  for (py::ssize_t b = 0; b < count; ++b) {
    const Mat3 k = load3x3(K + 9 * b);
    require(k.allFinite(), "K: expected finite values, got NaN or inf");
    if (!(std::abs(k(2, 0)) <= 1e-6 && std::abs(k(2, 1)) <= 1e-6 && std::abs(k(2, 2) - 1) <= 1e-6)) {
      std::ostringstream s;
      s << "K: expected a pinhole matrix with last row (0, 0, 1), got [" << k(2, 0) << ", " << k(2, 1) << ", "
        << k(2, 2) << "]";
      throw std::invalid_argument(s.str());
    }
    const double det = std::abs(k.determinant());
    const double scale = k.topLeftCorner<2, 2>().cwiseAbs().maxCoeff();
    if (!(det > 1e-12 * scale * scale)) {
      std::ostringstream s;
      s << "K: expected an invertible matrix (fx, fy != 0), got det(K) = " << det;
      throw std::invalid_argument(s.str());
    }
  }
}

void ray_frame(const double* K, double u, double v, double* ray, double* rot) {
  const Mat3 Kinv = Eigen::Map<const Mat3>(K).inverse();
  const Vec3 r = (Kinv * Vec3(u, v, 1.0)).normalized();
  const double q = 1.0 / (1.0 + r[2]);
  const double m[9] = {1 - r[0] * r[0] * q, -r[0] * r[1] * q, r[0], -r[0] * r[1] * q, 1 - r[1] * r[1] * q, r[1],
                       -r[0], -r[1], r[2]};
  for (int k = 0; k < 3; ++k) ray[k] = r[k];
  for (int k = 0; k < 9; ++k) rot[k] = m[k];
}

template <typename T>
void ray_rotation_forward(const Array<T>& uv, const Array<T>& K, const Array<T>& rays, const Array<T>& rot) {
  check_shape(uv, "uv", {-1, 2});
  const py::ssize_t B = uv.shape(0);
  check_shape(K, "K", {-1, 3, 3});
  check_lead(K, "K", B);
  const py::ssize_t Bk = K.shape(0);
  T* r_out = out_ptr(rays, "rays", {B, 3});
  T* R_out = out_ptr(rot, "rot", {B, 3, 3});
  const T* px = uv.data();
  check_intrinsics(K.data(), Bk);
  for (py::ssize_t i = 0; i < 2 * B; ++i)
    require(std::isfinite(static_cast<double>(px[i])), "uv: expected finite values, got NaN or inf");
  for (py::ssize_t b = 0; b < B; ++b) {
    const Mat3 Kb = load3x3(K.data() + 9 * (Bk == 1 ? 0 : b));
    double r[3], m[9];
    ray_frame(Kb.data(), px[2 * b], px[2 * b + 1], r, m);
    for (int k = 0; k < 3; ++k) r_out[3 * b + k] = static_cast<T>(r[k]);
    for (int k = 0; k < 9; ++k) R_out[9 * b + k] = static_cast<T>(m[k]);
  }
}

template <typename T>
void ray_rotation_backward(const Array<T>& uv, const Array<T>& K, const Array<T>& grad_rays,
                           const Array<T>& grad_rot, const Array<T>& grad_uv, const Array<T>& grad_K) {
  check_shape(uv, "uv", {-1, 2});
  const py::ssize_t B = uv.shape(0);
  check_shape(K, "K", {-1, 3, 3});
  check_lead(K, "K", B);
  const py::ssize_t Bk = K.shape(0);
  const T* G = in_ptr(grad_rot, "grad_rot", {B, 3, 3});
  const bool no_grad_rays = grad_rays.ndim() == 1 && grad_rays.shape(0) == 0;
  const T* gr_in = no_grad_rays ? nullptr : in_ptr(grad_rays, "grad_rays", {B, 3});
  T* g_uv = optional_out(grad_uv, "grad_uv", {B, 2});
  T* g_K = optional_out(grad_K, "grad_K", {Bk, 3, 3});
  const T* px = uv.data();
  std::vector<double> gK_sum(g_K ? 9 * Bk : 0, 0.0);
  for (py::ssize_t b = 0; b < B; ++b) {
    const Mat3 Kb = load3x3(K.data() + 9 * (Bk == 1 ? 0 : b));
    const Mat3 Kinv = Kb.inverse();
    const Vec3 p = Kinv * Vec3(px[2 * b], px[2 * b + 1], 1.0);
    const double norm = p.norm();
    const Vec3 r = p / norm;
    const double q = 1.0 / (1.0 + r[2]);
    const Mat3 g = load3x3(G + 9 * b);
    const double S = g(0, 1) + g(1, 0);
    Vec3 gr(-2 * r[0] * q * g(0, 0) - r[1] * q * S + g(0, 2) - g(2, 0),
            -2 * r[1] * q * g(1, 1) - r[0] * q * S + g(1, 2) - g(2, 1),
            q * q * (r[0] * r[0] * g(0, 0) + r[1] * r[1] * g(1, 1) + r[0] * r[1] * S) + g(2, 2));
    if (gr_in) gr += Vec3(gr_in[3 * b], gr_in[3 * b + 1], gr_in[3 * b + 2]);
    const Vec3 gp = (gr - r * r.dot(gr)) / norm;
    const Vec3 gh = Kinv.transpose() * gp;
    if (g_uv) g_uv[2 * b] = static_cast<T>(gh[0]), g_uv[2 * b + 1] = static_cast<T>(gh[1]);
    if (g_K) {
      const Mat3 gk = -gh * p.transpose();
      double* acc = gK_sum.data() + 9 * (Bk == 1 ? 0 : b);
      for (int k = 0; k < 9; ++k) acc[k] += gk.data()[k];
    }
  }
  for (size_t k = 0; k < gK_sum.size(); ++k) g_K[k] = static_cast<T>(gK_sum[k]);
}

template <typename T>
void project_points(const Array<T>& points, const Array<T>& K, const Array<T>& R, const Array<T>& t,
                    const Array<T>& uv) {
  check_shape(uv, "uv", {-1, -1, 2});
  const py::ssize_t B = uv.shape(0), N = uv.shape(1);
  check_shape(points, "points", {-1, N, 3});
  check_shape(K, "K", {-1, 3, 3});
  check_shape(R, "R", {-1, 3, 3});
  check_shape(t, "t", {-1, 3});
  check_lead(points, "points", B);
  check_lead(K, "K", B);
  check_lead(R, "R", B);
  check_lead(t, "t", B);
  T* out = out_ptr(uv, "uv", {B, N, 2});
  check_intrinsics(K.data(), K.shape(0));
  for (py::ssize_t i = 0; i < R.size(); ++i)
    require(std::isfinite(static_cast<double>(R.data()[i])), "R: expected finite values, got NaN or inf");
  for (py::ssize_t i = 0; i < t.size(); ++i)
    require(std::isfinite(static_cast<double>(t.data()[i])), "t: expected finite values, got NaN or inf");
  const bool shared_points = points.shape(0) == 1;
  const py::ssize_t Bk = K.shape(0), Br = R.shape(0), Bt = t.shape(0);
  int bad = 0;
  const T nan = std::numeric_limits<T>::quiet_NaN();
#pragma omp parallel for schedule(static) reduction(| : bad) if (B * N >= 65536)
  for (py::ssize_t b = 0; b < B; ++b) {
    // the pose and intrinsics folded into one 3x4 map, in T: x_img = K (R x + t)
    const Mat3 Kb = load3x3(K.data() + 9 * (Bk == 1 ? 0 : b));
    const Mat3 Rb = load3x3(R.data() + 9 * (Br == 1 ? 0 : b));
    const T* tp = t.data() + 3 * (Bt == 1 ? 0 : b);
    const Vec3 tb(tp[0], tp[1], tp[2]);
    const Mat3 KR = Kb * Rb;
    const Vec3 Kt = Kb * tb;
    const T a0 = KR(0, 0), a1 = KR(0, 1), a2 = KR(0, 2), a3 = Kt[0];
    const T b0 = KR(1, 0), b1 = KR(1, 1), b2 = KR(1, 2), b3 = Kt[1];
    const T c0 = Rb(2, 0), c1 = Rb(2, 1), c2 = Rb(2, 2), c3 = tb[2];
    const T* p = points.data() + (shared_points ? 0 : b * N * 3);
    T* o = out + b * N * 2;
    int bad_b = 0;
#pragma omp simd reduction(| : bad_b)
    for (py::ssize_t i = 0; i < N; ++i) {
      const T x = p[3 * i], y = p[3 * i + 1], z = p[3 * i + 2];
      bad_b |= !(std::abs(x) + std::abs(y) + std::abs(z) <= std::numeric_limits<T>::max());
      const T zc = c0 * x + c1 * y + c2 * z + c3;
      const T inv = T(1) / zc;
      const bool front = zc > 0;
      o[2 * i] = front ? (a0 * x + a1 * y + a2 * z + a3) * inv : nan;
      o[2 * i + 1] = front ? (b0 * x + b1 * y + b2 * z + b3) * inv : nan;
    }
    bad |= bad_b;
  }
  require(!bad, "points: expected finite values, got NaN or inf");
}

#define PYMESHPOSE_CAMERA(T)                                                                                    \
  template void check_intrinsics<T>(const T*, py::ssize_t);                                                     \
  template void ray_rotation_forward<T>(const Array<T>&, const Array<T>&, const Array<T>&, const Array<T>&);    \
  template void ray_rotation_backward<T>(const Array<T>&, const Array<T>&, const Array<T>&, const Array<T>&,    \
                                         const Array<T>&, const Array<T>&);                                     \
  template void project_points<T>(const Array<T>&, const Array<T>&, const Array<T>&, const Array<T>&,           \
                                  const Array<T>&);
PYMESHPOSE_CAMERA(float)
PYMESHPOSE_CAMERA(double)
#undef PYMESHPOSE_CAMERA

}  // namespace pymeshpose
