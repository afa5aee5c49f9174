#include "render/rasterizer.hpp"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include "common/parallel.hpp"

namespace pymeshpose {
namespace {

// Vertices snap to 1/256 px (as on GPUs), so edge functions are exact 64-bit integers: the
// top-left rule then decides ties exactly and shared edges are watertight.
constexpr int kSubBits = 8;
constexpr int64_t kOne = int64_t(1) << kSubBits;
// Triangles reaching further than this from the canvas origin (in px) are clipped to it, which
// keeps fixed-point coordinates below 2^29 and edge-function products below 2^60.
constexpr double kGuard = double(int64_t(1) << 21);
constexpr double kFixedLimit = double(int64_t(1) << 30);

struct Camera {
  double fx, s, cx, fy, cy;
  int64_t ox, oy;
  double near;
};

struct ScreenVertex {
  int32_t x, y;  // canvas position in 1/256 px; the centre of pixel (i, j) is (256 j, 256 i)
  double w;      // 1 / z
};

// Every vertex, original or made by clipping, goes through this one out-of-line function, so a
// vertex shared by two triangles gets bit-identical coordinates whichever path draws each of them
// (inlined copies could be contracted to FMAs differently). The origin is subtracted after
// snapping, which makes a canvas shifted by an integer origin an exact crop of the image.
// Returns whether the vertex lies within the guard band.
__attribute__((noinline)) bool project(const Camera& cam, const double* p, ScreenVertex* out) {
  const double w = 1.0 / p[2];
  const double u = (cam.fx * p[0] + cam.s * p[1]) * w + cam.cx;
  const double v = cam.fy * p[1] * w + cam.cy;
  double x = std::nearbyint(u * kOne) - double(cam.ox * kOne);
  double y = std::nearbyint(v * kOne) - double(cam.oy * kOne);
  const bool inside = std::abs(x) <= kGuard * kOne && std::abs(y) <= kGuard * kOne;
  // Points just past the band after clipping (rounding) stay representable; NaN maps to a bound.
  x = x >= -kFixedLimit ? (x <= kFixedLimit ? x : kFixedLimit) : -kFixedLimit;
  y = y >= -kFixedLimit ? (y <= kFixedLimit ? y : kFixedLimit) : -kFixedLimit;
  out->x = static_cast<int32_t>(x);
  out->y = static_cast<int32_t>(y);
  out->w = w;
  return inside;
}

// Threads split the image into interleaved blocks of 8 rows (block b belongs to thread b % bands), so
// that objects, which cover a small part of the image, spread over all threads. Each thread draws
// every face in order into its own rows: the image does not depend on the thread count.
constexpr int kBlockShift = 3;
constexpr int64_t kBlockRows = int64_t(1) << kBlockShift;

struct Target {
  float* zbuf;     // 1 / z of the nearest fragment, 0 where empty
  int32_t* idbuf;  // its face or object id, or nullptr when not needed
  int64_t height, width;
  int64_t band, bands;     // this thread's block residue, number of threads
  int64_t i0, i1, j0, j1;  // rows and columns touched so far (inclusive; empty while i0 > i1)
};

// floor(a / 256) and ceil(a / 256) for any sign (arithmetic shift).
inline int64_t floor_px(int64_t a) { return a >> kSubBits; }
inline int64_t ceil_px(int64_t a) { return -((-a) >> kSubBits); }

struct Edge {
  int64_t e, step_x, step_y;  // biased edge function at the first pixel and its per-pixel steps
  int64_t raw;                // unbiased value at the first pixel
};

// Edge p -> q: E(x, y) = dx (y - p.y) - dy (x - p.x) > 0 inside a triangle of positive area.
// A top edge (dy == 0, dx > 0) or left edge (dy < 0) also owns centres on it (bias 0, else -1).
inline Edge make_edge(const ScreenVertex& p, const ScreenVertex& q, int64_t x0, int64_t y0) {
  const int64_t dx = int64_t(q.x) - p.x, dy = int64_t(q.y) - p.y;
  Edge e;
  e.raw = dx * (y0 - p.y) - dy * (x0 - p.x);
  e.e = e.raw - ((dy < 0 || (dy == 0 && dx > 0)) ? 0 : 1);
  e.step_x = -dy * kOne;
  e.step_y = dx * kOne;
  return e;
}

template <bool kIds>
void raster_triangle(Target& tg, const ScreenVertex& a, ScreenVertex b, ScreenVertex c, int32_t id) {
  const int64_t j0 = std::max<int64_t>(ceil_px(std::min({a.x, b.x, c.x})), 0);
  const int64_t j1 = std::min<int64_t>(floor_px(std::max({a.x, b.x, c.x})), tg.width - 1);
  if (j0 > j1) return;
  int64_t i0 = std::max<int64_t>(ceil_px(std::min({a.y, b.y, c.y})), 0);
  const int64_t i1 = std::min<int64_t>(floor_px(std::max({a.y, b.y, c.y})), tg.height - 1);
  if (tg.bands > 1) {  // first row of this thread's blocks at or after i0
    const int64_t block = i0 >> kBlockShift, ahead = (tg.band - block % tg.bands + tg.bands) % tg.bands;
    if (ahead) i0 = (block + ahead) << kBlockShift;
  }
  if (i0 > i1) return;
  int64_t area = (int64_t(b.x) - a.x) * (int64_t(c.y) - a.y) - (int64_t(b.y) - a.y) * (int64_t(c.x) - a.x);
  if (area == 0) return;
  if (area < 0) {  // both faces are drawn: BOP meshes are not consistently oriented
    std::swap(b, c);
    area = -area;
  }
  const int64_t x0 = j0 * kOne, y0 = i0 * kOne;
  Edge e0 = make_edge(b, c, x0, y0), e1 = make_edge(c, a, x0, y0), e2 = make_edge(a, b, x0, y0);
  // 1/z is affine in the image: w = (E0 w_a + E1 w_b + E2 w_c) / area (barycentrics E_k / area).
  const double inv = 1.0 / double(area);
  const double ca = a.w * inv, cb = b.w * inv, cc = c.w * inv;
  double w_row = double(e0.raw) * ca + double(e1.raw) * cb + double(e2.raw) * cc;
  const double w_dx = double(e0.step_x) * ca + double(e1.step_x) * cb + double(e2.step_x) * cc;
  const double w_dy = double(e0.step_y) * ca + double(e1.step_y) * cb + double(e2.step_y) * cc;
  int64_t r0 = e0.e, r1 = e1.e, r2 = e2.e;
  const int64_t skip = kBlockRows * (tg.bands - 1);  // rows of the other threads after each block
  for (int64_t i = i0; i <= i1;) {
    float* zrow = tg.zbuf + i * tg.width;
    int32_t* idrow = kIds ? tg.idbuf + i * tg.width : nullptr;
    int64_t f0 = r0, f1 = r1, f2 = r2;
    double w = w_row;
    for (int64_t j = j0; j <= j1; ++j) {
      if ((f0 | f1 | f2) >= 0) {
        const float wf = static_cast<float>(w);
        if (wf > zrow[j]) {
          zrow[j] = wf;
          if (kIds) idrow[j] = id;
        }
      }
      f0 += e0.step_x;
      f1 += e1.step_x;
      f2 += e2.step_x;
      w += w_dx;
    }
    int64_t rows = 1;
    if (((++i) & (kBlockRows - 1)) == 0 && skip) {
      i += skip;
      rows += skip;
    }
    r0 += e0.step_y * rows;
    r1 += e1.step_y * rows;
    r2 += e2.step_y * rows;
    w_row += w_dy * double(rows);
  }
  tg.i0 = std::min(tg.i0, i0);
  tg.i1 = std::max(tg.i1, i1);
  tg.j0 = std::min(tg.j0, j0);
  tg.j1 = std::max(tg.j1, j1);
}

// Clips the camera-space triangle (a, b, c) to z >= near and to the guard band, projects the
// polygon left and draws it as a fan. Out of line, so that the intersection of an edge with a plane
// is computed by one piece of code for both triangles that share the edge.
template <bool kIds>
__attribute__((noinline)) void raster_clipped(Target& tg, const Camera& cam, const double* a, const double* b,
                                              const double* c, int32_t id) {
  // Kept half-spaces n . p + d >= 0; the guard-band planes hold for z > 0, after the near plane.
  const double band_x_lo = double(cam.ox) - kGuard, band_x_hi = double(cam.ox) + kGuard;
  const double band_y_lo = double(cam.oy) - kGuard, band_y_hi = double(cam.oy) + kGuard;
  const double planes[5][4] = {
      {0.0, 0.0, 1.0, -cam.near},
      {cam.fx, cam.s, cam.cx - band_x_lo, 0.0},
      {-cam.fx, -cam.s, band_x_hi - cam.cx, 0.0},
      {0.0, cam.fy, cam.cy - band_y_lo, 0.0},
      {0.0, -cam.fy, band_y_hi - cam.cy, 0.0},
  };
  double poly[8][3], next[8][3];
  int n = 3;
  std::memcpy(poly[0], a, sizeof(poly[0]));
  std::memcpy(poly[1], b, sizeof(poly[1]));
  std::memcpy(poly[2], c, sizeof(poly[2]));
  for (const auto& pl : planes) {
    double d[8];
    bool any_out = false;
    for (int k = 0; k < n; ++k) {
      d[k] = pl[0] * poly[k][0] + pl[1] * poly[k][1] + pl[2] * poly[k][2] + pl[3];
      any_out |= !(d[k] >= 0.0);
    }
    if (!any_out) continue;
    int m = 0;
    for (int k = 0; k < n; ++k) {
      const int l = (k + 1) % n;
      const bool in_k = d[k] >= 0.0, in_l = d[l] >= 0.0;
      if (in_k) std::memcpy(next[m++], poly[k], sizeof(next[0]));
      if (in_k != in_l) {
        // Canonical endpoint order: the neighbouring triangle gets the same point.
        const double *p = poly[k], *q = poly[l];
        double dp = d[k], dq = d[l];
        if (std::lexicographical_compare(q, q + 3, p, p + 3)) {
          std::swap(p, q);
          std::swap(dp, dq);
        }
        const double t = dp / (dp - dq);
        for (int r = 0; r < 3; ++r) next[m][r] = p[r] + t * (q[r] - p[r]);
        ++m;
      }
    }
    n = m;
    if (n < 3) return;
    std::memcpy(poly, next, sizeof(double) * 3 * n);
  }
  ScreenVertex sv[8];
  for (int k = 0; k < n; ++k) {
    if (!(poly[k][2] > 0.0) || !std::isfinite(poly[k][0]) || !std::isfinite(poly[k][1])) return;
    project(cam, poly[k], &sv[k]);
  }
  for (int k = 1; k + 1 < n; ++k) raster_triangle<kIds>(tg, sv[0], sv[k], sv[k + 1], id);
}

std::string object_name(int64_t k, const char* field) {
  return "objects[" + std::to_string(k) + "]." + field;
}

void check_offsets(const Array<int64_t>& offsets, const char* name, int64_t total, const char* what) {
  const int64_t* o = offsets.data();
  const int64_t n = offsets.shape(0) - 1;
  require(o[0] == 0, std::string(name) + ": expected to start at 0, got " + std::to_string(o[0]));
  for (int64_t k = 0; k < n; ++k)
    if (o[k + 1] < o[k])
      throw std::invalid_argument(std::string(name) + ": expected non-decreasing offsets, got " +
                                  std::to_string(o[k + 1]) + " after " + std::to_string(o[k]));
  require(o[n] == total, std::string(name) + ": expected to end at the number of " + what + " (" +
                             std::to_string(total) + "), got " + std::to_string(o[n]));
}

template <typename T>
inline double to_double(T x) {
  return static_cast<double>(x);
}

inline void cross(const double* a, const double* b, double* out) {
  out[0] = a[1] * b[2] - a[2] * b[1];
  out[1] = a[2] * b[0] - a[0] * b[2];
  out[2] = a[0] * b[1] - a[1] * b[0];
}

inline double dot(const double* a, const double* b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

// Colour of the visible point of a face at a canvas pixel, from the camera-space vertices A, B, C:
// the barycentrics of the point where the pixel's ray d meets the plane of the face are
// proportional to d . (B x C), d . (C x A), d . (A x B) (perspective-correct, and valid for faces
// drawn clipped). What depends on the face only is kept while consecutive pixels share it.
template <typename T>
struct ShadeParams {
  const double* cam;          // (V, 3) camera-space vertices
  const double* cam_normals;  // (V, 3) camera-space vertex normals or nullptr
  const uint8_t* smooth;      // (N,) or nullptr
  const T* colors;            // (V, 3) or nullptr
  const int64_t* faces;
  const int64_t* vertex_offsets;
  double inv_fx, s, cx, inv_fy, cy, ox, oy;
  double light[3];  // unit
  double ambient, diffuse;
};

template <typename T>
class Shader {
 public:
  explicit Shader(const ShadeParams<T>& params) : p_(params) {}

  void shade(int64_t o, int64_t f, int64_t i, int64_t j, uint8_t* out) {
    if (f != face_) load(o, f);
    const double y = (double(i) + p_.oy - p_.cy) * p_.inv_fy;
    const double d[3] = {(double(j) + p_.ox - p_.cx - p_.s * y) * p_.inv_fx, y, 1.0};
    double l[3] = {dot(d, bc_), dot(d, ca_), dot(d, ab_)};
    // Snapping can put a centre a hair outside the exact triangle: clamp to it.
    const double sign = l[0] + l[1] + l[2] >= 0.0 ? 1.0 : -1.0;
    double sum = 0.0;
    for (double& x : l) sum += (x = std::max(x * sign, 0.0));
    if (!(sum > 0.0)) {
      l[0] = l[1] = l[2] = 1.0 / 3.0;
    } else {
      const double inv = 1.0 / sum;
      for (double& x : l) x *= inv;
    }
    double shade = flat_shade_;
    if (normals_[0] != nullptr) {
      double n[3];
      for (int r = 0; r < 3; ++r) n[r] = l[0] * normals_[0][r] + l[1] * normals_[1][r] + l[2] * normals_[2][r];
      const double len = std::sqrt(dot(n, n));
      if (len > 0.0) shade = p_.ambient + p_.diffuse * std::abs(dot(n, p_.light)) / len;
    }
    for (int r = 0; r < 3; ++r) {
      const double c = l[0] * color_[0][r] + l[1] * color_[1][r] + l[2] * color_[2][r];
      out[r] = static_cast<uint8_t>(std::min(std::max(c * shade, 0.0), 1.0) * 255.0 + 0.5);
    }
  }

 private:
  ShadeParams<T> p_;
  int64_t face_ = -1;
  // set by load() before the first use (face_ = -1 matches no face); initialised only to keep GCC's
  // -Wmaybe-uninitialized quiet at -O3 -g, which cannot see that
  double bc_[3]{}, ca_[3]{}, ab_[3]{}, color_[3][3]{}, flat_shade_ = 0.0;
  const double* normals_[3]{};

  void load(int64_t o, int64_t f) {
    face_ = f;
    const int64_t vo = p_.vertex_offsets[o];
    const int64_t v[3] = {vo + p_.faces[3 * f], vo + p_.faces[3 * f + 1], vo + p_.faces[3 * f + 2]};
    const double *A = p_.cam + 3 * v[0], *B = p_.cam + 3 * v[1], *C = p_.cam + 3 * v[2];
    cross(B, C, bc_);
    cross(C, A, ca_);
    cross(A, B, ab_);
    for (int k = 0; k < 3; ++k)
      for (int r = 0; r < 3; ++r) color_[k][r] = p_.colors != nullptr ? to_double(p_.colors[3 * v[k] + r]) : 1.0;
    const bool use_normals = p_.cam_normals != nullptr && p_.smooth[o];
    for (int k = 0; k < 3; ++k) normals_[k] = use_normals ? p_.cam_normals + 3 * v[k] : nullptr;
    const double e1[3] = {B[0] - A[0], B[1] - A[1], B[2] - A[2]};
    const double e2[3] = {C[0] - A[0], C[1] - A[1], C[2] - A[2]};
    double n[3];
    cross(e1, e2, n);
    const double len = std::sqrt(dot(n, n));
    flat_shade_ = p_.ambient + p_.diffuse * (len > 0.0 ? std::abs(dot(n, p_.light)) / len : 0.0);
  }
};

// Thread-local scratch: no allocation per call once warm, safe with the GIL released.
struct Scratch {
  std::vector<double> cam, cam_normals;
  std::vector<ScreenVertex> screen;
  std::vector<uint8_t> state;  // per vertex: 0 behind the near plane, 1 drawable, 2 outside the band
  std::vector<float> zbuf;
  std::vector<int32_t> idbuf;
};

Scratch& scratch() {
  thread_local Scratch s;
  return s;
}

}  // namespace

template <typename T>
void rasterize(const Array<T>& vertices, const Array<int64_t>& faces, const Array<int64_t>& vertex_offsets,
               const Array<int64_t>& face_offsets, const Array<double>& rotations,
               const Array<double>& translations, const std::optional<Array<T>>& colors,
               const std::optional<Array<T>>& normals, const std::optional<Array<uint8_t>>& smooth,
               const Array<double>& K, int64_t height, int64_t width, int64_t origin_x, int64_t origin_y,
               double near, const Array<double>& light, double ambient, double diffuse,
               const Array<uint8_t>& background, const std::optional<Array<uint8_t>>& rgb,
               const std::optional<Array<float>>& depth, const std::optional<Array<int32_t>>& ids) {
  // ---- validation (the Python wrapper checks first; this entry point must be safe on its own)
  const T* V = in_ptr(vertices, "vertices", {-1, 3});
  const int64_t* F = in_ptr(faces, "faces", {-1, 3});
  const int64_t nv = vertices.shape(0), nf = faces.shape(0);
  check_shape(vertex_offsets, "vertex_offsets", {-1});
  require(vertex_offsets.shape(0) >= 1, "vertex_offsets: expected shape (N + 1,), got (0,)");
  const int64_t n_obj = vertex_offsets.shape(0) - 1;
  const int64_t* VO = vertex_offsets.data();
  const int64_t* FO = in_ptr(face_offsets, "face_offsets", {n_obj + 1});
  check_offsets(vertex_offsets, "vertex_offsets", nv, "vertices");
  check_offsets(face_offsets, "face_offsets", nf, "faces");
  require(nf < int64_t(std::numeric_limits<int32_t>::max()),
          "faces: expected fewer than 2^31 - 1 faces in one call, got " + std::to_string(nf));
  const double* Rs = in_ptr(rotations, "rotations", {n_obj, 3, 3});
  const double* ts = in_ptr(translations, "translations", {n_obj, 3});
  const T* Cs = colors ? in_ptr(*colors, "colors", {nv, 3}) : nullptr;
  require(normals.has_value() == smooth.has_value(), "normals, smooth: expected both or neither");
  const T* Ns = normals ? in_ptr(*normals, "normals", {nv, 3}) : nullptr;
  const uint8_t* SM = smooth ? in_ptr(*smooth, "smooth", {n_obj}) : nullptr;
  require(height >= 1 && height <= kRenderMaxSide && width >= 1 && width <= kRenderMaxSide,
          "height, width: expected integers in [1, " + std::to_string(kRenderMaxSide) + "], got " +
              std::to_string(height) + ", " + std::to_string(width));
  require(height * width <= kRenderMaxPixels, "height * width: expected at most " +
                                                  std::to_string(kRenderMaxPixels) + " pixels, got " +
                                                  std::to_string(height * width));
  require(std::abs(origin_x) <= kRenderMaxOrigin && std::abs(origin_y) <= kRenderMaxOrigin,
          "origin: expected |x|, |y| <= " + std::to_string(kRenderMaxOrigin) + ", got " +
              std::to_string(origin_x) + ", " + std::to_string(origin_y));
  const double* k = in_ptr(K, "K", {3, 3});
  bool k_ok = true;
  for (int r = 0; r < 9; ++r) k_ok &= std::isfinite(k[r]);
  require(k_ok && k[0] > 0.0 && k[4] > 0.0 && k[3] == 0.0 && k[6] == 0.0 && k[7] == 0.0 && k[8] == 1.0,
          "K: expected a finite pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0");
  require(std::isfinite(near) && near > 0.0, "near: expected a finite value > 0, got " + std::to_string(near));
  const double* L = in_ptr(light, "light", {3});
  const double light_len = std::sqrt(L[0] * L[0] + L[1] * L[1] + L[2] * L[2]);
  require(std::isfinite(light_len) && light_len > 0.0, "light: expected a finite non-zero direction");
  require(std::isfinite(ambient) && ambient >= 0.0 && std::isfinite(diffuse) && diffuse >= 0.0,
          "ambient, diffuse: expected finite values >= 0");
  const uint8_t* bg = in_ptr(background, "background", {3});
  uint8_t* out_rgb = rgb ? out_ptr(*rgb, "rgb", {height, width, 3}) : nullptr;
  float* out_depth = depth ? out_ptr(*depth, "depth", {height, width}) : nullptr;
  int32_t* out_ids = ids ? out_ptr(*ids, "ids", {height, width}) : nullptr;
  for (int64_t o = 0; o < n_obj; ++o) {
    const int64_t n = VO[o + 1] - VO[o];
    for (int64_t f = FO[o] * 3; f < FO[o + 1] * 3; ++f)
      if (F[f] < 0 || F[f] >= n)
        throw std::invalid_argument(object_name(o, "faces") + ": expected indices in [0, " + std::to_string(n) +
                                    "), got " + std::to_string(F[f]));
    bool pose_ok = true;
    for (int r = 0; r < 9; ++r) pose_ok &= std::isfinite(Rs[9 * o + r]);
    for (int r = 0; r < 3; ++r) pose_ok &= std::isfinite(ts[3 * o + r]);
    if (!pose_ok) throw std::invalid_argument(object_name(o, "R, t") + ": expected finite values, got NaN or inf");
  }

  // ---- per-vertex values: checked first (no exception may leave a parallel region)
  for (int64_t o = 0; o < n_obj; ++o) {
    for (int64_t v = VO[o]; v < VO[o + 1]; ++v) {
      const T* x = V + 3 * v;
      if (!(std::isfinite(x[0]) && std::isfinite(x[1]) && std::isfinite(x[2])))
        throw std::invalid_argument(object_name(o, "vertices") + ": expected finite values, got NaN or inf at vertex " +
                                    std::to_string(v - VO[o]));
      if (Cs != nullptr)
        for (int r = 0; r < 3; ++r) {
          const double c = to_double(Cs[3 * v + r]);
          if (!(c >= 0.0 && c <= 1.0))
            throw std::invalid_argument(object_name(o, "colors") + ": expected values in [0, 1], got " +
                                        std::to_string(c) + " at vertex " + std::to_string(v - VO[o]));
        }
      if (Ns != nullptr) {
        const T* n = Ns + 3 * v;
        if (!(std::isfinite(n[0]) && std::isfinite(n[1]) && std::isfinite(n[2])))
          throw std::invalid_argument(object_name(o, "normals") + ": expected finite values, got NaN or inf at vertex " +
                                      std::to_string(v - VO[o]));
      }
    }
  }

  // One fork per call and no barrier inside: on a busy machine every barrier can cost a time slice.
  const int64_t npx = height * width;
  const int threads = get_num_threads();
  const int nt = (threads > 1 && (nf >= 32768 || npx >= (int64_t(1) << 20))) ? threads : 1;

  // ---- vertices to the camera frame, projected once
  Scratch& sc = scratch();
  const bool want_rgb = out_rgb != nullptr;
  sc.cam.resize(3 * nv);
  sc.screen.resize(nv);
  sc.state.resize(nv);
  if (want_rgb && Ns != nullptr) sc.cam_normals.resize(3 * nv);
  const Camera cam{k[0], k[1], k[2], k[4], k[5], origin_x, origin_y, near};
  int64_t overflow = -1;
  for (int64_t o = 0; o < n_obj; ++o) {
    const double* R = Rs + 9 * o;
    const double* t = ts + 3 * o;
    const bool rotate_normals = want_rgb && Ns != nullptr && SM[o];
    bool bad = false;
#pragma omp parallel for num_threads(nt) reduction(|| : bad) if (VO[o + 1] - VO[o] >= 65536)
    for (int64_t v = VO[o]; v < VO[o + 1]; ++v) {
      const double x = to_double(V[3 * v]), y = to_double(V[3 * v + 1]), z = to_double(V[3 * v + 2]);
      double* p = &sc.cam[3 * v];
      for (int r = 0; r < 3; ++r) p[r] = R[3 * r] * x + R[3 * r + 1] * y + R[3 * r + 2] * z + t[r];
      bad = bad || !(std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]));
      if (p[2] >= near)
        sc.state[v] = project(cam, p, &sc.screen[v]) ? 1 : 2;
      else
        sc.state[v] = 0;
      if (rotate_normals) {
        const double a = to_double(Ns[3 * v]), b = to_double(Ns[3 * v + 1]), c = to_double(Ns[3 * v + 2]);
        for (int r = 0; r < 3; ++r) sc.cam_normals[3 * v + r] = R[3 * r] * a + R[3 * r + 1] * b + R[3 * r + 2] * c;
      }
    }
    if (bad && overflow < 0) overflow = o;
  }
  if (overflow >= 0) throw std::invalid_argument(object_name(overflow, "vertices") + ": camera-frame coordinates overflow");
  if (!want_rgb && out_ids == nullptr && out_depth == nullptr) return;

  // ---- buffers: the outputs themselves where requested, scratch otherwise
  const bool need_ids = want_rgb || out_ids != nullptr;
  float* zbuf = out_depth;
  if (zbuf == nullptr) {
    sc.zbuf.resize(npx);
    zbuf = sc.zbuf.data();
  }
  int32_t* idbuf = out_ids;
  if (need_ids && idbuf == nullptr) {
    sc.idbuf.resize(npx);
    idbuf = sc.idbuf.data();
  }
  const bool grey = bg[0] == bg[1] && bg[1] == bg[2];
  const ShadeParams<T> shading{sc.cam.data(), (want_rgb && Ns != nullptr) ? sc.cam_normals.data() : nullptr, SM, Cs, F, VO,
                          1.0 / k[0], k[1], k[2], 1.0 / k[4], k[5], double(origin_x), double(origin_y),
                          {L[0] / light_len, L[1] / light_len, L[2] / light_len}, ambient, diffuse};

  // ---- each thread clears, draws (every face, in object then face order) and resolves its rows
#pragma omp parallel num_threads(nt)
  {
    Target tg{zbuf, idbuf, height, width, omp_get_thread_num(), omp_get_num_threads(), height, -1, width, -1};
    for (int64_t i0 = tg.band * kBlockRows; i0 < height; i0 += tg.bands * kBlockRows) {
      const int64_t i1 = std::min(i0 + kBlockRows, height);
      std::fill(zbuf + i0 * width, zbuf + i1 * width, 0.0f);
      if (idbuf != nullptr) std::fill(idbuf + i0 * width, idbuf + i1 * width, -1);
      if (want_rgb) {
        if (grey) {
          std::memset(out_rgb + 3 * i0 * width, bg[0], 3 * (i1 - i0) * width);
        } else {
          for (int64_t p = i0 * width; p < i1 * width; ++p) std::memcpy(out_rgb + 3 * p, bg, 3);
        }
      }
    }
    for (int64_t o = 0; o < n_obj; ++o) {
      const int64_t vo = VO[o];
      for (int64_t f = FO[o]; f < FO[o + 1]; ++f) {
        const int64_t ia = vo + F[3 * f], ib = vo + F[3 * f + 1], ic = vo + F[3 * f + 2];
        // Ties keep the first fragment; with RGB the face is kept (ids are resolved below).
        const int32_t id = static_cast<int32_t>(want_rgb ? f : o);
        const uint8_t sa = sc.state[ia], sb = sc.state[ib], scc = sc.state[ic];
        if ((sa & sb & scc) == 1) {
          if (need_ids)
            raster_triangle<true>(tg, sc.screen[ia], sc.screen[ib], sc.screen[ic], id);
          else
            raster_triangle<false>(tg, sc.screen[ia], sc.screen[ib], sc.screen[ic], id);
        } else if ((sa | sb | scc) != 0) {
          const double *a = &sc.cam[3 * ia], *b = &sc.cam[3 * ib], *c = &sc.cam[3 * ic];
          if (need_ids)
            raster_clipped<true>(tg, cam, a, b, c, id);
          else
            raster_clipped<false>(tg, cam, a, b, c, id);
        }
      }
    }
    // Resolve: depth from 1/z, colours of the visible points, face -> object ids.
    if (tg.i0 <= tg.i1 && (want_rgb || out_depth != nullptr)) {
      Shader<T> shader(shading);
      int64_t obj = 0;
      for (int64_t i = tg.i0; i <= tg.i1; ++i) {
        if (((i >> kBlockShift) % tg.bands) != tg.band) continue;
        for (int64_t j = tg.j0; j <= tg.j1; ++j) {
          const int64_t p = i * width + j;
          if (out_depth != nullptr) {
            const float w = zbuf[p];
            zbuf[p] = w > 0.0f ? 1.0f / w : 0.0f;
          }
          if (!want_rgb) continue;
          const int32_t f = idbuf[p];
          if (f < 0) continue;
          if (f < FO[obj] || f >= FO[obj + 1]) obj = std::upper_bound(FO, FO + n_obj + 1, int64_t(f)) - FO - 1;
          shader.shade(obj, f, i, j, out_rgb + 3 * p);
          if (out_ids != nullptr) idbuf[p] = static_cast<int32_t>(obj);
        }
      }
    }
  }
}

template void rasterize<float>(const Array<float>&, const Array<int64_t>&, const Array<int64_t>&,
                               const Array<int64_t>&, const Array<double>&, const Array<double>&,
                               const std::optional<Array<float>>&, const std::optional<Array<float>>&,
                               const std::optional<Array<uint8_t>>&, const Array<double>&, int64_t, int64_t,
                               int64_t, int64_t, double, const Array<double>&, double, double,
                               const Array<uint8_t>&, const std::optional<Array<uint8_t>>&,
                               const std::optional<Array<float>>&, const std::optional<Array<int32_t>>&);
template void rasterize<double>(const Array<double>&, const Array<int64_t>&, const Array<int64_t>&,
                                const Array<int64_t>&, const Array<double>&, const Array<double>&,
                                const std::optional<Array<double>>&, const std::optional<Array<double>>&,
                                const std::optional<Array<uint8_t>>&, const Array<double>&, int64_t, int64_t,
                                int64_t, int64_t, double, const Array<double>&, double, double,
                                const Array<uint8_t>&, const std::optional<Array<uint8_t>>&,
                                const std::optional<Array<float>>&, const std::optional<Array<int32_t>>&);

}  // namespace pymeshpose
