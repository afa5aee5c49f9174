#include "common/scratch.hpp"

#include <cstdlib>
#include <mutex>
#include <new>
#include <utility>
#include <vector>

namespace pymeshpose {

namespace {

struct Block {
  void* data;
  size_t bytes;
};

// The cache: free blocks, oldest first.
struct Cache {
  std::mutex mutex;
  std::vector<Block> blocks;
  size_t held = 0;
};

Cache& cache() {
  static Cache* c = new Cache();  // never destroyed: buffers may be returned during interpreter exit
  return *c;
}

constexpr size_t kAlign = 64;

size_t rounded(size_t bytes) { return (bytes + 4095) & ~size_t(4095); }

void* take(size_t bytes) {
  Cache& c = cache();
  {
    std::lock_guard<std::mutex> lock(c.mutex);
    // the smallest cached block that fits and wastes at most half of itself
    size_t best = c.blocks.size();
    for (size_t i = 0; i < c.blocks.size(); ++i) {
      const size_t b = c.blocks[i].bytes;
      if (b >= bytes && b / 2 <= bytes && (best == c.blocks.size() || b < c.blocks[best].bytes)) best = i;
    }
    if (best < c.blocks.size()) {
      void* p = c.blocks[best].data;
      c.held -= c.blocks[best].bytes;
      c.blocks.erase(c.blocks.begin() + static_cast<std::ptrdiff_t>(best));
      return p;
    }
  }
  void* p = std::aligned_alloc(kAlign, bytes);
  if (!p) throw std::bad_alloc();
  return p;
}

void give_back(void* data, size_t bytes) {
  Cache& c = cache();
  std::vector<void*> to_free;
  {
    std::lock_guard<std::mutex> lock(c.mutex);
    if (bytes > kScratchCacheBytes) {
      to_free.push_back(data);
    } else {
      while (c.held + bytes > kScratchCacheBytes) {  // the oldest blocks make room
        to_free.push_back(c.blocks.front().data);
        c.held -= c.blocks.front().bytes;
        c.blocks.erase(c.blocks.begin());
      }
      c.blocks.push_back({data, bytes});
      c.held += bytes;
    }
  }
  for (void* p : to_free) std::free(p);
}

}  // namespace

ScratchBuffer::ScratchBuffer(size_t bytes) : bytes_(rounded(bytes)) { data_ = take(bytes_); }

ScratchBuffer::~ScratchBuffer() {
  if (data_) give_back(data_, bytes_);
}

ScratchBuffer::ScratchBuffer(ScratchBuffer&& other) noexcept
    : data_(std::exchange(other.data_, nullptr)), bytes_(std::exchange(other.bytes_, 0)) {}

ScratchBuffer& ScratchBuffer::operator=(ScratchBuffer&& other) noexcept {
  if (this != &other) {
    if (data_) give_back(data_, bytes_);
    data_ = std::exchange(other.data_, nullptr);
    bytes_ = std::exchange(other.bytes_, 0);
  }
  return *this;
}

size_t scratch_cached_bytes() {
  Cache& c = cache();
  std::lock_guard<std::mutex> lock(c.mutex);
  return c.held;
}

void empty_scratch_cache() {
  Cache& c = cache();
  std::vector<Block> blocks;
  {
    std::lock_guard<std::mutex> lock(c.mutex);
    blocks.swap(c.blocks);
    c.held = 0;
  }
  for (const Block& b : blocks) std::free(b.data);
}

}  // namespace pymeshpose
