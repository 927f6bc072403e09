// SPDX-License-Identifier: MIT
#pragma once

#include <torch/types.h>

#include "io/ndarray.h"

namespace p3d::data {

/// Wraps an NdArray's buffer as a CPU tensor without copying (the tensor owns the buffer).
/// float16 becomes torch::kHalf, uint32 becomes kInt32 bit patterns only if all values fit —
/// otherwise kInt64; bool becomes kBool.
torch::Tensor ndarray_to_tensor(io::NdArray&& array);

/// Copies a CPU tensor (any supported dtype, made contiguous) into an NdArray.
io::NdArray tensor_to_ndarray(const torch::Tensor& tensor);

}  // namespace p3d::data
