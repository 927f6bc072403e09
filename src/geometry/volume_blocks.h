// SPDX-License-Identifier: MIT
// Coarser grids from finer volumes by f x f x f blocks (FrustumGrid::downsampled: coarse voxel j is
// the block of fine voxels f*j .. f*j + f-1 on every axis). One rule serves the evaluation at 6 cm
// (eval/resolution.h) and the 3D stage's targets on the cpu config's 128^3 grid.
#pragma once

#include <torch/types.h>

namespace p3d::geometry {

/// For every block of a [D0, D1, D2] float32 distance volume (each Di divisible by `factor`), the
/// flat index (x * D1 + y) * D2 + z of its voxel of smallest |distance| (ties: the first in
/// lexicographic (dx, dy, dz) order). Returns [D0/f, D1/f, D2/f] int64.
torch::Tensor nearest_surface_in_blocks(const torch::Tensor& distance, int64_t factor);

/// A coarse voxel is set when any voxel of its block is: [D0, D1, D2] bool -> [D0/f, D1/f, D2/f].
torch::Tensor any_in_blocks(const torch::Tensor& mask, int64_t factor);

}  // namespace p3d::geometry
