// Work buffers that the kernels need only during a call (e.g. cheb_conv's Q and its batch-folded copy),
// kept for the next call instead of being freed. A fresh buffer of a few MB costs a page fault for every
// 4 KB page on its first touch each call (glibc hands memory of that size back to the kernel on free):
// ~690 faults a 64 -> 3 cheb_conv forward at B = 8, V = 2562, which took 3.7-3.9 ms with fresh buffers and
// 2.7 ms with cached ones.
//
// The cache holds at most kScratchCacheBytes; empty_scratch_cache() frees it all (pymeshpose.empty_cache()).
// Thread-safe: concurrent calls take different buffers.
#pragma once

#include <cstddef>

namespace pymeshpose {

constexpr size_t kScratchCacheBytes = size_t(64) << 20;

// An uninitialised buffer of at least `bytes` bytes, 64-byte aligned, returned to the cache when it goes
// out of scope (or freed, when the cache would exceed its limit).
class ScratchBuffer {
 public:
  ScratchBuffer() = default;
  explicit ScratchBuffer(size_t bytes);
  ~ScratchBuffer();
  ScratchBuffer(const ScratchBuffer&) = delete;
  ScratchBuffer& operator=(const ScratchBuffer&) = delete;
  ScratchBuffer(ScratchBuffer&& other) noexcept;
  ScratchBuffer& operator=(ScratchBuffer&& other) noexcept;

  template <typename T>
  T* as() const {
    return static_cast<T*>(data_);
  }

 private:
  void* data_ = nullptr;
  size_t bytes_ = 0;
};

// A buffer of n values of T (none for n = 0).
template <typename T>
ScratchBuffer scratch(size_t n) {
  return n ? ScratchBuffer(n * sizeof(T)) : ScratchBuffer();
}

size_t scratch_cached_bytes();  // bytes held by the cache now (buffers not in use)
void empty_scratch_cache();

}  // namespace pymeshpose
