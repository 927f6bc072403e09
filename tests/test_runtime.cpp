// SPDX-License-Identifier: MIT
// Process-wide tensor runtime settings: the caching allocator's reuse and the thread setting.
#include <gtest/gtest.h>
#include <ATen/ATen.h>
#include <ATen/Parallel.h>

#include <sched.h>

#include <cstdlib>
#include <string>

#include "core/error.h"
#include "core/runtime.h"
#include "data/tensor_convert.h"
#include "test_util.h"

using namespace p3d;

TEST(TensorRuntime, CachingAllocatorReusesFreedBuffers) {
  configure_tensor_runtime(at::get_num_threads());
  void* first = nullptr;
  {
    const at::Tensor a = at::empty({1 << 20});  // 4 MiB
    first = a.data_ptr();
  }
  const size_t kept = cached_tensor_bytes();
  EXPECT_GE(kept, size_t{4} << 20);
  {
    // A slightly smaller request of the same size class gets the same block back.
    const at::Tensor b = at::empty({(1 << 20) - 1000});
    EXPECT_EQ(b.data_ptr(), first);
    EXPECT_EQ(cached_tensor_bytes(), kept - (size_t{4} << 20));
    b.fill_(1.5f);  // the block is writable memory of the requested size
    EXPECT_EQ(b.sum().item<float>(), 1.5f * ((1 << 20) - 1000));
  }
  EXPECT_EQ(cached_tensor_bytes(), kept);
  // Small tensors are not kept.
  { const at::Tensor s = at::empty({100}); }
  EXPECT_EQ(cached_tensor_bytes(), kept);
  // Data is 64-byte aligned, as LibTorch's own allocator guarantees.
  const at::Tensor c = at::empty({3 << 18});
  EXPECT_EQ(reinterpret_cast<uintptr_t>(c.data_ptr()) % 64, 0u);
}

// Buffers of >= 4 MiB (the sparse engine's kernel maps and features) are huge-page mappings:
// their data starts on a 2 MiB boundary, they are recycled for similar sizes, and
// release_cached_tensor_memory returns them all.
TEST(TensorRuntime, LargeBuffersAreRecycledHugePageMappings) {
  configure_tensor_runtime(at::get_num_threads());
  release_cached_tensor_memory();
  EXPECT_EQ(cached_tensor_bytes(), 0u);
  const int64_t n = int64_t{8} << 20;  // bytes, as int8
  at::Tensor a = at::empty({n}, at::kChar);
  void* p = a.data_ptr();
  EXPECT_EQ(reinterpret_cast<uintptr_t>(p) % (uintptr_t{2} << 20), 0u);
  at::Tensor view = a.narrow(0, 10, 100);  // the block outlives the first tensor
  a = at::Tensor();
  EXPECT_EQ(cached_tensor_bytes(), 0u);
  view.fill_(2);
  EXPECT_EQ(view.sum().item<int64_t>(), 200);
  view = at::Tensor();
  EXPECT_GE(cached_tensor_bytes(), static_cast<size_t>(n));
  at::Tensor b = at::empty({n - 1000}, at::kChar);
  EXPECT_EQ(b.data_ptr(), p);
  EXPECT_EQ(cached_tensor_bytes(), 0u);
  at::Tensor c = at::full({8 * n}, 3, at::kChar);  // far larger: a new mapping
  EXPECT_NE(c.data_ptr(), p);
  EXPECT_TRUE(c.eq(3).all().item<bool>());
  b = at::Tensor();
  c = at::Tensor();
  EXPECT_GE(cached_tensor_bytes(), static_cast<size_t>(9 * n));
  release_cached_tensor_memory();
  EXPECT_EQ(cached_tensor_bytes(), 0u);
}

// A dataset's volumes: under the caching allocator a freed volume's block is the next sample's
// (no fresh pages to fault in), 2 MiB aligned either way.
TEST(TensorRuntime, VolumesReuseTheCachingAllocatorsBlocks) {
  configure_tensor_runtime(at::get_num_threads());
  EXPECT_TRUE(caching_tensor_allocator_installed());
  void* first = nullptr;
  {
    const torch::Tensor v = data::empty_volume({256, 256, 256}, torch::kFloat32);
    first = v.data_ptr();
    EXPECT_EQ(reinterpret_cast<uintptr_t>(first) % (uintptr_t{2} << 20), 0u);
  }
  const torch::Tensor again = data::empty_volume({256, 256, 256}, torch::kFloat32);
  EXPECT_EQ(again.data_ptr(), first);
  const torch::Tensor small = data::empty_volume({8, 8, 8}, torch::kInt64);
  EXPECT_EQ(small.numel(), 512);
}

TEST(TensorRuntime, ThreadsFromArgumentOrEnvironment) {
  const int before = at::get_num_threads();
  configure_tensor_runtime(1);
  EXPECT_EQ(tensor_threads(), 1);
  ::setenv("P3D_THREADS", "2", 1);
  configure_tensor_runtime();
  EXPECT_EQ(tensor_threads(), 2);
  ::setenv("P3D_THREADS", "two", 1);
  const std::string msg = test::input_error_of([] { configure_tensor_runtime(); });
  EXPECT_NE(msg.find("P3D_THREADS"), std::string::npos) << msg;
  ::unsetenv("P3D_THREADS");
  // Without either variable: all CPUs only when OpenMP waits passively.
  if (std::getenv("OMP_NUM_THREADS") == nullptr) {
    const char* policy = std::getenv("OMP_WAIT_POLICY");
    const std::string saved = policy ? policy : "";
    ::setenv("OMP_WAIT_POLICY", "active", 1);
    configure_tensor_runtime();
    EXPECT_EQ(tensor_threads(), 1);
    ::setenv("OMP_WAIT_POLICY", "PASSIVE", 1);
    configure_tensor_runtime();
    cpu_set_t set;
    CPU_ZERO(&set);
    ASSERT_EQ(sched_getaffinity(0, sizeof(set), &set), 0);
    EXPECT_EQ(tensor_threads(), CPU_COUNT(&set));
    if (policy) {
      ::setenv("OMP_WAIT_POLICY", saved.c_str(), 1);
    } else {
      ::unsetenv("OMP_WAIT_POLICY");
    }
  }
  at::set_num_threads(before);
}
