// Exact nearest-point lookup through a uniform grid of candidate lists, for the many queries of a
// pose-error evaluation (adi over hundreds of poses). There a KD-tree descent per query is mostly
// branch misses and dependent loads. A grid lookup is one cell index and a scan of a few points.
//
// The grid covers the model's bounding box plus a margin, with cells of kCellSpacings point
// spacings. A cell's list holds every model point that can be the nearest point of a query inside
// the cell. Two exact tests pick them, on a box a little larger than the cell (against rounding):
//  1. the ball test: with p* the point nearest the cell's centre and U its distance to the box's
//     farthest corner, every query in the box has a point within U (p* itself), so its nearest
//     point lies within U of the box;
//  2. the witness test: p is dropped when some point w (one of the points nearest the centre) is
//     closer than p to every point of the box, since then p is never anyone's nearest.
// A scan of the list therefore returns the exact nearest point. On LM-O models a list near the
// surface has about 10 points.
//
// Lists are built on demand and kept. Building one costs about as much as 15 tree queries, so a
// cell gets its list once kBuildAfter (8) queries have reached it, counted over all evaluations
// (the "ski rental" rule: a one-off evaluation of one pose builds only the few cells its own
// queries crowd and otherwise costs what the tree costs; a large or repeated one builds the cells
// it keeps reaching). The per-cell table (8 bytes a cell) is allocated by the first evaluation
// that reaches a cell. A query outside the grid, in a cell without a list yet, in a cell whose
// list would be longer than kMaxList (deep inside or far from the model), or beyond the memory
// budget, goes to the KD-tree.
#pragma once

#include <cstdint>
#include <limits>
#include <shared_mutex>
#include <utility>
#include <vector>

#include "metrics/kdtree.hpp"

namespace pymeshpose {

// Queries per pending cell in one evaluation, counted per thread (no atomics, no sharing), then
// merged. Use inside one OpenMP parallel region no larger than omp_get_max_threads() at creation.
class CellTally {
 public:
  explicit CellTally(std::int64_t num_cells);
  void add(std::int64_t cell);  // from any thread of the region
  // (cell, queries) for every cell reached, sorted by cell. After the parallel region.
  std::vector<std::pair<std::int64_t, std::uint32_t>> merge();

 private:
  std::int64_t num_cells_;
  std::vector<std::vector<std::uint8_t>> counts_;  // per thread, sized when first used; saturate at 255
  std::vector<std::vector<std::int64_t>> touched_;
};

template <typename T>
class CellLists {
 public:
  // The tree must outlive this object (the Python binding keeps it alive).
  explicit CellLists(const KDTree<T>& tree);

  const KDTree<T>& tree() const { return *tree_; }
  std::int64_t num_cells() const { return num_cells_; }
  T cell_size() const { return h_; }
  // Cells with a list, and the lists' total length (4 bytes each).
  std::int64_t built() const;
  std::int64_t entries() const;

  // The cell holding q, or -1 when q lies outside the grid.
  std::int64_t cell_of(const T* q) const {
    std::int64_t flat = 0;
    for (int d = 0; d < 3; ++d) {
      const T f = (q[d] - origin_[d]) * inv_h_;
      if (!(f >= T(0) && f < static_cast<T>(dims_[d]))) return -1;  // also false for NaN
      flat = flat * dims_[d] + static_cast<std::int64_t>(f);
    }
    return flat;
  }

  // Whether cell c has no list yet (and may get one). Call under a shared lock of mutex().
  bool pending(std::int64_t c) const { return slots_.empty() || slots_[c].count == kPending; }

  // Adds an evaluation's counts (CellTally::merge) to the cells' totals, and builds the lists of
  // the pending cells whose total reaches kBuildAfter, in parallel. Takes the exclusive lock.
  void record(const std::vector<std::pair<std::int64_t, std::uint32_t>>& reached);

  // Nearest point to q, which lies in cell c, from the cell's list: true with (best_d2, best_pos),
  // or false when the cell has no list. Call under a shared lock of mutex().
  bool nearest(std::int64_t c, const T* q, T& best_d2, std::int64_t& best_pos) const {
    if (slots_.empty()) return false;
    const Slot slot = slots_[c];
    const std::uint16_t n = slot.count;
    if (n == kPending || n == kTree) return false;
    const std::int32_t* list = pool_.data() + slot.start;
    const T* pts = tree_->point(0);
    T best = std::numeric_limits<T>::infinity();
    std::int32_t at = list[0];
    for (std::uint16_t j = 0; j < n; ++j) {
      const T* p = pts + 3 * static_cast<std::int64_t>(list[j]);
      const T d0 = p[0] - q[0], d1 = p[1] - q[1], d2 = p[2] - q[2];
      const T d = d0 * d0 + d1 * d1 + d2 * d2;
      // Branch-free: which candidate wins is data-dependent and would mispredict.
      const bool closer = d < best;
      best = closer ? d : best;
      at = closer ? list[j] : at;
    }
    best_d2 = best;
    best_pos = at;
    return true;
  }

  std::shared_mutex& mutex() const { return mutex_; }

 private:
  static constexpr std::uint16_t kPending = 0;  // a list is never empty
  static constexpr std::uint16_t kTree = 0xFFFF;
  struct Scratch;
  // One cell, in one 8-byte load: its list's first entry in pool_ and length (or kPending or
  // kTree), and while pending, the queries that reached it so far (saturating).
  struct Slot {
    std::uint32_t start = 0;
    std::uint16_t count = kPending;
    std::uint8_t hits = 0;
  };

  void cell_box(std::int64_t c, double* lo, double* hi) const;  // padded by pad_
  void make_list(std::int64_t c, Scratch& s) const;

  const KDTree<T>* tree_;
  T origin_[3] = {0, 0, 0};
  std::int64_t dims_[3] = {0, 0, 0};
  std::int64_t num_cells_ = 0;
  T h_ = 0, inv_h_ = 0;
  double pad_ = 0;
  std::vector<Slot> slots_;         // per cell; allocated by the first record() that needs it
  std::vector<std::int32_t> pool_;  // the lists, tree positions
  mutable std::shared_mutex mutex_;
};

}  // namespace pymeshpose
