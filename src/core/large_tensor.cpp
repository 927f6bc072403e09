// SPDX-License-Identifier: MIT
#include "core/large_tensor.h"

#include <c10/util/accumulate.h>

#if defined(__linux__)
#include <sys/mman.h>
#endif

#include <cstdint>
#include <map>
#include <mutex>

namespace p3d {

#if defined(__linux__)
namespace {

constexpr size_t kHugePage = size_t{2} << 20;

// Freed mappings by length. Guarded by its mutex; blocks are returned by tensor deleters, which
// may run on any thread.
class BlockCache {
 public:
  void* take(size_t length, size_t* got) {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = free_.lower_bound(length);
    if (it == free_.end() || it->first > length + length / 4 + kHugePage) return nullptr;
    *got = it->first;
    void* p = it->second;
    cached_ -= it->first;
    free_.erase(it);
    return p;
  }
  void give(void* p, size_t length) {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (cached_ + length <= static_cast<size_t>(kLargeTensorCacheBytes)) {
        free_.emplace(length, p);
        cached_ += length;
        return;
      }
    }
    ::munmap(p, length);
  }
  size_t cached() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return cached_;
  }
  void release() {
    std::multimap<size_t, void*> blocks;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      blocks.swap(free_);
      cached_ = 0;
    }
    for (const auto& [length, p] : blocks) ::munmap(p, length);
  }

 private:
  mutable std::mutex mutex_;
  std::multimap<size_t, void*> free_;
  size_t cached_ = 0;
};

// Never destroyed: tensors freed during static destruction still find it.
BlockCache& cache() {
  static BlockCache* c = new BlockCache;
  return *c;
}

// A fresh mapping of `length` bytes (a multiple of 2 MiB) starting on a 2 MiB boundary (huge
// pages only back aligned 2 MiB ranges), or nullptr.
void* map_huge(size_t length) {
  void* raw = ::mmap(nullptr, length + kHugePage, PROT_READ | PROT_WRITE,
                     MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
  if (raw == MAP_FAILED) return nullptr;
  const uintptr_t begin = reinterpret_cast<uintptr_t>(raw);
  const uintptr_t aligned = (begin + kHugePage - 1) / kHugePage * kHugePage;
  if (aligned > begin) ::munmap(raw, aligned - begin);
  const uintptr_t end = begin + length + kHugePage;
  if (end > aligned + length) ::munmap(reinterpret_cast<void*>(aligned + length), end - aligned - length);
  void* data = reinterpret_cast<void*>(aligned);
  ::madvise(data, length, MADV_HUGEPAGE);  // advisory: without THP it is a plain mapping
  return data;
}

}  // namespace
#endif

at::Tensor empty_large(at::IntArrayRef sizes, at::ScalarType dtype) {
  const at::TensorOptions options = at::TensorOptions().dtype(dtype);
  const int64_t bytes = c10::multiply_integers(sizes) * static_cast<int64_t>(c10::elementSize(dtype));
  if (bytes < kLargeTensorBytes) return at::empty(sizes, options);
#if defined(__linux__)
  const size_t length = (static_cast<size_t>(bytes) + kHugePage - 1) / kHugePage * kHugePage;
  size_t got = length;
  void* data = cache().take(length, &got);
  if (data == nullptr) data = map_huge(length);
  if (data != nullptr)
    return at::from_blob(data, sizes, [got](void* p) { cache().give(p, got); }, options);
#endif
  return at::empty(sizes, options);
}

at::Tensor full_large(at::IntArrayRef sizes, const at::Scalar& value, at::ScalarType dtype) {
  return empty_large(sizes, dtype).fill_(value);
}

int64_t large_tensor_cached_bytes() {
#if defined(__linux__)
  return static_cast<int64_t>(cache().cached());
#else
  return 0;
#endif
}

void release_large_tensor_cache() {
#if defined(__linux__)
  cache().release();
#endif
}

}  // namespace p3d
