// SPDX-License-Identifier: MIT
#include "core/runtime.h"

#include <ATen/Parallel.h>
#include <c10/core/CPUAllocator.h>
#include <c10/core/impl/alloc_cpu.h>
#include <malloc.h>
#include <sys/mman.h>
#include <sched.h>

#include <cctype>
#include <cstdint>
#include <cstdlib>
#include <map>
#include <mutex>
#include <string>

#include "core/error.h"

namespace p3d {

namespace {

// ---- caching CPU allocator ----

/// Blocks below this size come straight from malloc (its bins serve them without page faults).
constexpr size_t kMinCachedBytes = size_t{64} << 10;
/// At most this many bytes of freed blocks are kept; a block freed beyond it goes back to the
/// system.
constexpr size_t kMaxCachedBytes = size_t{2} << 30;
/// Blocks from this size on are huge-page mappings (see allocate_block).
constexpr size_t kHugeBlockBytes = size_t{4} << 20;
constexpr size_t kHugePage = size_t{2} << 20;
/// In front of each block's data: its size and origin. 64 bytes keep the data 64-byte aligned,
/// as LibTorch's own allocator guarantees.
constexpr size_t kHeaderBytes = 64;

/// Size class of n >= kMinCachedBytes: n rounded up to 1/8 of its power of two (<= 12.5% slack);
/// from kHugeBlockBytes on, to whole 2 MiB pages.
size_t size_class(size_t n) {
  size_t step = 1;
  while ((step << 4) <= n) step <<= 1;  // step = 2^(floor(log2 n) - 3)
  size_t size = (n + step - 1) / step * step;
  if (size >= kHugeBlockBytes) size = (size + kHugePage - 1) / kHugePage * kHugePage;
  return size;
}

enum class BlockOrigin : uint8_t { kMalloc, kCachedMalloc, kHugeMapping };

struct BlockHeader {
  size_t size;  // usable bytes after the header
  BlockOrigin origin;
};

/// A block of `size` bytes (a multiple of 2 MiB) starting on a 2 MiB boundary, advised for
/// transparent huge pages, with its header in the 4 KiB page before it (one more 2 MiB of
/// address space, not advised, so the header costs one small page); returns the header's
/// address (data = header + kHeaderBytes) or nullptr. Unmapped by unmap_huge.
char* map_huge(size_t size) {
  const size_t length = size + kHugePage;  // the header's page + the data
  void* raw = ::mmap(nullptr, length + kHugePage, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
  if (raw == MAP_FAILED) return nullptr;
  const uintptr_t begin = reinterpret_cast<uintptr_t>(raw);
  const uintptr_t aligned = (begin + kHugePage - 1) / kHugePage * kHugePage;
  if (aligned > begin) ::munmap(raw, aligned - begin);
  const uintptr_t end = begin + length + kHugePage;
  if (end > aligned + length) ::munmap(reinterpret_cast<void*>(aligned + length), end - aligned - length);
  char* data = reinterpret_cast<char*>(aligned + kHugePage);
  ::madvise(data, size, MADV_HUGEPAGE);  // advisory: without THP a plain mapping
  return data - kHeaderBytes;
}

void unmap_huge(char* header, size_t size) {
  ::munmap(header + kHeaderBytes - kHugePage, size + kHugePage);
}

/// LibTorch's CPU allocator for the whole process: keeps freed tensor buffers for reuse, and
/// backs large ones with huge pages. Freshly mapped memory costs a page fault per 4 KiB page on
/// first touch (measured ~12-20 us each on this VM: a 30 MB buffer, 90 ms; 4.6 ms per MiB, 40x
/// a memset), and glibc 2.36 serves LibTorch's 64-byte-aligned large requests from new memory
/// even when an equal block was just freed: without this cache one cpu training iteration took
/// ~15k-70k page faults, and the sparse engine's kernel maps and features of 10^5-10^6 voxels
/// ran at twice the time per voxel at 1M voxels as at 100k. Blocks of >= 4 MiB are 2 MiB-aligned
/// mappings advised for transparent huge pages (a 2 MiB page faults in ~6 ms per 100 MiB, and
/// the sparse gathers over large feature tensors miss the TLB less); their data starts on a
/// 2 MiB boundary.
class CachingCpuAllocator final : public c10::Allocator {
 public:
  c10::DataPtr allocate(size_t n) const override {
    const bool cached = n >= kMinCachedBytes;
    const size_t size = cached ? size_class(n) : n;
    char* base = nullptr;
    if (cached) {
      // Best fit among the kept blocks, up to 1.5x the request: the sizes of the RoI heads'
      // tensors change from one iteration to the next with the number of RoIs.
      std::lock_guard<std::mutex> lock(mutex_);
      const auto it = free_.lower_bound(size);
      if (it != free_.end() && it->first <= size + size / 2) {
        base = it->second;
        cached_ -= it->first;
        free_.erase(it);
      }
    }
    if (base == nullptr) {
      BlockOrigin origin = cached ? BlockOrigin::kCachedMalloc : BlockOrigin::kMalloc;
      if (size >= kHugeBlockBytes) {
        base = map_huge(size);
        if (base != nullptr) origin = BlockOrigin::kHugeMapping;
      }
      if (base == nullptr) base = static_cast<char*>(c10::alloc_cpu(size + kHeaderBytes));
      *reinterpret_cast<BlockHeader*>(base) = {size, origin};
    }
    char* data = base + kHeaderBytes;
    return {data, data, &release, c10::Device(c10::DeviceType::CPU)};
  }

  // oneDNN (ideep) allocates through raw_allocate / raw_deallocate, which need a deleter of the
  // data pointer alone: the block's size lives in a header in front of the data.
  c10::DeleterFnPtr raw_deleter() const override { return &release; }

  static CachingCpuAllocator& instance() {
    static auto* a = new CachingCpuAllocator;  // never destroyed: tensors may outlive static destructors
    return *a;
  }

  size_t cached_bytes() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return cached_;
  }

  void release_cached() const {
    std::multimap<size_t, char*> blocks;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      blocks.swap(free_);
      cached_ = 0;
    }
    for (const auto& [size, base] : blocks) give_back(base);
  }

 private:
  static void give_back(char* base) {
    const BlockHeader h = *reinterpret_cast<const BlockHeader*>(base);
    if (h.origin == BlockOrigin::kHugeMapping) {
      unmap_huge(base, h.size);
    } else {
      c10::free_cpu(base);
    }
  }

  static void release(void* data) {
    char* base = static_cast<char*>(data) - kHeaderBytes;
    const BlockHeader h = *reinterpret_cast<const BlockHeader*>(base);
    if (h.origin != BlockOrigin::kMalloc) {
      CachingCpuAllocator& a = instance();
      std::lock_guard<std::mutex> lock(a.mutex_);
      if (a.cached_ + h.size <= kMaxCachedBytes) {
        a.free_.emplace(h.size, base);
        a.cached_ += h.size;
        return;
      }
    }
    give_back(base);
  }

  mutable std::mutex mutex_;
  mutable std::multimap<size_t, char*> free_;  // kept blocks by size
  mutable size_t cached_ = 0;
};

/// OMP_WAIT_POLICY=PASSIVE in the environment (libgomp reads it once, when it is loaded: it
/// cannot be chosen from inside the program). With the default policy, idle OpenMP workers spin
/// for ~300k iterations after every parallel region; on 2 CPUs shared with other processes they
/// burn the time slices the busy threads need. Measured at load average ~5 (cpu 2D stage per
/// image / training iteration): 1 thread 0.29 s / 2.6 s; 2 threads spinning 1.6 s / 6.0 s;
/// 2 threads passive 0.19-0.34 s / 1.5 s.
bool openmp_waits_passively() {
  const char* v = std::getenv("OMP_WAIT_POLICY");
  if (v == nullptr) return false;
  std::string s(v);
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s == "passive";
}

int available_cpus() {
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof(set), &set) != 0) return 1;
  return std::max(1, CPU_COUNT(&set));
}

}  // namespace

void configure_tensor_runtime(int threads) {
  static std::once_flag once;
  std::call_once(once, [] {
    // Trimming would hand freed heap back to the kernel, to be faulted in again.
    mallopt(M_TRIM_THRESHOLD, -1);  // as a size_t: never trim
    // Setting M_TRIM_THRESHOLD freezes glibc's mmap threshold at its 128 KiB default (its dynamic
    // raise is switched off), so every larger std::vector of the sparse engine (hash tables,
    // kernel maps, coordinate lists) was mapped fresh and page-faulted on each use: a cpu 3D
    // forward spent ~1/3 of its time in the kernel (898 ms -> 611 ms per forward with 32 MiB,
    // glibc's largest allowed value). Blocks up to it now come from the never-trimmed heap.
    mallopt(M_MMAP_THRESHOLD, 32 << 20);
    c10::SetCPUAllocator(&CachingCpuAllocator::instance(), /*priority=*/1);
  });
  if (threads <= 0) {
    if (const char* env = std::getenv("P3D_THREADS")) {
      char* end = nullptr;
      const long v = std::strtol(env, &end, 10);
      P3D_CHECK_INPUT(end != env && *end == '\0' && v > 0, "P3D_THREADS must be a positive integer, got '", env, "'");
      threads = static_cast<int>(v);
    } else if (std::getenv("OMP_NUM_THREADS") == nullptr) {
      threads = openmp_waits_passively() ? available_cpus() : 1;
    }
  }
  if (threads > 0) at::set_num_threads(threads);
}

int tensor_threads() { return at::get_num_threads(); }

bool caching_tensor_allocator_installed() { return c10::GetCPUAllocator() == &CachingCpuAllocator::instance(); }

size_t cached_tensor_bytes() { return CachingCpuAllocator::instance().cached_bytes(); }

void release_cached_tensor_memory() { CachingCpuAllocator::instance().release_cached(); }

}  // namespace p3d
