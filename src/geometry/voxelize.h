// SPDX-License-Identifier: MIT
#pragma once

#include <cstdint>
#include <vector>

#include "geometry/frustum_grid.h"
#include "io/mesh.h"

namespace p3d::geometry {

/// A mesh turned into the volumes of an evaluable prediction, on the voxels of a grid
/// (flat index as FrustumGrid::flat_index).
struct VoxelizedMesh {
  std::vector<float> distance;     // unsigned distance of each voxel centre to the mesh, voxel units
  std::vector<int32_t> semantic;   // labels of the nearest mesh point (0 beyond the band)
  std::vector<int32_t> instance;
};

/// Voxelizes a triangle mesh given in camera space (metres) at the grid's resolution (3 cm for
/// synthetic data and 6 cm for real data in the paper), so that mesh-only methods are evaluated
/// with the same |distance| < 1 surface rule as volumetric ones. For every voxel whose centre lies
/// within `band` voxels of a triangle, `distance` is the exact point-triangle distance (min over
/// triangles) and the labels are those of the vertex of the nearest triangle with the largest
/// barycentric weight at the nearest point; other voxels get `band`. Triangles are split at edge
/// midpoints until no edge is longer than 2 voxels, so large triangles cost no more than small
/// ones. Without per-vertex labels the labels stay 0. Point clouds (no faces) give each point's
/// voxel distance 0 and the point's labels.
VoxelizedMesh voxelize_mesh(const io::Mesh& mesh, const FrustumGrid& grid, double band = 1.5);

}  // namespace p3d::geometry
