// SPDX-License-Identifier: MIT
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "data/dataset.h"

namespace p3d::data {

/// Summary of one sample as `panoptic3d inspect` reports it, and its PLY files.
/// JSON keys: image_width, image_height, depth_min, depth_max (metres, over the valid pixels of
/// the full-resolution depth map), num_instances_2d, instances_2d [{id, semantic, pixels}] (stored
/// ids, after the things-only / min-pixels / max-instances filter), frustum_voxels,
/// surface_voxels (|distance| < 1 in the grid convention), surface_semantic_counts {"class": count},
/// backprojection_hit_rate and backprojection_label_agreement (check_backprojection on the 160x120
/// depth and the nearest-resized 2D semantic map; the agreement is null when no pixel finds a
/// label), backprojected_pixels, backprojection_labelled_pixels, plus name, dataset,
/// grid {min_corner, dims, pad}.
/// Writes into `out_dir`: gt_semantic.ply and gt_instance.ply (surface voxel centres in camera
/// space, metres, coloured by class / instance, with semantic and instance properties) and
/// depth_points.ply (back-projected 160x120 depth, coloured by the image), input.png (the RGB) and
/// camera.json (its intrinsics: fx, fy, cx, cy, width, height), for the viewer. Returns the JSON.
/// How well a depth map agrees with the 3D volumes of its image: the check that shows a wrong
/// volume orientation (or grid rule) on any dataset at once. Every valid pixel (depth > 0) of
/// `depth` is back-projected into `grid` (geometry::backproject_depth; the depth map's size is that
/// of grid.options().intrinsics) and counted in
/// - hits: its voxel lies in the grid and has |distance| < 1;
/// - labelled: one of the voxels (x, y, z + o), o = 0, +1, -1, +2, -2 in that order, lies in the grid
///   and has a non-zero 3D semantic label; the first such label is the pixel's 3D label;
/// - agreeing: labelled, and its 2D semantic label equals its 3D label.
/// depth: [h, w] float32 metres (0 = invalid); semantic2d: [h, w] int64 (the segmap's semantic
/// channel nearest-resized to the depth size); distance: [Dx, Dy, Dz] float32 voxel units;
/// semantic3d: [Dx, Dy, Dz] uint8.
struct BackprojectionCheck {
  int64_t pixels = 0, hits = 0, labelled = 0, agreeing = 0;
  /// hits / pixels (0 without pixels).
  double hit_rate() const { return pixels ? static_cast<double>(hits) / pixels : 0.0; }
  /// agreeing / labelled (NaN without labelled pixels).
  double label_agreement() const;
};
BackprojectionCheck check_backprojection(const geometry::FrustumGrid& grid, const torch::Tensor& depth,
                                         const torch::Tensor& semantic2d, const torch::Tensor& distance,
                                         const torch::Tensor& semantic3d);

nlohmann::json inspect_sample(const Dataset& dataset, size_t index, const std::string& out_dir);

}  // namespace p3d::data
