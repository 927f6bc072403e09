// SPDX-License-Identifier: MIT
#pragma once

#include <array>
#include <cstdint>
#include <string>

#include "geometry/camera.h"
#include "geometry/frustum_grid.h"
#include "io/mesh.h"

namespace p3d::geometry {

/// Flat index of the labelled voxel (labels[v] != 0) whose centre is nearest (Euclidean) to the
/// continuous grid point p, among voxels within Chebyshev distance max_radius of round(p); -1 when
/// there is none. Ties go to the first in x, y, z scan order. `labels`: [D0, D1, D2] int32.
int64_t nearest_labelled_voxel(const int32_t* labels, const std::array<int64_t, 3>& dims, const Vec3& p,
                               int max_radius);

/// How a panoptic mesh is coloured (palettes: class_color / instance_color of core/labels.h).
enum class MeshColoring {
  kSemantic,  // by class
  kInstance,  // by instance id (0 = grey)
  kPanoptic,  // things by instance, stuff (and unlabelled) by class
};

struct PanopticMeshOptions {
  /// Iso-level of the distance field: 1.0 for the unsigned distance of 3D-Front, 0 for signed.
  double iso_level = 1.0;
  /// Vertices take the labels of the nearest labelled voxel within this many voxels (else 0).
  int label_radius = 3;
};

/// Marching cubes on `distance` ([D0, D1, D2] float32) at options.iso_level; every vertex takes
/// the semantic label and instance id of its nearest labelled voxel (semantic != 0) of
/// `semantic` / `instance` ([D0, D1, D2] int32); positions are converted from grid coordinates to
/// camera space in metres with grid.grid_to_camera (x right, y down, z forward). Colours: kPanoptic.
io::Mesh extract_panoptic_mesh(const float* distance, const int32_t* semantic, const int32_t* instance,
                               const FrustumGrid& grid, const PanopticMeshOptions& options = {});

/// Re-colours `mesh` (which must carry semantic and instance per vertex) in place.
void color_mesh(io::Mesh& mesh, MeshColoring coloring);

/// Applies a row-major 4x4 rigid/affine transform (e.g. campose camera2world) to the positions.
void transform_mesh(io::Mesh& mesh, const Mat4& transform);

/// Writes `<prefix>_semantic.ply`, `<prefix>_instance.ply` and `<prefix>_panoptic.ply` (binary,
/// atomically), each with `semantic` and `instance` vertex properties. Returns the three paths.
std::array<std::string, 3> write_panoptic_meshes(const std::string& prefix, const io::Mesh& mesh);

}  // namespace p3d::geometry
