#include "metrics/cell_lists.hpp"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <mutex>

namespace pymeshpose {

namespace {

// Cell edge in point spacings (KDTree::spacing). On the LM-O ape with 5000 points and 1000 poses
// (bench/kernels_adi.py), 2 spacings took 1.10 s for the first evaluation and 0.54 s for the next,
// 3 took 0.90 / 0.60, 4 took 0.92 / 0.75 and 6 took 1.35 / 1.26: larger cells are fewer to build
// but have longer lists.
constexpr double kCellSpacings = 3.0;
// Margin around the model's bounding box, as a fraction of its diagonal: the queries of estimates
// within ~15 degrees and ~10 mm of the truth land inside.
constexpr double kMargin = 0.2;
// At most this many cells (8 bytes each); a larger grid gets larger cells.
constexpr std::int64_t kMaxCells = std::int64_t{1} << 20;
// At most this many list entries in all (4 bytes each, 32 MiB); cells beyond go to the tree.
constexpr std::int64_t kMaxEntries = std::int64_t{1} << 23;
// Longest list kept; a cell whose list would be longer goes to the tree.
constexpr std::size_t kMaxList = 128;
// Points nearest the cell centre that prune its list (the witness test). 4 left lists 14% longer.
constexpr std::size_t kWitnesses = 8;
// Queries that reach a cell before it gets a list. Building one takes about 7 us, the time a
// list saves on 15 queries (a tree query takes about 0.6 us, a list scan 0.1 us); half of that
// break-even point favours evaluations that repeat. 4 and 16 were within noise of 8 on the first
// evaluation of 1000 poses.
constexpr std::uint32_t kBuildAfter = 8;

}  // namespace

CellTally::CellTally(std::int64_t num_cells)
    : num_cells_(num_cells),
      counts_(static_cast<std::size_t>(omp_get_max_threads())),
      touched_(static_cast<std::size_t>(omp_get_max_threads())) {}

void CellTally::add(std::int64_t cell) {
  const auto t = static_cast<std::size_t>(omp_get_thread_num());
  std::vector<std::uint8_t>& count = counts_[t];
  if (count.empty()) count.assign(static_cast<std::size_t>(num_cells_), 0);
  std::uint8_t& n = count[static_cast<std::size_t>(cell)];
  if (n == 0) touched_[t].push_back(cell);
  if (n < 255) ++n;
}

std::vector<std::pair<std::int64_t, std::uint32_t>> CellTally::merge() {
  std::vector<std::pair<std::int64_t, std::uint32_t>> reached;
  for (const auto& cells : touched_)
    for (const std::int64_t c : cells) {
      std::uint32_t total = 0;
      for (auto& count : counts_)
        if (!count.empty()) {
          total += count[static_cast<std::size_t>(c)];
          count[static_cast<std::size_t>(c)] = 0;  // counted once, whichever threads reached it
        }
      if (total) reached.emplace_back(c, total);
    }
  std::sort(reached.begin(), reached.end());
  return reached;
}

template <typename T>
struct CellLists<T>::Scratch {
  std::vector<std::int32_t> list;
  std::vector<double> rel, norm2;
  std::vector<std::uint32_t> order;
};

template <typename T>
CellLists<T>::CellLists(const KDTree<T>& tree) : tree_(&tree) {
  const T* lo = tree.lo();
  const T* hi = tree.hi();
  double extent[3], diagonal2 = 0.0;
  for (int d = 0; d < 3; ++d) {
    extent[d] = static_cast<double>(hi[d]) - static_cast<double>(lo[d]);
    diagonal2 += extent[d] * extent[d];
  }
  const double diagonal = std::sqrt(diagonal2);
  double h = kCellSpacings * static_cast<double>(tree.spacing());
  // All points equal, or no two distinct points in any leaf: no grid, every query uses the tree.
  if (!(diagonal > 0.0) || !std::isfinite(diagonal) || !(h > 0.0)) return;
  const double margin = kMargin * diagonal;
  for (int d = 0; d < 3; ++d) extent[d] += 2.0 * margin;
  h = std::max(h, std::cbrt(extent[0] * extent[1] * extent[2] / static_cast<double>(kMaxCells)));
  // Coordinates so large that the grid's volume overflows (|x| ~ 1e100 mm and beyond): no grid.
  if (!std::isfinite(h) || !std::isfinite(extent[0] + extent[1] + extent[2])) return;
  for (;;) {
    num_cells_ = 1;
    for (int d = 0; d < 3; ++d) {
      dims_[d] = std::max<std::int64_t>(1, static_cast<std::int64_t>(std::ceil(extent[d] / h)));
      num_cells_ *= dims_[d];
    }
    if (num_cells_ <= kMaxCells) break;
    h *= 1.05;  // ceil() can push the count just over the budget
  }
  h_ = static_cast<T>(h);
  inv_h_ = T(1) / h_;
  double scale = 0.0;  // the largest coordinate magnitude in the grid
  for (int d = 0; d < 3; ++d) {
    origin_[d] = static_cast<T>(static_cast<double>(lo[d]) - margin);
    scale = std::max({scale, std::abs(static_cast<double>(origin_[d])), std::abs(static_cast<double>(origin_[d]) + extent[d])});
  }
  // A query that rounding puts in a cell lies within pad_ of it: 1e-3 of a cell, plus a few units
  // in the last place of T at the grid's largest coordinate (for float32 models far from the origin).
  pad_ = 1e-3 * static_cast<double>(h_) + 16.0 * static_cast<double>(std::numeric_limits<T>::epsilon()) * scale;
}

template <typename T>
std::int64_t CellLists<T>::built() const {
  std::shared_lock<std::shared_mutex> lock(mutex_);
  return std::count_if(slots_.begin(), slots_.end(), [](const Slot& s) { return s.count != kPending && s.count != kTree; });
}

template <typename T>
std::int64_t CellLists<T>::entries() const {
  std::shared_lock<std::shared_mutex> lock(mutex_);
  return static_cast<std::int64_t>(pool_.size());
}

template <typename T>
void CellLists<T>::cell_box(std::int64_t c, double* lo, double* hi) const {
  std::int64_t idx[3];
  for (int d = 2; d >= 0; --d) {
    idx[d] = c % dims_[d];
    c /= dims_[d];
  }
  for (int d = 0; d < 3; ++d) {
    const double start = static_cast<double>(origin_[d]) + static_cast<double>(idx[d]) * static_cast<double>(h_);
    lo[d] = start - pad_;
    hi[d] = start + static_cast<double>(h_) + pad_;
  }
}

template <typename T>
void CellLists<T>::make_list(std::int64_t c, Scratch& s) const {
  // In double whatever T: the tests below are then exact up to double rounding, which the
  // tolerances cover; pad_ covers T's rounding of the queries.
  double lo[3], hi[3], centre[3];
  cell_box(c, lo, hi);
  for (int d = 0; d < 3; ++d) centre[d] = (lo[d] + hi[d]) / 2.0;

  // Ball test. U is from p* to the box's farthest corner; the tree's search runs in T, so its
  // radius gets pad_ more.
  const T centre_t[3] = {static_cast<T>(centre[0]), static_cast<T>(centre[1]), static_cast<T>(centre[2])};
  T d2;
  std::int64_t nearest_pos = -1;
  tree_->nearest(centre_t, d2, nearest_pos);
  const T* p = tree_->point(nearest_pos);
  double u2 = 0;
  for (int d = 0; d < 3; ++d) {
    const double x = static_cast<double>(p[d]);
    u2 += std::max((x - lo[d]) * (x - lo[d]), (hi[d] - x) * (hi[d] - x));
  }
  const double radius = std::sqrt(u2) * (1.0 + 1e-6) + pad_;
  const T lo_t[3] = {static_cast<T>(lo[0]), static_cast<T>(lo[1]), static_cast<T>(lo[2])};
  const T hi_t[3] = {static_cast<T>(hi[0]), static_cast<T>(hi[1]), static_cast<T>(hi[2])};
  s.list.clear();
  tree_->within_box(lo_t, hi_t, static_cast<T>(radius * radius), s.list);

  // Witness test. In coordinates relative to the centre, with a the box's half-width, the point
  // of the box most favourable to p against w gives
  //   min_q ||q - p||^2 - ||q - w||^2 = |p|^2 - |w|^2 - 2a ||w - p||_1,
  // and p stays when that is <= 0, up to a tolerance against rounding.
  const std::size_t m = s.list.size();
  s.rel.resize(3 * m);
  s.norm2.resize(m);
  s.order.resize(m);
  for (std::size_t i = 0; i < m; ++i) {
    const T* x = tree_->point(s.list[i]);
    double r2 = 0;
    for (int d = 0; d < 3; ++d) {
      s.rel[3 * i + d] = static_cast<double>(x[d]) - centre[d];
      r2 += s.rel[3 * i + d] * s.rel[3 * i + d];
    }
    s.norm2[i] = r2;
    s.order[i] = static_cast<std::uint32_t>(i);
  }
  const std::size_t n_witness = std::min(kWitnesses, m);
  std::partial_sort(s.order.begin(), s.order.begin() + static_cast<std::ptrdiff_t>(n_witness), s.order.end(),
                    [&](std::uint32_t a, std::uint32_t b) { return s.norm2[a] < s.norm2[b]; });
  const double a = (hi[0] - lo[0]) / 2.0;
  std::size_t kept = 0;
  for (std::size_t i = 0; i < m; ++i) {
    bool keep = true;
    for (std::size_t k = 0; k < n_witness && keep; ++k) {
      const std::size_t j = s.order[k];
      if (j == i) continue;
      const double l1 = std::abs(s.rel[3 * j] - s.rel[3 * i]) + std::abs(s.rel[3 * j + 1] - s.rel[3 * i + 1]) +
                        std::abs(s.rel[3 * j + 2] - s.rel[3 * i + 2]);
      keep = s.norm2[i] - s.norm2[j] - 2.0 * a * l1 <= 1e-9 * (s.norm2[i] + s.norm2[j] + a * a);
    }
    if (keep) s.list[kept++] = s.list[i];
  }
  s.list.resize(kept);
}

template <typename T>
void CellLists<T>::record(const std::vector<std::pair<std::int64_t, std::uint32_t>>& reached) {
  std::unique_lock<std::shared_mutex> lock(mutex_);
  if (reached.empty()) return;
  if (slots_.empty()) slots_.resize(static_cast<std::size_t>(num_cells_));
  std::vector<std::int64_t> todo;
  for (const auto& [c, n] : reached) {
    Slot& slot = slots_[c];
    if (slot.count != kPending) continue;
    const std::uint32_t total = std::min<std::uint32_t>(255, slot.hits + n);
    slot.hits = static_cast<std::uint8_t>(total);
    if (total >= kBuildAfter) todo.push_back(c);
  }
  if (todo.empty()) return;
  // Part t builds a contiguous block of the cells into its own buffer; the buffers are appended in
  // order, so the pool's layout does not depend on the threads' timing.
  const int parts = omp_get_max_threads();
  std::vector<std::vector<std::int32_t>> buffers(static_cast<std::size_t>(parts));
  std::vector<std::uint32_t> offset(todo.size());
  std::vector<std::uint16_t> length(todo.size());
  const auto n = static_cast<std::int64_t>(todo.size());
#pragma omp parallel for schedule(static, 1)
  for (int t = 0; t < parts; ++t) {
    std::vector<std::int32_t>& buffer = buffers[static_cast<std::size_t>(t)];
    Scratch scratch;
    for (std::int64_t i = n * t / parts; i < n * (t + 1) / parts; ++i) {
      make_list(todo[i], scratch);
      // (Never empty for finite points: p* passes both tests. An empty list would read as pending.)
      if (scratch.list.empty() || scratch.list.size() > kMaxList) {
        length[i] = kTree;
        continue;
      }
      offset[i] = static_cast<std::uint32_t>(buffer.size());
      length[i] = static_cast<std::uint16_t>(scratch.list.size());
      buffer.insert(buffer.end(), scratch.list.begin(), scratch.list.end());
    }
  }
  for (int t = 0; t < parts; ++t) {
    const bool fits = static_cast<std::int64_t>(pool_.size() + buffers[t].size()) <= kMaxEntries;
    const auto base = static_cast<std::uint32_t>(pool_.size());
    if (fits) pool_.insert(pool_.end(), buffers[t].begin(), buffers[t].end());
    for (std::int64_t i = n * t / parts; i < n * (t + 1) / parts; ++i) {
      const std::int64_t c = todo[i];
      if (length[i] == kTree || !fits) {
        slots_[c].count = kTree;  // too long, or over the memory budget: the tree's for good
      } else {
        slots_[c].start = base + offset[i];
        slots_[c].count = length[i];
      }
    }
  }
}

template class CellLists<float>;
template class CellLists<double>;

}  // namespace pymeshpose
