// Thread count shared by every kernel. Python's pymeshpose.set_num_threads() sets it together with
// torch's, so the two never oversubscribe the cores. OpenMP is libgomp, the one torch also loads.
#pragma once

#include <omp.h>

#include <algorithm>
#include <cstdint>

namespace pymeshpose {

void set_num_threads(int n);
int get_num_threads();

struct Rows {
  int64_t begin, end;
};

// The contiguous share of n rows that thread `tid` of `nt` owns (the same in every phase, so a thread
// can use its own rows of a phase's output without a barrier).
inline Rows thread_rows(int64_t n, int tid, int nt) {
  const int64_t chunk = n / nt, rest = n % nt;
  const int64_t begin = tid * chunk + std::min<int64_t>(tid, rest);
  return {begin, begin + chunk + (tid < rest ? 1 : 0)};
}

// Runs body(tid, nt) on every thread of a parallel region, or on one thread when the work is too
// small to pay for waking the others; body may contain `#pragma omp barrier` (orphaned barriers are
// no-ops outside a parallel region).
template <typename Body>
void run_threads(double flops, Body&& body) {
  if (flops < 2e5 || get_num_threads() == 1) {
    body(0, 1);
    return;
  }
#pragma omp parallel
  body(omp_get_thread_num(), omp_get_num_threads());
}

}  // namespace pymeshpose
