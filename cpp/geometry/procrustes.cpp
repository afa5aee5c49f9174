#include "geometry/procrustes.hpp"

#include <Eigen/LU>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>
#include <type_traits>

#include "common/simd.hpp"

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

enum Status : int { kOk = 0, kBadWeights, kNegativeWeights, kBadSrc, kBadDst, kOverflow32, kOverflow64 };

// Weighted sums over one item's points, relative to its first point (x'_i = src_i - src_0,
// y'_i = dst_i - dst_0): W, sum w x', sum w y', sum w y' x'^T (row-major), and min w.
struct Moments {
  double W = 0, wmin = 0, cs[3] = {0, 0, 0}, cd[3] = {0, 0, 0}, m[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
};

// The products and partial sums are in T: for float input over blocks of kFloatBlock points (the
// block sums then go to double), which keeps the relative error of M near float32's own rounding
// (~1e-7) at twice the speed of double lanes; double input is one block.
constexpr py::ssize_t kFloatBlock = 64;

// Below this many points in the batch (~0.1 ms of work) a parallel region costs more than it saves,
// and far more when other processes keep the cores busy.
constexpr py::ssize_t kParallelPoints = 32768;

// Adds points [begin, end) to `mo`; scalar accumulators that `omp simd` reorders into vector lanes.
template <typename T, bool Weighted>
void accumulate_range(const T* s, const T* d, const T* w, py::ssize_t begin, py::ssize_t end, Moments& mo) {
  constexpr py::ssize_t block = std::is_same<T, float>::value ? kFloatBlock : std::numeric_limits<py::ssize_t>::max();
  const T s0 = s[0], s1 = s[1], s2 = s[2], d0 = d[0], d1 = d[1], d2 = d[2];
  while (begin < end) {
    const py::ssize_t stop = begin + std::min(block, end - begin);
    T w_sum = 0, w_min = 0, c0 = 0, c1 = 0, c2 = 0, e0 = 0, e1 = 0, e2 = 0;
    T m0 = 0, m1 = 0, m2 = 0, m3 = 0, m4 = 0, m5 = 0, m6 = 0, m7 = 0, m8 = 0;
#pragma omp simd reduction(+ : w_sum, c0, c1, c2, e0, e1, e2, m0, m1, m2, m3, m4, m5, m6, m7, m8) reduction(min : w_min)
    for (py::ssize_t i = begin; i < stop; ++i) {
      const T wi = Weighted ? w[i] : T(1);
      const T x0 = s[3 * i] - s0, x1 = s[3 * i + 1] - s1, x2 = s[3 * i + 2] - s2;
      const T y0 = wi * (d[3 * i] - d0), y1 = wi * (d[3 * i + 1] - d1), y2 = wi * (d[3 * i + 2] - d2);
      w_sum += wi;
      w_min = wi < w_min ? wi : w_min;
      c0 += wi * x0; c1 += wi * x1; c2 += wi * x2;
      e0 += y0; e1 += y1; e2 += y2;
      m0 += y0 * x0; m1 += y0 * x1; m2 += y0 * x2;
      m3 += y1 * x0; m4 += y1 * x1; m5 += y1 * x2;
      m6 += y2 * x0; m7 += y2 * x1; m8 += y2 * x2;
    }
    const T c[3] = {c0, c1, c2}, e[3] = {e0, e1, e2}, m[9] = {m0, m1, m2, m3, m4, m5, m6, m7, m8};
    for (int k = 0; k < 3; ++k) mo.cs[k] += c[k], mo.cd[k] += e[k];
    for (int k = 0; k < 9; ++k) mo.m[k] += m[k];
    mo.W += w_sum;
    mo.wmin = std::min(mo.wmin, static_cast<double>(w_min));
    begin = stop;
  }
}

#if PYMESHPOSE_X86_SIMD
// The float point loops by hand (procrustes_loops.inc), twice: for baseline x86-64 and for AVX2 + FMA
// (chosen at run time, common/simd.hpp); in the FMA copy each product-and-sum is one instruction.
namespace baseline {
#define PYMESHPOSE_TARGET
#define PYMESHPOSE_MADD(a, b, c) _mm_add_ps(_mm_mul_ps(a, b), c)
#include "geometry/procrustes_loops.inc"
#undef PYMESHPOSE_MADD
#undef PYMESHPOSE_TARGET
}  // namespace baseline
namespace avx2_fma {
#define PYMESHPOSE_TARGET __attribute__((target("avx2,fma")))
#define PYMESHPOSE_MADD(a, b, c) _mm_fmadd_ps(a, b, c)
#include "geometry/procrustes_loops.inc"
#undef PYMESHPOSE_MADD
#undef PYMESHPOSE_TARGET
}  // namespace avx2_fma
#endif

template <typename T, bool Weighted>
Moments accumulate(const T* s, const T* d, const T* w, py::ssize_t N) {
  Moments mo;
  if (N == 0) return mo;
  py::ssize_t done = 0;
#if PYMESHPOSE_X86_SIMD
  if constexpr (std::is_same<T, float>::value)
    done = simd_avx2_fma() ? avx2_fma::accumulate_xyz4<Weighted>(s, d, w, N, mo)
                           : baseline::accumulate_xyz4<Weighted>(s, d, w, N, mo);
#endif
  accumulate_range<T, Weighted>(s, d, w, done, N, mo);
  if (!Weighted) mo.W = static_cast<double>(N);
  return mo;
}

// One item of the forward: centroids, covariance, SVD with the determinant fix. Returns a Status.
// In the shifted coordinates the single pass M = sum_i w_i y'_i x'_i^T - W c'_dst c'_src^T loses no
// accuracy to cancellation (the values are of the size of the point spread, not of the offset
// from the origin), and coincident points give M = 0 exactly: an item is degenerate iff s_1 = 0
// (coincident src or dst points, or W = 0). NaN/inf anywhere make the sums non-finite, which is
// how the values are validated without another pass.
template <typename T>
int forward_item(const T* s, const T* d, const T* w, py::ssize_t N, T* rot, double* aux) {
  const Moments mo = w ? accumulate<T, true>(s, d, w, N) : accumulate<T, false>(s, d, w, N);
  const double W = mo.W;
  const bool ref_ok = N == 0 || std::isfinite(static_cast<double>(s[0]) + s[1] + s[2] + d[0] + d[1] + d[2]);
  if (!ref_ok || !std::isfinite(W + mo.cs[0] + mo.cs[1] + mo.cs[2] + mo.cd[0] + mo.cd[1] + mo.cd[2] + mo.m[0] +
                                mo.m[1] + mo.m[2] + mo.m[3] + mo.m[4] + mo.m[5] + mo.m[6] + mo.m[7] + mo.m[8])) {
    // Which input holds the NaN or inf, found only now (one more pass, on this failure path); with
    // all of them finite, the sums of products overflowed T (float32 from |x| ~ 1e19 on).
    if (w && !all_finite(w, N)) return kBadWeights;
    if (!all_finite(s, 3 * N)) return kBadSrc;
    if (!all_finite(d, 3 * N)) return kBadDst;
    return std::is_same<T, float>::value ? kOverflow32 : kOverflow64;
  }
  if (mo.wmin < 0) return kNegativeWeights;
  Vec3 cs(mo.cs[0], mo.cs[1], mo.cs[2]), cd(mo.cd[0], mo.cd[1], mo.cd[2]);
  Mat3 R = Mat3::Identity(), V = Mat3::Identity();
  Vec3 sv = Vec3::Zero();
  bool degenerate = !(W > 0);
  if (!degenerate) {
    cs /= W;
    cd /= W;
    const Mat3 M = Eigen::Map<const Mat3>(mo.m) - W * cd * cs.transpose();
    Eigen::JacobiSVD<Eigen::Matrix3d> svd(M, Eigen::ComputeFullU | Eigen::ComputeFullV);
    sv = svd.singularValues();
    degenerate = !(sv[0] > 0);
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
  return kOk;
}

void throw_status(int status) {
  switch (status) {
    case kBadWeights: throw std::invalid_argument("weights: expected finite values, got NaN or inf");
    case kNegativeWeights: throw std::invalid_argument("weights: expected values >= 0, got a negative value");
    case kBadSrc: throw std::invalid_argument("src: expected finite values, got NaN or inf");
    case kBadDst: throw std::invalid_argument("dst: expected finite values, got NaN or inf");
    case kOverflow32:
    case kOverflow64:
      throw std::invalid_argument(std::string("src, dst: expected values whose products fit in ") +
                                  (status == kOverflow32 ? "float32" : "float64") +
                                  ", got finite values so large that the sums of (weighted) coordinate products "
                                  "overflow; rescale the points" +
                                  (status == kOverflow32 ? " or use float64" : ""));
    default: return;
  }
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
  // the first error in batch order is reported, whatever the thread count
  py::ssize_t first_bad = B;
  int bad_status = kOk;
#pragma omp parallel for schedule(static) if (B > 1 && B * N >= kParallelPoints)
  for (py::ssize_t b = 0; b < B; ++b) {
    const int status =
        forward_item(s + b * N * 3, d + b * N * 3, w ? w + b * N : nullptr, N, r + b * 9, a + b * kProcrustesAux);
    if (status != kOk) {
#pragma omp critical(procrustes_status)
      if (b < first_bad) first_bad = b, bad_status = status;
    }
  }
  throw_status(bad_status);
}

// The backward's point loop for one item; `c` = (c'_src, c'_dst), the centroids relative to the
// first points, so x_i = (src_i - src_0) - c'_src as in the forward, likewise y_i. In T (float lanes
// for float input: each output is a 3-term dot product, its error stays at the output's rounding).
template <typename T, bool Weighted, bool GS, bool GD, bool GW>
void backward_points(const T* s, const T* d, const T* w, py::ssize_t begin, py::ssize_t N, const Mat3& GM,
                     const double* c, T* gs, T* gd, T* gw) {
  const T g0 = GM(0, 0), g1 = GM(0, 1), g2 = GM(0, 2), g3 = GM(1, 0), g4 = GM(1, 1), g5 = GM(1, 2), g6 = GM(2, 0),
          g7 = GM(2, 1), g8 = GM(2, 2);
  const T s0 = s[0], s1 = s[1], s2 = s[2], d0 = d[0], d1 = d[1], d2 = d[2];
  const T c0 = c[0], c1 = c[1], c2 = c[2], c3 = c[3], c4 = c[4], c5 = c[5];
#pragma omp simd
  for (py::ssize_t i = begin; i < N; ++i) {
    const T x0 = (s[3 * i] - s0) - c0, x1 = (s[3 * i + 1] - s1) - c1, x2 = (s[3 * i + 2] - s2) - c2;
    const T y0 = (d[3 * i] - d0) - c3, y1 = (d[3 * i + 1] - d1) - c4, y2 = (d[3 * i + 2] - d2) - c5;
    const T wi = Weighted ? w[i] : T(1);
    // (dL/dM) x_i and (dL/dM)^T y_i
    const T a0 = g0 * x0 + g1 * x1 + g2 * x2, a1 = g3 * x0 + g4 * x1 + g5 * x2, a2 = g6 * x0 + g7 * x1 + g8 * x2;
    if (GD) {
      gd[3 * i] = wi * a0, gd[3 * i + 1] = wi * a1, gd[3 * i + 2] = wi * a2;
    }
    if (GS) {
      gs[3 * i] = wi * (g0 * y0 + g3 * y1 + g6 * y2);
      gs[3 * i + 1] = wi * (g1 * y0 + g4 * y1 + g7 * y2);
      gs[3 * i + 2] = wi * (g2 * y0 + g5 * y1 + g8 * y2);
    }
    if (GW) gw[i] = y0 * a0 + y1 * a1 + y2 * a2;
  }
}

// Points [0, N) of one item; float without the weights' gradient goes to backward_xyz for all but
// the last point (the compiler's code for the strided loop is about twice as slow).
template <typename T, bool Weighted, bool GS, bool GD, bool GW>
void backward_item(const T* s, const T* d, const T* w, py::ssize_t N, const Mat3& GM, const double* c, T* gs,
                   T* gd, T* gw) {
  py::ssize_t done = 0;
#if PYMESHPOSE_X86_SIMD
  if constexpr (std::is_same<T, float>::value && !GW) {
    float gm[9], cf[6];
    for (int k = 0; k < 9; ++k) gm[k] = static_cast<float>(GM.data()[k]);
    for (int k = 0; k < 6; ++k) cf[k] = static_cast<float>(c[k]);
    if (simd_avx2_fma())
      avx2_fma::backward_xyz<Weighted, GS, GD>(s, d, w, N, gm, cf, gs, gd);
    else
      baseline::backward_xyz<Weighted, GS, GD>(s, d, w, N, gm, cf, gs, gd);
    done = N - 1;
  }
#endif
  backward_points<T, Weighted, GS, GD, GW>(s, d, w, done, N, GM, c, gs, gd, gw);
}

template <typename T, bool Weighted>
void backward_dispatch(const T* s, const T* d, const T* w, py::ssize_t N, const Mat3& GM, const double* o, T* gs,
                       T* gd, T* gw) {
  const int which = (gs ? 1 : 0) | (gd ? 2 : 0) | (Weighted && gw ? 4 : 0);
  switch (which) {
    case 1: return backward_item<T, Weighted, true, false, false>(s, d, w, N, GM, o, gs, gd, gw);
    case 2: return backward_item<T, Weighted, false, true, false>(s, d, w, N, GM, o, gs, gd, gw);
    case 3: return backward_item<T, Weighted, true, true, false>(s, d, w, N, GM, o, gs, gd, gw);
    case 4: return backward_item<T, Weighted, false, false, Weighted>(s, d, w, N, GM, o, gs, gd, gw);
    case 5: return backward_item<T, Weighted, true, false, Weighted>(s, d, w, N, GM, o, gs, gd, gw);
    case 6: return backward_item<T, Weighted, false, true, Weighted>(s, d, w, N, GM, o, gs, gd, gw);
    case 7: return backward_item<T, Weighted, true, true, Weighted>(s, d, w, N, GM, o, gs, gd, gw);
    default: return;
  }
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
#pragma omp parallel for schedule(static) if (B > 1 && B * N >= kParallelPoints)
  for (py::ssize_t b = 0; b < B; ++b) {
    const double* ab = a + b * kProcrustesAux;
    Mat3 G;
    for (int k = 0; k < 9; ++k) G.data()[k] = static_cast<double>(g[b * 9 + k]);
    const Mat3 GM = grad_covariance(ab, G);
    const T* s = s0 + b * N * 3;
    const T* d = d0 + b * N * 3;
    if (N == 0) continue;
    const double* o = ab;  // c'_src, c'_dst
    const py::ssize_t off = b * N;
    if (w0)
      backward_dispatch<T, true>(s, d, w0 + off, N, GM, o, gs ? gs + 3 * off : nullptr, gd ? gd + 3 * off : nullptr,
                                 gw ? gw + off : nullptr);
    else
      backward_dispatch<T, false>(s, d, nullptr, N, GM, o, gs ? gs + 3 * off : nullptr,
                                  gd ? gd + 3 * off : nullptr, nullptr);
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
