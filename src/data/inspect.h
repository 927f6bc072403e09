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
/// surface_voxels (distance < 1 after the flips), surface_semantic_counts {"class": count},
/// backprojection_hit_rate (valid 160x120 depth pixels whose back-projected voxel has distance < 1),
/// plus name, dataset, grid {min_corner, dims, pad}.
/// Writes into `out_dir`: gt_semantic.ply and gt_instance.ply (surface voxel centres in camera
/// space, metres, coloured by class / instance, with semantic and instance properties) and
/// depth_points.ply (back-projected 160x120 depth, coloured by the image), input.png (the RGB) and
/// camera.json (its intrinsics: fx, fy, cx, cy, width, height), for the viewer. Returns the JSON.
nlohmann::json inspect_sample(const Dataset& dataset, size_t index, const std::string& out_dir);

}  // namespace p3d::data
