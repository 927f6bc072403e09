// SPDX-License-Identifier: MIT
#include "reconstruct/model_file.h"

#include <algorithm>

#include "core/atomic_file.h"
#include "core/config.h"
#include "core/error.h"
#include "core/module_state.h"

namespace p3d::reconstruct {

void write_panoptic_model(const PanopticModel& model, torch::serialize::OutputArchive& archive, torch::Dtype weights) {
  TORCH_CHECK(weights == torch::kFloat || weights == torch::kHalf || weights == torch::kDouble,
              "model file: weights are stored as float32, float16 or (float64 training checkpoints) float64");
  torch::serialize::OutputArchive m2(archive.compilation_unit()), m3(archive.compilation_unit());
  write_module_state(*model.model2d, m2, weights);
  write_module_state(*model.model3d, m3, weights);
  archive.write("model2d", m2);
  archive.write("model3d", m3);
  archive.write("config_json", c10::IValue(model.config.dump()));
  archive.write("trained_iterations", torch::tensor(model.trained_iterations, torch::kLong));
}

void save_panoptic_model(const PanopticModel& model, const std::string& path, torch::Dtype weights) {
  torch::serialize::OutputArchive archive;
  write_panoptic_model(model, archive, weights);
  write_file_atomic(path, [&](std::ostream& out) { archive.save_to(out); });
}

PanopticModel read_panoptic_model(torch::serialize::InputArchive& archive, const std::string& path) {
  PanopticModel m;
  m.config = model2d::read_model_config(archive, path);
  const Config config = Config::from_json(m.config, path + ":config_json");
  // A 2D model file's config may hold the model3d section of the config it was trained with
  // (export-2d keeps the run's config): the weights decide.
  torch::serialize::InputArchive a2, a3;
  P3D_CHECK_INPUT(config.has("model3d") && archive.try_read("model3d", a3), path,
                  ": no model3d section (a 2D model file, not a panoptic model)");
  P3D_CHECK_INPUT(archive.try_read("model2d", a2), path, ": no model2d weights (not a panoptic model file)");
  {
    const SkipParameterInit from_file;  // every tensor is read below
    m.model2d = model2d::Model2d(model2d::Model2dOptions::from_config(config));
    m.model3d = model3d::Model3d(model3d::Model3dOptions::from_config(config));
  }
  read_module_state(*m.model2d, a2, path, "model2d.");
  read_module_state(*m.model3d, a3, path, "model3d.");
  // Files written before the count was stored hold none; a training checkpoint also has `iteration`.
  torch::Tensor n;
  if (archive.try_read("trained_iterations", n) || archive.try_read("iteration", n)) {
    P3D_CHECK_INPUT(n.numel() == 1, path, ": trained_iterations is not one number");
    m.trained_iterations = n.item<int64_t>();
  }
  return m;
}

PanopticModel load_panoptic_model(const std::string& path) {
  torch::serialize::InputArchive archive = open_archive(path);
  return read_panoptic_model(archive, path);
}

const std::vector<std::string>& inference_setting_keys() {
  static const std::vector<std::string> keys{"model3d.prune_threshold",         "model3d.lift_score_threshold",
                                             "model3d.instance_class",          "model3d.inference_precision",
                                             "model2d.detection.score_threshold", "model2d.detection.max_detections",
                                             "model2d.detection.detection_nms",   "model2d.detection.class_agnostic_nms",
                                             "model3d.thing_label_distance"};
  return keys;
}

void apply_inference_settings(PanopticModel& model, const std::vector<std::string>& settings) {
  for (const std::string& setting : settings) {
    const size_t eq = setting.find('=');
    P3D_CHECK_INPUT(eq != std::string::npos && eq > 0, "setting '", setting, "': expected KEY=VALUE");
    const std::string key = setting.substr(0, eq), text = setting.substr(eq + 1);
    const auto& keys = inference_setting_keys();
    if (std::find(keys.begin(), keys.end(), key) == keys.end()) {
      std::string known;
      for (const std::string& k : keys) known += (known.empty() ? "" : ", ") + k;
      throw InputError(str_cat("setting '", setting, "': ", key,
                               " is not an inference setting (changing the network or its training needs a new "
                               "model); these are: ",
                               known));
    }
    nlohmann::json value = nlohmann::json::parse(text, nullptr, /*allow_exceptions=*/false);
    if (value.is_discarded()) value = text;  // a bare word: a string
    std::string pointer = "/" + key;
    std::replace(pointer.begin(), pointer.end(), '.', '/');
    nlohmann::json changed = model.config;
    changed[nlohmann::json::json_pointer(pointer)] = value;
    // The config's own checks (types, allowed values) by building the options from it.
    const Config config = Config::from_json(changed, "setting '" + setting + "'");
    const model3d::Model3dOptions o3 = model3d::Model3dOptions::from_config(config);
    const model2d::Model2dOptions o2 = model2d::Model2dOptions::from_config(config);
    const auto in_unit = [&](double v) {
      P3D_CHECK_INPUT(v >= 0 && v <= 1, "setting '", setting, "': a threshold in [0, 1]");
    };
    in_unit(o3.prune_threshold);
    in_unit(o3.lift_score_threshold);
    in_unit(o2.detection.score_threshold);
    in_unit(o2.detection.detection_nms);
    P3D_CHECK_INPUT(o2.detection.max_detections >= 1, "setting '", setting, "': at least one detection");
    model.config = std::move(changed);
    model.model3d->options.set_inference_settings(o3);
    auto& live2 = model.model2d->detection->options;
    live2.score_threshold = o2.detection.score_threshold;
    live2.max_detections = o2.detection.max_detections;
    live2.detection_nms = o2.detection.detection_nms;
    live2.class_agnostic_nms = o2.detection.class_agnostic_nms;
  }
}

}  // namespace p3d::reconstruct
