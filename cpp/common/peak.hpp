// The float32 multiply-add throughput of this CPU, measured: the ceiling that benchmarks compare
// dense kernels against (bench/kernels_cheb.py), in the same run and at the same thread count.
#pragma once

namespace pymeshpose {

// GFLOP/s (2 flops per multiply-add) of independent float32 multiply-add chains, in the fastest timed
// slice of each thread, summed over the core's threads (get_num_threads()), each running for
// `seconds` (in (0, 10]). With AVX2 and FMA (simd_avx2_fma()) the chains are 12 8-wide FMA registers,
// more than an FMA's latency times its throughput, so nothing but the FMA units bounds them; otherwise
// they are plain float loops as the baseline build vectorises them (SSE2 multiplies and adds), the
// ceiling of the baseline kernels.
double fma_peak_gflops(double seconds);

}  // namespace pymeshpose
