// SPDX-License-Identifier: MIT
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "data/dataset.h"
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
  std::vector<float> distance;   // distance to the nearest surface, voxel units, |.| <= truncation
  std::vector<int32_t> semantic; // label of the nearest surface where distance < 1, else 0
  std::vector<int32_t> instance;
  std::vector<int16_t> weighting;
  std::vector<uint8_t> frustum;  // frustum mask
};

/// Distances are exact point-box distances computed at voxel centres; voxels outside the frustum
/// keep the truncation value (the data is culled to the view frustum). Unsigned, or with
/// `signed_distance` negative where the voxel centre lies in solid matter (inside a box or
/// outside the room's interior), as Matterport's fused distances are. Loss weights: 0 outside
/// the frustum, 8 on surface voxels (|distance| < 1), 4 within 3 voxels, 1 elsewhere.
BoxVolumes compute_volumes(const BoxScene& scene, const geometry::FrustumGrid& grid,
                           const geometry::Mat4& camera_to_world, double truncation, bool signed_distance = false);

/// The camera of the box samples of a dataset kind, at 320x240: 3D-Front's fixed intrinsics, or
/// for Matterport those of a real Matterport3D view (fx 269.42, fy 252.70, cx 159.21, cy 125.21).
geometry::Intrinsics box_sample_intrinsics(data::DatasetKind kind);

/// Renders `scene` from `camera_to_world` with intrinsics `k` (320x240) and writes it as sample
/// `scene_id/image_id` of the dataset root `root` in the files, dtypes and orientation of `kind`
/// (file names from data::sample_paths, orientation from data::volumes_stored_flipped, grid: the
/// paper's 256^3 at 3 cm with k at 160x120, distances truncated at 12):
/// - 3D-Front: rgb PNG, depth EXR (`Z`), segmap uint32 (240, 320, 2), geometry float32 unsigned,
///   segmentation int32 (2, D^3), weighting int16, campose npz (camera2world, intrinsic).
/// - Matterport (image_id `<uuid>_<a>_<r>`): JPEG colour, 16-bit depth PNG (round(depth x
///   depth_png_scale), 0 where no surface was hit or beyond 16 bits), segmap uint32 (240, 320, 3)
///   (semantic, instance and a third map as the real data has one: 16 on things, 3 on stuff, 0
///   where nothing was hit), geometry float32 signed with a bool `mask` (true outside the frustum),
///   segmentation int32 (2, D^3), weighting int16, `<uuid>_intrinsics_<a>.npy` float64 4x4.
/// The root's frustum_mask.npz and file lists are the caller's (write_box_sample).
/// Returns the ground-truth volumes in the grid convention.
BoxVolumes write_box_view(const std::string& root, const std::string& scene_id, const std::string& image_id,
                          const BoxScene& scene, const geometry::Intrinsics& k, const geometry::Mat4& camera_to_world,
                          data::DatasetKind kind, double depth_png_scale = 4000.0);

/// Writes a dataset root with one scene folder (`boxroom-<seed>`) of a random box room in the
/// preprocessed format of `kind` (write_box_view per view) and the three file lists (all views in
/// each); 3D-Front also gets the root's frustum_mask.npz. Image ids: 3D-Front "0001", "0002", ...;
/// Matterport "<uuid>_1_<r>" with a 32-hex-digit uuid drawn from (seed, view) and r = view % 6.
/// Returns the written sample names "scene/image".
std::vector<std::string> write_box_sample(const std::string& root, uint32_t seed, int num_views,
                                          data::DatasetKind kind = data::DatasetKind::kFront3d);

}  // namespace p3d::synth
