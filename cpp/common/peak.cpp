#include "common/peak.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "common/parallel.hpp"
#include "common/simd.hpp"

namespace pymeshpose {

namespace {

// multiply-adds per chain in one timed slice (~0.3 ms); the rate is that of the fastest slice, so that
// the clock's ramp-up at the start (a 0.2 s run read 12% low without this) does not count
constexpr long kRounds = 1 << 16;

// a <- a * m + c converges to c / (1 - m) = 1: no overflow, no denormals, and nothing the compiler
// can fold away, since the final sum is returned.
#if PYMESHPOSE_X86_SIMD
__attribute__((target("avx2,fma"))) float fma_rounds_avx2(long rounds, float seed) {
  const __m256 m = _mm256_set1_ps(0.999999f), c = _mm256_set1_ps(1e-6f);
  __m256 a[12];
  for (int i = 0; i < 12; ++i) a[i] = _mm256_set1_ps(seed + 0.01f * i);
  for (long r = 0; r < rounds; ++r)
    for (int i = 0; i < 12; ++i) a[i] = _mm256_fmadd_ps(a[i], m, c);
  __m256 s = a[0];
  for (int i = 1; i < 12; ++i) s = _mm256_add_ps(s, a[i]);
  alignas(32) float out[8];
  _mm256_store_ps(out, s);
  return out[0] + out[7];
}
#endif

float fma_rounds_baseline(long rounds, float seed) {
  float a[48];
  for (int i = 0; i < 48; ++i) a[i] = seed + 0.01f * i;
  for (long r = 0; r < rounds; ++r)
    for (int i = 0; i < 48; ++i) a[i] = a[i] * 0.999999f + 1e-6f;
  float s = 0;
  for (int i = 0; i < 48; ++i) s += a[i];
  return s;
}

}  // namespace

double fma_peak_gflops(double seconds) {
  if (!(seconds > 0 && seconds <= 10))
    throw std::invalid_argument("seconds: expected a duration in (0, 10], got " + std::to_string(seconds));
  const bool simd = simd_avx2_fma();
  const double flops_per_round = simd ? 2.0 * 12 * 8 : 2.0 * 48;
  const int nt = get_num_threads();
  std::vector<double> rate(static_cast<size_t>(nt), 0.0);
  std::vector<float> sink(static_cast<size_t>(nt), 0.0f);
#pragma omp parallel num_threads(nt)
  {
    const int tid = omp_get_thread_num();
    using clock = std::chrono::steady_clock;
    const auto start = clock::now();
    auto t0 = start;
    double best = 0;
    float s = 0;
    do {
#if PYMESHPOSE_X86_SIMD
      s += simd ? fma_rounds_avx2(kRounds, 1.0f + s * 1e-9f) : fma_rounds_baseline(kRounds, 1.0f + s * 1e-9f);
#else
      s += fma_rounds_baseline(kRounds, 1.0f + s * 1e-9f);
#endif
      const auto t1 = clock::now();
      best = std::max(best, kRounds * flops_per_round / std::chrono::duration<double>(t1 - t0).count());
      t0 = t1;
    } while (std::chrono::duration<double>(t0 - start).count() < seconds);
    rate[static_cast<size_t>(tid)] = best;
    sink[static_cast<size_t>(tid)] = s;
  }
  double total = 0;
  for (size_t t = 0; t < rate.size(); ++t) total += std::isfinite(sink[t]) ? rate[t] : 0.0;
  return total / 1e9;
}

}  // namespace pymeshpose
