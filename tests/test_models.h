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

/// The cpu config with a tiny 2D model (64x48 input, 32x24 depth, 8-channel ResNet, small
/// detection batches) and train2d at batch 1, a log row every iteration: 2D training steps in
/// well under a second.
inline nlohmann::json tiny_model2d_config() {
  nlohmann::json c = Config::load("cpu").json();
  c["model2d"] = {
      {"input_size", {64, 48}},
      {"depth_size", {32, 24}},
      {"theta_channels", 24},
      {"resnet_base_width", 8},
      {"depth_alpha", 0.5},
      {"decoder",
       {{"bottleneck", 16}, {"up_channels", {16, 8, 8, 8}}, {"mff_channels", 4}, {"up_kernel", 5},
        {"refine_kernel", 3}, {"refine_channels", 24}, {"mff_at_block_resolution", true}}},
      {"detection",
       {{"num_classes", 10}, {"feature_stride", 16}, {"anchor_sizes", {16, 32}}, {"anchor_ratios", {0.5, 1.0, 2.0}},
        {"rpn_iou", {0.7, 0.3}}, {"rpn_batch", 32}, {"rpn_positive_fraction", 0.5}, {"rpn_pre_nms_train", 40},
        {"rpn_post_nms_train", 20}, {"rpn_pre_nms_test", 40}, {"rpn_post_nms_test", 20}, {"rpn_nms", 0.7},
        {"roi_size", 8}, {"sampling_ratio", 2}, {"head_bottleneck", 8}, {"head_channels", 16}, {"head_blocks", 1},
        {"roi_positive_iou", 0.5}, {"roi_batch", 16}, {"roi_positive_fraction", 0.25}, {"box_weights", {10, 10, 5, 5}},
        {"mask_stage_stride", 2}, {"score_threshold", 0.0}, {"detection_nms", 0.5}, {"max_detections", 7}}},
      {"loss_weights",
       {{"depth", 1}, {"depth_gradient", 1}, {"depth_normal", 1}, {"rpn_objectness", 1}, {"rpn_box", 1},
        {"roi_class", 1}, {"roi_box", 1}, {"mask", 1}}}};
  c["train2d"]["batch_size"] = 1;
  c["train2d"]["checkpoint_every"] = 2;
  c["train2d"]["log_every"] = 1;
  c["train2d"]["validate_every"] = 3;
  c["train2d"]["validation_images"] = 1;
  return c;
}

}  // namespace p3d::test
