#include "common/simd.hpp"

#include <atomic>

namespace pymeshpose {

namespace {

std::atomic<bool> g_simd_allowed{true};

bool cpu_has_avx2_fma() {
#if PYMESHPOSE_X86_SIMD
  static const bool has = [] {
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  }();
  return has;
#else
  return false;
#endif
}

}  // namespace

bool simd_avx2_fma() { return cpu_has_avx2_fma() && g_simd_allowed.load(std::memory_order_relaxed); }

bool allow_simd(bool allow) {
  g_simd_allowed.store(allow);
  return simd_avx2_fma();
}

}  // namespace pymeshpose
