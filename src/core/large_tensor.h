// SPDX-License-Identifier: MIT
// Large CPU tensors: huge-page backed and recycled within the process.
//
// Fresh memory is expensive on the project's machine (a 2-core VM): first touching a 4 KiB page
// costs ~20 us (4.6 ms per MiB measured, 40x a memset), and even a 2 MiB huge page costs ~6 ms
// per 100 MiB once the hypervisor has taken the freed pages back. glibc returns every block above
// its mmap threshold (at most 32 MiB) to the kernel on free, so each large tensor of a repeated
// computation (kernel maps and features of 10^5-10^6 voxels) paid that again: 1M voxels ran at
// twice the time per voxel of 100k. Here large blocks are mapped with MADV_HUGEPAGE and, when
// freed, kept for the next request of a similar size.
#pragma once

#include <ATen/ATen.h>

namespace p3d {

/// Smallest size (bytes) that empty_large() serves from huge-page mappings; smaller requests use
/// at::empty (glibc recycles those itself).
constexpr int64_t kLargeTensorBytes = int64_t{4} << 20;
/// Most bytes of freed large blocks kept for reuse; beyond it freed blocks go back to the system.
constexpr int64_t kLargeTensorCacheBytes = int64_t{2} << 30;

/// Uninitialised contiguous CPU tensor like at::empty(sizes, dtype). From kLargeTensorBytes on
/// (Linux) it is a huge-page mapping, reused from an earlier freed one of at least its size and
/// at most 1.25x + 2 MiB of it when one is cached; elsewhere, or if mapping fails, at::empty.
at::Tensor empty_large(at::IntArrayRef sizes, at::ScalarType dtype);

/// Like at::full(sizes, value, dtype), allocated with empty_large().
at::Tensor full_large(at::IntArrayRef sizes, const at::Scalar& value, at::ScalarType dtype);

/// Bytes of freed large blocks currently kept for reuse.
int64_t large_tensor_cached_bytes();
/// Returns every kept block to the system.
void release_large_tensor_cache();

}  // namespace p3d
