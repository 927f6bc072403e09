// SPDX-License-Identifier: MIT
// Small panoptic models for tests: the cpu config with a 64^3 model grid and narrow widths, so
// that training steps and reconstructions take seconds.
#pragma once

#include <nlohmann/json.hpp>

#include <string>

#include "core/config.h"

namespace p3d::test {

/// The shipped 2D model (the 3D stage's tests lift its predictions).
inline const std::string kShippedModel2d = std::string(P3D_SOURCE_DIR) + "/models/model2d_cpu.pt";

/// configs/cpu.json with model3d at grid_factor 4 (64^3 at 12 cm) and widths of 4-8 channels,
/// train3d with every level from iteration 2, a checkpoint every iteration, lists of one sample.
inline nlohmann::json tiny_model_config() {
  nlohmann::json j = Config::load("cpu").json();
  auto& m = j["model3d"];
  m["grid_factor"] = 4;
  m["widths"] = {{"input_encoder", 4}, {"encoder", {6, 8}}, {"dense", {8, 8}}, {"decoder", {8, 6}}};
  auto& t = j["train3d"];
  t["level_start"] = {0, 1, 2};
  t["checkpoint_every"] = 1;
  t["log_every"] = 1;
  t["validate_every"] = 1000;
  t["validation_images"] = 1;
  t["train_list"] = "train_list_3d.txt";
  t["val_list"] = "train_list_3d.txt";
  return j;
}

}  // namespace p3d::test
