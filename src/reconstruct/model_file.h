// SPDX-License-Identifier: MIT
// The panoptic model file: the 2D and 3D weights together with the config they were built from
// (one LibTorch archive: `model2d` and `model3d` sub-archives and `config_json`), what
// `panoptic3d reconstruct --model` reads and `train --stage 3d` checkpoints extend (optimizer,
// iteration).
#pragma once

#include <nlohmann/json.hpp>
#include <torch/serialize/archive.h>

#include <string>
#include <vector>

#include "model2d/model2d.h"
#include "model3d/model3d.h"

namespace p3d::reconstruct {

struct PanopticModel {
  model2d::Model2d model2d{nullptr};
  model3d::Model3d model3d{nullptr};
  nlohmann::json config;  ///< the whole config (model2d, model3d, data, grid, ...)
  /// Training iterations of the 3D stage behind these weights (0: unknown); `train --stage 3d
  /// --init` continues its schedule from here.
  int64_t trained_iterations = 0;
};

/// Writes both models, the config and trained_iterations into `archive` (floating-point weights as
/// `weights`: float32, float16, or float64 for the checkpoints of float64 training).
void write_panoptic_model(const PanopticModel& model, torch::serialize::OutputArchive& archive,
                          torch::Dtype weights = torch::kFloat);
/// Saves a model file atomically.
void save_panoptic_model(const PanopticModel& model, const std::string& path, torch::Dtype weights = torch::kHalf);
/// Builds both models from the stored config and reads their weights (float32 in memory).
/// Throws InputError naming `path` when it is no model file, a tensor is missing or of another
/// shape (e.g. a file of another config).
PanopticModel read_panoptic_model(torch::serialize::InputArchive& archive, const std::string& path);
PanopticModel load_panoptic_model(const std::string& path);

/// The settings of a trained model that only inference reads, changeable without retraining
/// (e.g. tuned on a validation list): model3d.prune_threshold, model3d.lift_score_threshold,
/// model3d.instance_class, model3d.inference_precision, model3d.thing_label_distance,
/// model2d.detection.score_threshold, model2d.detection.max_detections,
/// model2d.detection.detection_nms, model2d.detection.class_agnostic_nms.
const std::vector<std::string>& inference_setting_keys();

/// Applies `KEY=VALUE` settings (keys of inference_setting_keys(); VALUE as JSON, a bare word as a
/// string: `model3d.instance_class=majority`) to the model's config and its live modules, in
/// order. Throws InputError naming the setting for another key (a network or training setting
/// needs training), a missing '=', or a value the config refuses.
void apply_inference_settings(PanopticModel& model, const std::vector<std::string>& settings);

}  // namespace p3d::reconstruct
