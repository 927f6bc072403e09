// SPDX-License-Identifier: MIT
// Photos in and 2D pictures out, shared by predict-2d and reconstruct.
#pragma once

#include <torch/types.h>

#include <string>

#include "geometry/camera.h"
#include "io/image.h"

namespace p3d::cli {

/// The photo as the model's data reader would give it: [H, W, 3] uint8 at width x height (resized
/// with antialiasing when the photo has another size; of another aspect, its centred part of the
/// model's aspect, with a warning naming `command`). Throws InputError naming the file when it
/// cannot be read.
torch::Tensor load_photo(const std::string& path, int64_t width, int64_t height, bool* resized, const char* command);

/// A photo [H, W, 3] uint8 resized to width x height as load_photo does.
torch::Tensor resize_photo(const torch::Tensor& rgb, int64_t width, int64_t height);

/// The part of a photo the model sees: a rectangle of the photo's pixels.
struct PhotoCrop {
  int x0 = 0, y0 = 0, width = 0, height = 0;
  bool cropped = false;  ///< false: the whole photo
};

/// The largest rectangle of a photo (camera `k`, at the photo's size) around its principal point
/// that has the model input's aspect (width x height) and, scaled to it, a field of view no wider
/// than `model_camera` (the camera the model was trained with, at width x height): a wider view
/// would leave the model grid's frustum. The whole photo when it already fits.
PhotoCrop crop_to_model_view(const geometry::Intrinsics& k, int width, int height,
                             const geometry::Intrinsics& model_camera);

/// Fewest pixels per side of the part of a photo the model sees: a smaller part, upsampled to the
/// model's input, holds nothing to reconstruct (and a 0-pixel side nothing at all).
constexpr int kMinPhotoSide = 8;

/// Throws InputError naming `path` when the part of the photo used (width x height pixels) is
/// smaller than kMinPhotoSide on a side; `what` names the part ("photo", "part in the model's view").
void check_photo_part(const std::string& path, int width, int height, const char* what);

/// Per pixel the detection of highest score whose mask covers it (probability >= 0.5), 1-based in
/// the detections' order; 0 where none. masks [D, H, W], scores [D] -> [H, W] int64.
torch::Tensor instance_map(const torch::Tensor& masks, const torch::Tensor& scores);

/// Grey preview of a depth map [h, w] scaled to its own range (near is bright).
io::Image8 depth_preview(const torch::Tensor& depth);

/// The photo [H, W, 3] uint8 with each instance of `ids` tinted in its colour and its box outlined.
io::Image8 overlay(const torch::Tensor& rgb, const torch::Tensor& ids, const torch::Tensor& boxes);

}  // namespace p3d::cli
