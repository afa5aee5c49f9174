#include "metrics/kdtree.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <string>

namespace pymeshpose {

namespace {

// Largest leaf (leaves hold between kLeafSize / 2 and kLeafSize points). Vectorised scans make
// wide leaves cheap; on LM-O models 32 beat 10 by ~15% and 64 is within noise of 32.
constexpr std::int64_t kLeafSize = 32;

template <typename T>
inline T sq(T x) {
  return x * x;
}

template <typename T>
inline T dist2(const T* a, const T* b) {
  return sq(a[0] - b[0]) + sq(a[1] - b[1]) + sq(a[2] - b[2]);
}

template <typename T>
inline T box_dist2(const T* q, const T* lo, const T* hi) {
  // Branch-free: the gap along an axis is max(lo - q, q - hi, 0).
  const T g0 = std::max(std::max(lo[0] - q[0], q[0] - hi[0]), T(0));
  const T g1 = std::max(std::max(lo[1] - q[1], q[1] - hi[1]), T(0));
  const T g2 = std::max(std::max(lo[2] - q[2], q[2] - hi[2]), T(0));
  return g0 * g0 + g1 * g1 + g2 * g2;
}

}  // namespace

template <typename T>
KDTree<T>::KDTree(const T* src, std::int64_t n) {
  require(n >= 1, "points: expected at least one point, got shape (0, 3)");
  // Node indices are int32; a model has far fewer points than this.
  require(n <= std::numeric_limits<std::int32_t>::max(),
          "points: expected at most 2^31 - 1 points, got " + std::to_string(n));
  for (std::int64_t i = 0; i < 3 * n; ++i)
    require(std::isfinite(src[i]),
            "points: expected finite values, got NaN or inf in row " + std::to_string(i / 3));

  std::vector<std::int64_t> order(static_cast<std::size_t>(n));
  std::iota(order.begin(), order.end(), std::int64_t{0});
  nodes_.reserve(static_cast<std::size_t>(4 * (n / kLeafSize + 1)));
  build(order, src, 0, n, 1);

  pts_.resize(static_cast<std::size_t>(3 * n));
  soa_.resize(static_cast<std::size_t>(3 * n));
  for (std::int64_t k = 0; k < n; ++k)
    for (int d = 0; d < 3; ++d) {
      pts_[3 * k + d] = src[3 * order[k] + d];
      soa_[d * n + k] = src[3 * order[k] + d];
    }
  perm_ = std::move(order);
}

template <typename T>
std::int32_t KDTree<T>::build(std::vector<std::int64_t>& order, const T* src, std::int64_t begin,
                              std::int64_t end, int level) {
  depth_ = std::max(depth_, level);
  const auto id = static_cast<std::int32_t>(nodes_.size());
  Node node;
  for (int d = 0; d < 3; ++d) node.lo[d] = node.hi[d] = src[3 * order[begin] + d];
  for (std::int64_t k = begin + 1; k < end; ++k)
    for (int d = 0; d < 3; ++d) {
      const T v = src[3 * order[k] + d];
      node.lo[d] = std::min(node.lo[d], v);
      node.hi[d] = std::max(node.hi[d], v);
    }
  node.left = node.right = -1;
  node.begin = begin;
  node.end = end;
  nodes_.push_back(node);
  if (end - begin <= kLeafSize) return id;

  int axis = 0;
  for (int d = 1; d < 3; ++d)
    if (node.hi[d] - node.lo[d] > node.hi[axis] - node.lo[axis]) axis = d;
  // Splitting by count (not by value) keeps the tree balanced even when many points coincide.
  const std::int64_t mid = begin + (end - begin) / 2;
  std::nth_element(order.begin() + begin, order.begin() + mid, order.begin() + end,
                   [&](std::int64_t a, std::int64_t b) { return src[3 * a + axis] < src[3 * b + axis]; });
  const std::int32_t left = build(order, src, begin, mid, level + 1);
  const std::int32_t right = build(order, src, mid, end, level + 1);
  nodes_[id].left = left;  // only now: the recursion may reallocate nodes_
  nodes_[id].right = right;
  return id;
}

template <typename T>
void KDTree<T>::scan(const Node& leaf, const T* q, T& best_d2, std::int64_t& best_pos) const {
  const std::int64_t n = size(), m = leaf.end - leaf.begin;
  const T* xs = soa_.data() + leaf.begin;
  const T* ys = xs + n;
  const T* zs = ys + n;
  // Distances first, then their minimum, then (rarely) its position: the first two loops have no
  // branches and vectorise.
  T d2[kLeafSize];
  for (std::int64_t k = 0; k < m; ++k) d2[k] = sq(xs[k] - q[0]) + sq(ys[k] - q[1]) + sq(zs[k] - q[2]);
  T lowest = best_d2;
  for (std::int64_t k = 0; k < m; ++k) lowest = std::min(lowest, d2[k]);
  if (!(lowest < best_d2)) return;
  for (std::int64_t k = 0; k < m; ++k)
    if (d2[k] == lowest) {
      best_d2 = lowest;
      best_pos = leaf.begin + k;
      return;
    }
}

template <typename T>
void KDTree<T>::search(std::int32_t id, const T* q, T& best_d2, std::int64_t& best_pos) const {
  const Node& node = nodes_[id];
  if (node.left < 0) {
    scan(node, q, best_d2, best_pos);
    return;
  }
  const Node& left = nodes_[node.left];
  const Node& right = nodes_[node.right];
  const T d_left = box_dist2(q, left.lo, left.hi);
  const T d_right = box_dist2(q, right.lo, right.hi);
  // Nearer child first; the other one is tested again after, against the maybe smaller best.
  if (d_left <= d_right) {
    if (d_left < best_d2) search(node.left, q, best_d2, best_pos);
    if (d_right < best_d2) search(node.right, q, best_d2, best_pos);
  } else {
    if (d_right < best_d2) search(node.right, q, best_d2, best_pos);
    if (d_left < best_d2) search(node.left, q, best_d2, best_pos);
  }
}

template <typename T>
void KDTree<T>::nearest(const T* q, T& best_d2, std::int64_t& best_pos) const {
  if (best_pos < 0) {
    // A real candidate: even if every squared distance overflows to inf, a valid position returns.
    best_pos = 0;
    best_d2 = dist2(q, &pts_[0]);
  }
  if (box_dist2(q, nodes_[0].lo, nodes_[0].hi) < best_d2) search(0, q, best_d2, best_pos);
}

template <typename T>
void KDTree<T>::collect(std::int32_t id, const T* lo, const T* hi, T r2, std::vector<std::int32_t>& out) const {
  const Node& node = nodes_[id];
  // Squared distance between two boxes: the gap along an axis is max(lo_a - hi_b, lo_b - hi_a, 0).
  T gap2 = 0;
  for (int d = 0; d < 3; ++d) gap2 += sq(std::max(std::max(node.lo[d] - hi[d], lo[d] - node.hi[d]), T(0)));
  if (gap2 > r2) return;
  if (node.left >= 0) {
    collect(node.left, lo, hi, r2, out);
    collect(node.right, lo, hi, r2, out);
    return;
  }
  for (std::int64_t k = node.begin; k < node.end; ++k)
    if (box_dist2(&pts_[3 * k], lo, hi) <= r2) out.push_back(static_cast<std::int32_t>(k));
}

template <typename T>
void KDTree<T>::within_box(const T* lo, const T* hi, T r2, std::vector<std::int32_t>& out) const {
  collect(0, lo, hi, r2, out);
}

template <typename T>
T KDTree<T>::spacing() const {
  std::vector<T> nearest;
  nearest.reserve(pts_.size() / 3);
  for (const Node& leaf : nodes_) {
    if (leaf.left >= 0) continue;
    for (std::int64_t i = leaf.begin; i < leaf.end; ++i) {
      T best = std::numeric_limits<T>::infinity();
      for (std::int64_t j = leaf.begin; j < leaf.end; ++j) {
        const T d2 = dist2(&pts_[3 * i], &pts_[3 * j]);
        if (d2 > T(0)) best = std::min(best, d2);
      }
      if (std::isfinite(best)) nearest.push_back(best);
    }
  }
  if (nearest.empty()) return T(0);
  auto mid = nearest.begin() + static_cast<std::ptrdiff_t>(nearest.size() / 2);
  std::nth_element(nearest.begin(), mid, nearest.end());
  return std::sqrt(*mid);
}

template <typename T>
void kdtree_nearest(const KDTree<T>& tree, const Array<T>& queries, const Array<T>& out_dist,
                    const Array<std::int64_t>& out_index) {
  const T* q = in_ptr(queries, "queries", {-1, 3});
  const py::ssize_t nq = queries.shape(0);
  T* dist = out_ptr(out_dist, "out_dist", {nq});
  std::int64_t* index = out_ptr(out_index, "out_index", {nq});
  for (py::ssize_t i = 0; i < 3 * nq; ++i)
    require(std::isfinite(q[i]), "queries: expected finite values, got NaN or inf in row " + std::to_string(i / 3));
  // No candidate carried from one query to the next: each result then depends on its query only,
  // not on how the rows were split among threads.
#pragma omp parallel for schedule(static)
  for (py::ssize_t i = 0; i < nq; ++i) {
    T best_d2 = std::numeric_limits<T>::infinity();
    std::int64_t best_pos = -1;
    tree.nearest(q + 3 * i, best_d2, best_pos);
    dist[i] = std::sqrt(best_d2);
    index[i] = tree.index(best_pos);
  }
}

template class KDTree<float>;
template class KDTree<double>;
template void kdtree_nearest<float>(const KDTree<float>&, const Array<float>&, const Array<float>&,
                                    const Array<std::int64_t>&);
template void kdtree_nearest<double>(const KDTree<double>&, const Array<double>&, const Array<double>&,
                                     const Array<std::int64_t>&);

}  // namespace pymeshpose
