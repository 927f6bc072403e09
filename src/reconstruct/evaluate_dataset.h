// SPDX-License-Identifier: MIT
// The panoptic model scored on a dataset list at the model grid's resolution (ground truth by
// the block rule of eval/resolution.h), for the trainer's validation and the paper's tables.
#pragma once

#include <nlohmann/json.hpp>

#include <cstdint>
#include <string>
#include <vector>

#include "data/dataset.h"
#include "eval/panoptic_quality.h"
#include "reconstruct/reconstruct.h"

namespace p3d::reconstruct {

/// One row of the paper's tables: how the prediction is made.
struct EvaluationMethod {
  Method method = Method::kModel3d;
  bool ground_truth_depth = false;  ///< lift the sample's depth instead of the predicted one
  bool ground_truth_instances = false;  ///< lift the sample's 2D instance masks instead of the detections
};

/// How many data voxels per axis one evaluation voxel spans for a model of `config` on data of
/// `kind`: the model grid's (model3d.grid_factor), or the paper's resolution of the data when that
/// is coarser (6 cm for Matterport: factor 2 on its 3 cm volumes).
int evaluation_grid_factor(const Config& config, data::DatasetKind kind);

/// The dataset options evaluation needs (image, depth, intrinsics, 3D ground truth, every object
/// kept) on top of `base` (grid and dataset kind).
data::DatasetOptions evaluation_dataset_options(data::DatasetOptions base);

/// The sample's 2D instances (fields kAll2d) as GivenInstances: boxes (x_min, y_min, x_max + 1,
/// y_max + 1), classes, masks, in the sample's instance order.
GivenInstances ground_truth_instances(const data::Sample& sample);

/// Reconstructs one sample (no mesh) as `method` says: lifting its own depth and/or 2D instances
/// in place of the predicted ones (fields kDepth / kAll2d loaded), with `seed`.
Reconstruction run_on_sample(Reconstructor& reconstructor, const data::Sample& sample, const EvaluationMethod& method,
                             uint64_t seed);

/// Reconstructs the samples `picks` of `dataset` (loaded with evaluation_dataset_options; a
/// sample that fails to load is skipped and named in the log) and accumulates PRQ with the rules
/// of the dataset's kind (3D-Front: ceiling ignored) at evaluation_grid_factor (the model grid,
/// or for a model finer than the paper's 6 cm on Matterport its prediction brought down to it by
/// eval::downsample_volume, as `evaluate` does with files). Sample i is lifted with seed i. `progress`: a progress bar's label ("" = none).
eval::PanopticAccumulator evaluate_on_dataset(Reconstructor& reconstructor, const data::Dataset& dataset,
                                              const std::vector<size_t>& picks, const EvaluationMethod& method,
                                              const std::string& progress = "");

/// PRQ / RSQ / RRQ (all, things, stuff; percent; eval::summary_json), num_images, and the
/// class-agnostic geometry_precision / geometry_recall / geometry_f1 and geometry_observed_f1 /
/// geometry_occluded_f1 (percent; eval::GeometryCounts, split by the ground-truth depth).
nlohmann::json summary_json(const eval::PanopticAccumulator& acc);

}  // namespace p3d::reconstruct
