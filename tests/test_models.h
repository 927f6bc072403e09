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

/// tests/data/tiny_train3d.json: configs/cpu.json with model3d at grid_factor 4 (64^3 at 12 cm)
/// and widths of 4-8 channels, train3d with every level from iteration 2, a checkpoint every
/// iteration, lists of one sample.
inline nlohmann::json tiny_model_config() {
  return Config::load(std::string(P3D_SOURCE_DIR) + "/tests/data/tiny_train3d.json").json();
}

}  // namespace p3d::test
