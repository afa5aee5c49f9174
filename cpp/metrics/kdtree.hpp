// Exact nearest-neighbour index over a fixed set of 3-D points (an object model), built once and
// queried for every pose. A balanced KD-tree: each inner node splits its points at the median of
// the coordinate of widest extent, so the depth is about log2(N / leaf size) whatever the data
// (duplicates included). Every node keeps the tight bounding box of its points. The search is
// exact: a subtree is skipped only when the squared distance from the query to its box (a lower
// bound on the distance to all of its points) is not below the best squared distance found so far.
#pragma once

#include <cstdint>
#include <vector>

#include "common/array.hpp"

namespace pymeshpose {

template <typename T>
class KDTree {
 public:
  // points: (N, 3), N >= 1, finite. The tree keeps its own copy, reordered so that every leaf's
  // points are contiguous ("tree order"); index() maps a tree position back to the input row.
  explicit KDTree(const Array<T>& points) : KDTree(in_ptr(points, "points", {-1, 3}), points.shape(0)) {}
  KDTree(const T* points, std::int64_t n);

  std::int64_t size() const { return static_cast<std::int64_t>(perm_.size()); }
  int depth() const { return depth_; }
  const T* point(std::int64_t pos) const { return &pts_[3 * pos]; }
  std::int64_t index(std::int64_t pos) const { return perm_[pos]; }

  // Nearest point to q. On entry (best_d2, best_pos) is a candidate, a tree position and its
  // squared distance to q (an upper bound that prunes the search from the start), or best_pos = -1
  // for none. On return they hold the nearest point's squared distance and tree position; among
  // equidistant points it returns one of them.
  void nearest(const T* q, T& best_d2, std::int64_t& best_pos) const;

  // Appends to out the tree position of every point p whose squared distance to the box [lo, hi]
  // is at most r2.
  void within_box(const T* lo, const T* hi, T r2, std::vector<std::int32_t>& out) const;

  // Bounding box of all points.
  const T* lo() const { return nodes_[0].lo; }
  const T* hi() const { return nodes_[0].hi; }

  // A typical distance between neighbouring points: the median, over points, of the distance to
  // the nearest distinct point of the same leaf (a slight over-estimate of the true nearest
  // neighbour distance, at the cost of one pass). 0 when no leaf holds two distinct points.
  T spacing() const;

 private:
  struct Node {
    // Tight bounding box of the node's points; children (-1 for a leaf); for a leaf, the tree
    // positions [begin, end) of its points.
    T lo[3], hi[3];
    std::int32_t left, right;
    std::int64_t begin, end;
  };

  std::int32_t build(std::vector<std::int64_t>& order, const T* src, std::int64_t begin, std::int64_t end,
                     int level);
  void search(std::int32_t node, const T* q, T& best_d2, std::int64_t& best_pos) const;
  void scan(const Node& leaf, const T* q, T& best_d2, std::int64_t& best_pos) const;
  void collect(std::int32_t node, const T* lo, const T* hi, T r2, std::vector<std::int32_t>& out) const;

  std::vector<T> pts_;  // (N, 3) in tree order
  std::vector<T> soa_;  // the same points as x[N], y[N], z[N]: leaf scans vectorise
  std::vector<std::int64_t> perm_;
  std::vector<Node> nodes_;
  int depth_ = 0;
};

// For every query row, the distance to the nearest tree point and that point's input row.
// queries: (Q, 3) finite; out_dist: (Q,) in the points' units; out_index: (Q,) int64.
template <typename T>
void kdtree_nearest(const KDTree<T>& tree, const Array<T>& queries, const Array<T>& out_dist,
                    const Array<std::int64_t>& out_index);

}  // namespace pymeshpose
