// SPDX-License-Identifier: MIT
#pragma once

#include <string>

#include "eval/panoptic_quality.h"
#include "geometry/frustum_grid.h"

namespace p3d::eval {

/// The evaluable prediction of one image: `<pred_root>/<scene_id>/prediction_<image_id>.npz`
/// with keys (frustum-grid convention, no flips, shape = the grid dims)
///   distance  float32  unsigned distance in voxel units (or signed)
///   semantic  int32    class per voxel (0..12)
///   instance  int32    instance id per voxel (0 = none)
/// A thing segment's class is the majority thing label of its voxels; stuff segments come from
/// `semantic` alone (see extract_segments). The model's `reconstruct` writes it; other methods
/// can write the same file.
std::string prediction_path(const std::string& pred_root, const std::string& sample_name);

/// Writes `volume` (distance float32; semantic and instance uint8 or int32, all of one 3D shape)
/// atomically to `path` as float32 / int32 / int32 (deflate-compressed: mostly constant volumes
/// shrink ~100x). Parent directories are created.
void write_prediction(const std::string& path, const PanopticVolume& volume, bool compressed = true);

/// Reads a prediction file. `distance` may be stored as float16/32/64, `semantic`/`instance` as
/// any integer type; they are converted to float32 / int32. Throws InputError naming the file
/// and key at fault (missing key, wrong shape, NaN distance, id out of int32 range).
/// `dims`: the expected grid dims.
PanopticVolume read_prediction(const std::string& path, const std::array<int64_t, 3>& dims);

/// The mesh protocol: `<pred_root>/<scene_id>/prediction_<image_id>.ply`, a triangle mesh in
/// camera space (metres; x right, y down, z forward) with vertex properties `semantic` and
/// `instance` (int; the names io::write_ply writes; the reader also takes semantic_label/label and
/// instance_id/object_id). Voxelized on `grid` (geometry::voxelize_mesh: exact distance of every
/// voxel centre to the mesh, labels of the nearest vertex of the nearest triangle) with a band of
/// factor + 0.5 voxels, then brought to the evaluation grid `factor` times coarser by
/// downsample_volume, the rule the ground truth goes through (eval/resolution.h). Throws
/// InputError naming the file when it is no readable PLY or has no `semantic` property.
std::string mesh_prediction_path(const std::string& pred_root, const std::string& sample_name);
PanopticVolume read_mesh_prediction(const std::string& path, const geometry::FrustumGrid& grid, int factor = 1);

/// How `panoptic3d evaluate` reads predictions.
enum class PredictionFormat { kNpz, kPly };

/// The path of an image's prediction in `format`.
std::string prediction_path(const std::string& pred_root, const std::string& sample_name, PredictionFormat format);

/// The prediction of one image at the evaluation resolution: `grid` is the data grid (with the
/// image's intrinsics), `factor` the evaluation factor (evaluation_factor). npz: a volume of the
/// grid's dims is downsampled (downsample_volume), one of the evaluation grid's dims (grid dims /
/// factor) is taken as it is; ply: read_mesh_prediction.
PanopticVolume read_prediction_for_evaluation(const std::string& path, PredictionFormat format,
                                              const geometry::FrustumGrid& grid, int factor);

}  // namespace p3d::eval
