// SPDX-License-Identifier: MIT
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "geometry/camera.h"
#include "geometry/frustum_grid.h"
#include "io/image.h"

namespace p3d::synth {

using geometry::Vec3;

/// An axis-aligned box in world space (metres, y up) that belongs to one labelled part of a
/// scene. Objects are unions of such boxes (a table is a top and four legs).
struct LabelledBox {
  Vec3 lo{}, hi{};
  int32_t semantic = 0;
  uint32_t instance = 0;
  std::array<float, 3> albedo{0.5f, 0.5f, 0.5f};
  int pattern = 0;  // 0 plain, 1 wood grain, 2 checker (procedural texture)
};

/// A rectangular room (interior of [0, size]) with walls (10), floor (11) and ceiling (12),
/// furnished with labelled boxes. The analytic stand-in of the full furniture generator: exact
/// ray casting and exact distances, so that its views are ground truth to the last bit.
struct BoxScene {
  Vec3 room_size{4, 2.8, 5};
  std::array<float, 3> wall_albedo{0.8f, 0.78f, 0.72f};
  std::array<float, 3> floor_albedo{0.55f, 0.4f, 0.28f};
  std::array<float, 3> ceiling_albedo{0.92f, 0.92f, 0.9f};
  std::vector<LabelledBox> boxes;
  Vec3 light{2, 2.6, 2.5};
};

/// A furnished room with 3-6 objects drawn from `seed` (bed, tables with chairs, cabinet, sofa,
/// lamp, ...), objects placed without overlap.
BoxScene random_box_scene(uint32_t seed);

/// Camera-to-world transform (row-major 4x4) of a camera at `position` looking along yaw (radians,
/// 0 = +z) and pitch (radians, positive = down). Camera axes: x right, y down, z forward.
geometry::Mat4 look_transform(const Vec3& position, double yaw, double pitch);

/// One rendered view of a scene.
struct BoxView {
  io::Image8 rgb;                // H x W x 3
  io::ImageF depth;              // H x W z-depth, metres
  std::vector<uint32_t> segmap;  // H x W x 2 (semantic, instance)
};

/// Ray casts the scene at integer pixel positions (pixel (u, v) looks along
/// ((u - cx) / fx, (v - cy) / fy, 1)), with Lambert + ambient shading, hard shadows from the
/// scene's point light, procedural textures and gamma 2.2.
BoxView render_view(const BoxScene& scene, const geometry::Intrinsics& k, const geometry::Mat4& camera_to_world);

/// Ground-truth volumes of a view in the frustum-grid convention (not flipped), layout [Dx, Dy, Dz].
struct BoxVolumes {
  std::vector<float> distance;   // unsigned distance to the nearest surface, voxel units, <= truncation
  std::vector<int32_t> semantic; // label of the nearest surface where distance < 1, else 0
  std::vector<int32_t> instance;
  std::vector<int16_t> weighting;
  std::vector<uint8_t> frustum;  // frustum mask
};

/// Distances are exact point-box distances computed at voxel centres; voxels outside the frustum
/// keep the truncation value (the data is culled to the view frustum). Loss weights: 0 outside
/// the frustum, 8 on surface voxels (distance < 1), 4 within 3 voxels, 1 elsewhere.
BoxVolumes compute_volumes(const BoxScene& scene, const geometry::FrustumGrid& grid,
                           const geometry::Mat4& camera_to_world, double truncation);

/// Writes a dataset root with one scene folder in the preprocessed 3D-Front format (DESIGN.md):
/// rgb/depth/segmap/geometry/segmentation/weighting/campose per view, frustum_mask.npz and the
/// three file lists (all views in each). Returns the written sample names "scene/image".
std::vector<std::string> write_box_sample(const std::string& root, uint32_t seed, int num_views);

}  // namespace p3d::synth
