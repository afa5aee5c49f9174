// Sums over rows that give the same bits at any thread count: fixed blocks of rows, each summed into
// its own partial, the partials added in block order.
#pragma once

#include <algorithm>
#include <cstdint>
#include <vector>

#include "common/array.hpp"
#include "common/gemm.hpp"
#include "common/parallel.hpp"

namespace pymeshpose {

// out[q] = sum over blocks t < parts of part(t, q), in that order, for this thread's share of the n entries.
template <typename T, typename Part>
void sum_partials(int64_t n, int64_t parts, int tid, int nt, Part part, T* out) {
  const Rows e = thread_rows(n, tid, nt);
  for (int64_t q = e.begin; q < e.end; ++q) {
    T s = 0;
    for (int64_t t = 0; t < parts; ++t) s += part(t, q);
    out[q] = s;
  }
}

// The sums over rows (grad_W, grad_b) run over fixed blocks of rows, each summed into its own partial, and
// the partials are added in block order: the result is bitwise the same at any thread count (per-thread
// partials would round differently at 1 and 2 threads, or when a concurrent call gets another team size).
// Blocks of whole kSumChunk-row chunks (add_transposed_product's), at most 64 of them, at least 256 rows each.
struct RowBlocks {
  int64_t rows = 0, size = 0, count = 0;
  explicit RowBlocks(int64_t rows_) : rows(rows_) {
    const int64_t want = std::clamp<int64_t>(rows / 256, 1, 64);
    constexpr int64_t chunk = gemm::kSumChunk;
    size = std::max(chunk, ((rows + want - 1) / want + chunk - 1) / chunk * chunk);
    count = rows ? (rows + size - 1) / size : 0;
  }
  Rows block(int64_t q) const { return {q * size, std::min(rows, (q + 1) * size)}; }
};

// partial[q] = the column sums of the rows of block q of g (rows x f), for the blocks `mine` of this thread.
template <typename T>
void block_column_sums(const T* g, int64_t f, const RowBlocks& blocks, Rows mine,
                       std::vector<Eigen::Matrix<T, 1, Eigen::Dynamic>>& partial) {
  for (int64_t q = mine.begin; q < mine.end; ++q) {
    const Rows r = blocks.block(q);
    partial[q] = ConstMapMatrix<T>(g + r.begin * f, r.end - r.begin, f).colwise().sum();
  }
}

}  // namespace pymeshpose
