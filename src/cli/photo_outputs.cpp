// SPDX-License-Identifier: MIT
#include "cli/photo_outputs.h"

#include <algorithm>
#include <cmath>
#include <iostream>

#include "core/error.h"
#include "core/labels.h"
#include "io/image.h"

namespace p3d::cli {

using reconstruct::check_photo_part;

/// The photo as the model's data reader would give it: [H, W, 3] uint8 at the config's image
/// size (resized with antialiasing when the photo has another size).
torch::Tensor load_photo(const std::string& path, int64_t width, int64_t height, bool* resized, const char* command) {
  int orientation = 1;
  io::Image8 img = io::read_photo_rgb8(path, &orientation);
  check_photo_part(path, img.width, img.height, "photo");
  if (orientation != 1)
    std::cerr << command << ": " << path << ": turned upright by its EXIF orientation " << orientation << " ("
              << img.width << "x" << img.height << ")\n";
  torch::Tensor rgb = torch::from_blob(img.data.data(), {img.height, img.width, 3}, torch::kUInt8).clone();
  *resized = img.width != width || img.height != height;
  if (!*resized) return rgb;
  const double aspect = static_cast<double>(img.width) / img.height, expected = static_cast<double>(width) / height;
  if (std::abs(aspect / expected - 1) > 0.01) {
    // Stretching would distort every object; the centred part of the model's aspect keeps shapes.
    const int64_t cw = aspect > expected ? std::llround(img.height * expected) : img.width;
    const int64_t ch = aspect > expected ? img.height : std::llround(img.width / expected);
    std::cerr << command << ": warning: " << path << " is " << img.width << "x" << img.height
              << ", not of the model's aspect " << width << ":" << height << "; its centred " << cw << "x" << ch
              << " part is used\n";
    check_photo_part(path, static_cast<int>(cw), static_cast<int>(ch), "centred part of the model's aspect");
    rgb = rgb.narrow(0, (img.height - ch) / 2, ch).narrow(1, (img.width - cw) / 2, cw).contiguous();
  }
  return reconstruct::resize_photo(rgb, width, height);
}

/// Per pixel the detection of highest score whose mask covers it (probability >= 0.5), 1-based
/// in the detections' order (score-descending); 0 where none.
torch::Tensor instance_map(const torch::Tensor& masks, const torch::Tensor& scores) {
  const int64_t D = masks.size(0);
  torch::Tensor ids = torch::zeros({masks.size(1), masks.size(2)}, torch::kLong);
  const torch::Tensor order = std::get<1>(scores.sort(/*dim=*/0, /*descending=*/true));
  for (int64_t i = D; i-- > 0;) {  // lowest score first, so higher scores overwrite
    const int64_t d = order[i].item<int64_t>();
    ids.masked_fill_(masks[d] >= 0.5, d + 1);
  }
  return ids;
}

/// Grey preview scaled to the image's own depth range (near is bright); the metres are in depth.exr.
io::Image8 depth_preview(const torch::Tensor& depth) {
  const double near = depth.min().item<double>(), far = std::max(depth.max().item<double>(), near + 1e-6);
  const torch::Tensor v = ((far - depth) / (far - near)).clamp(0, 1).mul(255).round().to(torch::kUInt8).contiguous();
  io::Image8 img(static_cast<int>(depth.size(1)), static_cast<int>(depth.size(0)), 3);
  const uint8_t* p = v.data_ptr<uint8_t>();
  for (size_t i = 0; i < static_cast<size_t>(v.numel()); ++i)
    for (int c = 0; c < 3; ++c) img.data[3 * i + static_cast<size_t>(c)] = p[i];
  return img;
}

/// The photo with each instance tinted in its colour and its box outlined.
io::Image8 overlay(const torch::Tensor& rgb, const torch::Tensor& ids, const torch::Tensor& boxes) {
  const int H = static_cast<int>(rgb.size(0)), W = static_cast<int>(rgb.size(1));
  io::Image8 img(W, H, 3);
  std::copy(rgb.data_ptr<uint8_t>(), rgb.data_ptr<uint8_t>() + rgb.numel(), img.data.begin());
  const auto id = ids.accessor<int64_t, 2>();
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      if (id[y][x] > 0) {
        const auto c = instance_color(static_cast<int32_t>(id[y][x]));
        for (int k = 0; k < 3; ++k) img.at(y, x, k) = static_cast<uint8_t>((img.at(y, x, k) + c[static_cast<size_t>(k)]) / 2);
      }
  const auto b = boxes.accessor<float, 2>();
  for (int64_t d = 0; d < boxes.size(0); ++d) {
    const auto c = instance_color(static_cast<int32_t>(d + 1));
    const int x1 = std::clamp(static_cast<int>(std::floor(b[d][0])), 0, W - 1);
    const int y1 = std::clamp(static_cast<int>(std::floor(b[d][1])), 0, H - 1);
    const int x2 = std::clamp(static_cast<int>(std::ceil(b[d][2])) - 1, 0, W - 1);
    const int y2 = std::clamp(static_cast<int>(std::ceil(b[d][3])) - 1, 0, H - 1);
    const auto put = [&](int y, int x) {
      for (int k = 0; k < 3; ++k) img.at(y, x, k) = c[static_cast<size_t>(k)];
    };
    for (int x = x1; x <= x2; ++x) put(y1, x), put(y2, x);
    for (int y = y1; y <= y2; ++y) put(y, x1), put(y, x2);
  }
  return img;
}


}  // namespace p3d::cli
