// SPDX-License-Identifier: MIT
#pragma once

#include <torch/types.h>

#include "io/ndarray.h"

namespace p3d::data {

/// Wraps an NdArray's buffer as a CPU tensor without copying (the tensor owns the buffer).
/// float16 becomes torch::kHalf, uint32 becomes kInt32 bit patterns only if all values fit —
/// otherwise kInt64; bool becomes kBool.
torch::Tensor ndarray_to_tensor(io::NdArray&& array);

/// An uninitialised CPU tensor whose buffer is 2 MiB aligned and advised for transparent huge
/// pages. First-touch page faults of fresh 64 MiB volumes cost ~0.4 s per volume on this kind of
/// machine with 4 KiB pages, far more than the work done on them; huge pages remove most of it.
/// Under the process's caching allocator (core/runtime.h) a plain torch::empty: its blocks of this
/// size are huge-page mappings already, reused from one sample to the next without faulting.
torch::Tensor empty_volume(const std::vector<int64_t>& shape, torch::ScalarType dtype);

/// [H, W, 3] uint8 RGB -> [3, H, W] float32 with ImageNet's mean and std taken out: the 2D
/// stage's input (the normalisation torchvision's ResNets use, kept for imported weights).
torch::Tensor normalize_rgb(const torch::Tensor& rgb_hwc_u8);

/// Copies a CPU tensor (any supported dtype, made contiguous) into an NdArray.
io::NdArray tensor_to_ndarray(const torch::Tensor& tensor);

}  // namespace p3d::data
