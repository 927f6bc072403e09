// SPDX-License-Identifier: MIT
// Hand-made frustum grids whose every voxel position can be worked out by hand.
#pragma once

#include <array>
#include <cstdint>

#include "geometry/frustum_grid.h"

namespace p3d::test {

// A 4x4 camera, fx = fy = 4, cx = cy = 1.5, frustum 1..2 m. With 0.25 m voxels the frustum's
// corners give min = (-3, -3, 4) voxels and extent (8, 8, 4); in an 8 x 8 x 8 grid the pad is
// (0, 0, 2), so (no index offset) g = (4x + 3, 4y + 3, 4z - 2). At depth z a pixel u lands at
// g_x = 4 (u - 1.5) z / 4 + 3 = (u - 1.5) z + 3.
inline geometry::FrustumGrid small_grid(double voxel = 0.25, std::array<int64_t, 3> dims = {8, 8, 8}) {
  geometry::FrustumGridOptions o;
  o.intrinsics = {4.0, 4.0, 1.5, 1.5, 4, 4};
  o.voxel_size = voxel;
  o.depth_min = 1.0;
  o.depth_max = 2.0;
  o.grid_dims = dims;
  o.index_offset = {0, 0, 0};
  return geometry::FrustumGrid(o);
}

}  // namespace p3d::test
