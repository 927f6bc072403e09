// SPDX-License-Identifier: MIT
// Photos in and 2D pictures out, shared by predict-2d and reconstruct (the photo preparation of
// the whole method is reconstruct/photo.h).
#pragma once

#include <torch/types.h>

#include <string>

#include "io/image.h"
#include "reconstruct/photo.h"

namespace p3d::cli {

/// The photo as the 2D stage takes it: [H, W, 3] uint8 at width x height (reconstruct::resize_photo
/// when the photo has another size; of another aspect, its centred part of the model's aspect, with
/// a warning naming `command`). Throws InputError naming the file when it cannot be read.
torch::Tensor load_photo(const std::string& path, int64_t width, int64_t height, bool* resized, const char* command);

/// Per pixel the detection of highest score whose mask covers it (probability >= 0.5), 1-based in
/// the detections' order; 0 where none. masks [D, H, W], scores [D] -> [H, W] int64.
torch::Tensor instance_map(const torch::Tensor& masks, const torch::Tensor& scores);

/// Grey preview of a depth map [h, w] scaled to its own range (near is bright).
io::Image8 depth_preview(const torch::Tensor& depth);

/// The photo [H, W, 3] uint8 with each instance of `ids` tinted in its colour and its box outlined.
io::Image8 overlay(const torch::Tensor& rgb, const torch::Tensor& ids, const torch::Tensor& boxes);

}  // namespace p3d::cli
