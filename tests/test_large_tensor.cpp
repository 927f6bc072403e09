// SPDX-License-Identifier: MIT
#include <ATen/ATen.h>
#include <gtest/gtest.h>

#include <cstdint>

#include "core/large_tensor.h"

namespace p3d {
namespace {

TEST(LargeTensor, SmallAndLargeBehaveLikeAtEmpty) {
  for (int64_t rows : {int64_t{3}, int64_t{300000}}) {  // 36 bytes and 14 MB
    at::Tensor t = empty_large({rows, 3}, at::kFloat);
    EXPECT_EQ(t.sizes(), (at::IntArrayRef{rows, 3}));
    EXPECT_EQ(t.scalar_type(), at::kFloat);
    EXPECT_TRUE(t.is_contiguous());
    EXPECT_TRUE(t.device().is_cpu());
    t.copy_(at::arange(rows * 3, at::kFloat).view({rows, 3}));
    EXPECT_EQ(t[rows - 1][2].item<float>(), static_cast<float>(rows * 3 - 1));
    at::Tensor u = full_large({rows, 3}, -1, at::kInt);
    EXPECT_TRUE(u.eq(-1).all().item<bool>());
  }
}

#if defined(__linux__)
// Large buffers start on a 2 MiB boundary (huge pages back only aligned 2 MiB ranges).
TEST(LargeTensor, LargeBuffersAreHugePageAligned) {
  at::Tensor t = empty_large({kLargeTensorBytes / 4}, at::kFloat);
  EXPECT_EQ(reinterpret_cast<uintptr_t>(t.data_ptr()) % (uintptr_t{2} << 20), 0u);
  at::Tensor view = t.narrow(0, 10, 100);  // the mapping outlives the first tensor
  t = at::Tensor();
  view.fill_(2.0f);
  EXPECT_EQ(view.sum().item<float>(), 200.0f);
}

// A freed large block serves the next request of a similar size; release returns them all.
TEST(LargeTensor, FreedBlocksAreReused) {
  release_large_tensor_cache();
  const int64_t n = 2 * kLargeTensorBytes;  // bytes, as int8
  at::Tensor a = empty_large({n}, at::kChar);
  void* p = a.data_ptr();
  a = at::Tensor();
  EXPECT_GE(large_tensor_cached_bytes(), n);
  at::Tensor b = empty_large({n - 1000}, at::kChar);
  EXPECT_EQ(b.data_ptr(), p);
  EXPECT_EQ(large_tensor_cached_bytes(), 0);
  at::Tensor c = empty_large({8 * n}, at::kChar);  // far larger: a new mapping
  EXPECT_NE(c.data_ptr(), p);
  b = at::Tensor();
  c = at::Tensor();
  EXPECT_GE(large_tensor_cached_bytes(), 9 * n);
  release_large_tensor_cache();
  EXPECT_EQ(large_tensor_cached_bytes(), 0);
}
#endif

}  // namespace
}  // namespace p3d
