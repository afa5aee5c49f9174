#include "graph/laplacian.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "graph/sparse_mm.hpp"

namespace pymeshpose {

namespace {

// Above this, i * V + j could overflow int64 (sqrt(2^63) ~ 3.04e9).
constexpr int64_t kMaxVertices = 3000000000LL;

void check_num_vertices(int64_t num_vertices) {
  require(num_vertices >= 0 && num_vertices <= kMaxVertices,
          "num_vertices: expected an integer in [0, " + std::to_string(kMaxVertices) + "], got " +
              std::to_string(num_vertices));
}

// A reproducible start vector with (almost surely) a component along every eigenvector.
double start_entry(int64_t i) {
  uint64_t z = static_cast<uint64_t>(i) + 0x9E3779B97F4A7C15ULL;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  z ^= z >> 31;
  return static_cast<double>(z >> 11) * (1.0 / 9007199254740992.0) - 0.5;
}


// The largest eigenvalue of the symmetric tridiagonal matrix with diagonal alpha and off-diagonal
// beta[0 .. n-2] (beta[n-1] is not part of it), by Sturm-sequence bisection above `lower` (the top
// eigenvalue of the leading block, a lower bound by interlacing).
double top_eigenvalue(const std::vector<double>& alpha, const std::vector<double>& beta, double lower) {
  const size_t n = alpha.size();
  double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  for (size_t i = 0; i < n; ++i) {
    const double r = (i ? std::abs(beta[i - 1]) : 0.0) + (i + 1 < n ? std::abs(beta[i]) : 0.0);
    lo = std::min(lo, alpha[i] - r);
    hi = std::max(hi, alpha[i] + r);
  }
  lo = std::max(lo, lower);
  // all_below(x): every eigenvalue is < x, i.e. all n Sturm ratios of T - x I are negative.
  auto all_below = [&](double x) {
    double d = 1.0;
    for (size_t i = 0; i < n; ++i) {
      d = alpha[i] - x - (i ? beta[i - 1] * beta[i - 1] / d : 0.0);
      if (d == 0.0) d = -std::numeric_limits<double>::min();
      if (d > 0.0) return false;
    }
    return true;
  };
  for (int it = 0; it < 200 && hi - lo > 4 * std::numeric_limits<double>::epsilon() * std::max(std::abs(lo), std::abs(hi));
       ++it) {
    const double mid = 0.5 * (lo + hi);
    (all_below(mid) ? hi : lo) = mid;
  }
  return 0.5 * (lo + hi);
}

// |s_n|, the last component of the unit eigenvector of that tridiagonal matrix for its top eigenvalue
// theta: s_n^2 = p_{n-1}(theta) / p_n'(theta) with p_k(x) = det(x I - T_k), evaluated through the ratios
// r_k = p_k / p_{k-1} (all > 0 above the top eigenvalue of T_{n-1}) and their derivatives. A ratio
// that rounds to <= 0 means theta equals, to the last bit, the top eigenvalue of a leading block: the
// Ritz value has stopped moving, it has converged, and 0 is returned.
double last_component(const std::vector<double>& alpha, const std::vector<double>& beta, double theta) {
  const size_t n = alpha.size();
  double r = theta - alpha[0], dr = 1.0;
  for (size_t i = 1; i < n; ++i) {
    if (!(r > 0.0)) return 0.0;
    const double b2 = beta[i - 1] * beta[i - 1];
    dr = 1.0 + b2 * dr / (r * r);
    r = theta - alpha[i] - b2 / r;
  }
  return 1.0 / std::sqrt(dr);
}

}  // namespace

int64_t mesh_edges(const Array<int64_t>& faces, int64_t num_vertices, const Array<int64_t>& out) {
  check_num_vertices(num_vertices);
  check_shape(faces, "faces", {-1, 3});
  const int64_t nf = faces.shape(0);
  const int64_t* f = faces.data();
  int64_t* e = out_ptr(out, "out", {3 * nf, 2});
  for (int64_t k = 0; k < 3 * nf; ++k)
    if (f[k] < 0 || f[k] >= num_vertices)
      throw std::invalid_argument("faces: expected vertex indices in [0, " + std::to_string(num_vertices) +
                                  "), got " + std::to_string(f[k]) + " at face " + std::to_string(k / 3));
  // An edge (i, j), i < j, is the key i * V + j: sorting keys sorts edges lexicographically.
  std::vector<int64_t> keys;
  keys.reserve(static_cast<size_t>(3 * nf));
  for (int64_t t = 0; t < nf; ++t)
    for (int c = 0; c < 3; ++c) {
      const int64_t a = f[3 * t + c], b = f[3 * t + (c + 1) % 3];
      if (a != b) keys.push_back(std::min(a, b) * num_vertices + std::max(a, b));
    }
  std::sort(keys.begin(), keys.end());
  keys.erase(std::unique(keys.begin(), keys.end()), keys.end());
  const int64_t ne = static_cast<int64_t>(keys.size());
  for (int64_t k = 0; k < ne; ++k) {
    e[2 * k] = keys[k] / num_vertices;
    e[2 * k + 1] = keys[k] % num_vertices;
  }
  return ne;
}

template <typename T>
void laplacian_csr(const Array<int64_t>& edges, int64_t num_vertices, double scale, double shift,
                   const Array<int64_t>& indptr, const Array<int64_t>& indices, const Array<T>& values) {
  check_num_vertices(num_vertices);
  const int64_t* e = in_ptr(edges, "edges", {-1, 2});
  const int64_t ne = edges.shape(0), nv = num_vertices, nnz = 2 * ne + nv;
  int64_t* ip = out_ptr(indptr, "indptr", {nv + 1});
  int64_t* ix = out_ptr(indices, "indices", {nnz});
  T* val = out_ptr(values, "values", {nnz});
  for (int64_t k = 0; k < ne; ++k) {
    const int64_t a = e[2 * k], b = e[2 * k + 1];
    if (a < 0 || a >= b || b >= nv)
      throw std::invalid_argument("edges: expected 0 <= i < j < " + std::to_string(nv) + ", got (" +
                                  std::to_string(a) + ", " + std::to_string(b) + ") at row " + std::to_string(k));
    if (k > 0 && (a < e[2 * k - 2] || (a == e[2 * k - 2] && b <= e[2 * k - 1])))
      throw std::invalid_argument("edges: expected unique rows in increasing order, got row " + std::to_string(k) +
                                  " <= row " + std::to_string(k - 1));
  }
  std::vector<int64_t> lower(static_cast<size_t>(nv), 0), degree(static_cast<size_t>(nv), 0);
  for (int64_t k = 0; k < ne; ++k) {
    ++lower[e[2 * k + 1]];
    ++degree[e[2 * k]];
    ++degree[e[2 * k + 1]];
  }
  std::vector<double> dinv(static_cast<size_t>(nv));
  ip[0] = 0;
  for (int64_t i = 0; i < nv; ++i) {
    ip[i + 1] = ip[i] + degree[i] + 1;
    dinv[i] = degree[i] > 0 ? 1.0 / std::sqrt(static_cast<double>(degree[i])) : 0.0;
  }
  // Sorted edges give every row its lower neighbours (from edges (a, i)) in increasing order before
  // its upper ones (from edges (i, b)); the diagonal goes in between.
  std::vector<int64_t> next_lower(ip, ip + nv), next_upper(static_cast<size_t>(nv));
  for (int64_t i = 0; i < nv; ++i) {
    const int64_t d = ip[i] + lower[i];
    ix[d] = i;
    val[d] = static_cast<T>(scale + shift);
    next_upper[i] = d + 1;
  }
  for (int64_t k = 0; k < ne; ++k) {
    const int64_t a = e[2 * k], b = e[2 * k + 1];
    const T w = static_cast<T>(-scale * dinv[a] * dinv[b]);
    const int64_t pa = next_upper[a]++, pb = next_lower[b]++;
    ix[pa] = b;
    val[pa] = w;
    ix[pb] = a;
    val[pb] = w;
  }
}

template <typename T>
double csr_largest_eigenvalue(const Array<int64_t>& indptr, const Array<int64_t>& indices, const Array<T>& values,
                              double tol, int64_t max_iter) {
  require(indptr.ndim() == 1 && indptr.shape(0) >= 2,
          "lap: expected a square matrix with at least one row, got indptr of shape " + shape_string(indptr));
  const int64_t n = indptr.shape(0) - 1;
  const CsrView<T> a = check_csr(indptr, indices, values, n, "lap");
  require(tol > 0 && std::isfinite(tol), "tol: expected a finite number > 0, got " + std::to_string(tol));
  require(max_iter >= 1, "max_iter: expected an integer >= 1, got " + std::to_string(max_iter));
  const int64_t m = std::min(n, max_iter);
  std::vector<double> q_prev(n, 0.0), q(n), w(n), alpha, beta;
  alpha.reserve(m);
  beta.reserve(m);
  double norm = 0;
  for (int64_t i = 0; i < n; ++i) norm += (q[i] = start_entry(i)) * q[i];
  for (double& v : q) v /= std::sqrt(norm);
  double theta = -std::numeric_limits<double>::infinity();
  for (int64_t j = 0; j < m; ++j) {
    const double b_prev = j ? beta[j - 1] : 0.0;
    double dot = 0;
    for (int64_t i = 0; i < n; ++i) {
      double s = -b_prev * q_prev[i];
      for (int64_t p = a.indptr[i]; p < a.indptr[i + 1]; ++p) s += static_cast<double>(a.values[p]) * q[a.indices[p]];
      w[i] = s;
      dot += s * q[i];
    }
    alpha.push_back(dot);
    double wn = 0;
    for (int64_t i = 0; i < n; ++i) wn += (w[i] -= dot * q[i]) * w[i];
    beta.push_back(std::sqrt(wn));
    theta = top_eigenvalue(alpha, beta, theta);
    const double scale = std::max(1.0, std::abs(theta));
    const bool breakdown = !(beta[j] > 1e-13 * scale);
    if (breakdown || j + 1 == m || beta[j] * last_component(alpha, beta, theta) <= tol * scale) return theta;
    for (int64_t i = 0; i < n; ++i) {
      q_prev[i] = q[i];
      q[i] = w[i] / beta[j];
    }
  }
  return theta;
}

#define PYMESHPOSE_INSTANTIATE(T)                                                                                   \
  template void laplacian_csr(const Array<int64_t>&, int64_t, double, double, const Array<int64_t>&,               \
                              const Array<int64_t>&, const Array<T>&);                                             \
  template double csr_largest_eigenvalue(const Array<int64_t>&, const Array<int64_t>&, const Array<T>&, double,    \
                                         int64_t);
PYMESHPOSE_INSTANTIATE(float)
PYMESHPOSE_INSTANTIATE(double)
#undef PYMESHPOSE_INSTANTIATE

}  // namespace pymeshpose
