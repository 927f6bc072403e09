// SPDX-License-Identifier: MIT
#include "reconstruct/photo.h"

#include <torch/nn/functional/upsampling.h>

#include <algorithm>
#include <cmath>

#include "core/error.h"
#include "core/labels.h"
#include "core/log.h"
#include "data/dataset.h"
#include "data/tensor_convert.h"
#include "sparse/ops.h"

namespace p3d::reconstruct {

namespace F = torch::nn::functional;

torch::Tensor resize_photo(const torch::Tensor& rgb, int64_t width, int64_t height) {
  const torch::Tensor f = rgb.permute({2, 0, 1}).unsqueeze(0).to(torch::kFloat);
  const torch::Tensor r = F::interpolate(f, F::InterpolateFuncOptions()
                                                .size(std::vector<int64_t>{height, width})
                                                .mode(torch::kBilinear)
                                                .align_corners(false)
                                                .antialias(true));
  return r.squeeze(0).permute({1, 2, 0}).round().clamp(0, 255).to(torch::kUInt8).contiguous();
}

void check_photo_part(const std::string& name, int width, int height, const char* what) {
  P3D_CHECK_INPUT(width >= kMinPhotoSide && height >= kMinPhotoSide, name, ": the ", what, " is ", width, "x", height,
                  " pixels, too small for the model (at least ", kMinPhotoSide, " per side)");
}

PhotoCrop crop_to_model_view(const geometry::Intrinsics& k, int width, int height, const geometry::Intrinsics& model) {
  // Scaled to width x height, a crop of Wc photo pixels has fx * width / Wc, which must not fall
  // below the model camera's fx (likewise for y); the crop keeps the model's aspect.
  const double aspect = static_cast<double>(width) / height;
  double wc = std::min({static_cast<double>(k.width), static_cast<double>(k.height) * aspect,
                        k.fx * width / model.fx, k.fy * height / model.fy * aspect});
  PhotoCrop c;
  c.width = std::min(k.width, static_cast<int>(std::floor(wc + 1e-6)));
  c.height = std::min(k.height, static_cast<int>(std::floor(wc / aspect + 1e-6)));
  c.cropped = c.width < k.width || c.height < k.height;
  if (!c.cropped) return {0, 0, k.width, k.height, false};
  // Centred on the principal point, inside the photo.
  c.x0 = std::clamp(static_cast<int>(std::lround(k.cx - (c.width - 1) / 2.0)), 0, k.width - c.width);
  c.y0 = std::clamp(static_cast<int>(std::lround(k.cy - (c.height - 1) / 2.0)), 0, k.height - c.height);
  return c;
}

PreparedPhoto prepare_photo(const io::Image8& img, const std::optional<geometry::Intrinsics>& intrinsics,
                            const Config& config, const std::string& name) {
  check_photo_part(name, img.width, img.height, "photo");
  P3D_CHECK_INPUT(img.channels == 3, name, ": ", img.channels, " channels, expected an RGB photo (3)");
  const data::DatasetOptions data = data::DatasetOptions::from_config(config, data::DatasetKind::kFront3d);
  // The part of the photo with the model's aspect and at most its field of view.
  const geometry::Intrinsics model_camera = geometry::Intrinsics::front3d().rescaled(data.image_width, data.image_height);
  geometry::Intrinsics g;
  if (intrinsics) {
    g = *intrinsics;
  } else {  // the model's camera: its vertical field of view, square pixels, centred
    const double f = model_camera.fy * img.height / model_camera.height;
    g = {f, f, (img.width - 1) / 2.0, (img.height - 1) / 2.0, 0, 0};
  }
  g.width = img.width;
  g.height = img.height;
  PreparedPhoto p;
  p.crop = crop_to_model_view(g, data.image_width, data.image_height, model_camera);
  if (p.crop.cropped) check_photo_part(name, p.crop.width, p.crop.height, "part in the model's view");
  p.rgb = torch::from_blob(const_cast<uint8_t*>(img.data.data()), {img.height, img.width, 3}, torch::kUInt8)
              .narrow(0, p.crop.y0, p.crop.height)
              .narrow(1, p.crop.x0, p.crop.width)
              .contiguous();  // a copy: the result does not point into `img`
  if (p.crop.cropped) {
    g.cx -= p.crop.x0;
    g.cy -= p.crop.y0;
    g.width = p.crop.width;
    g.height = p.crop.height;
    log_info("reconstruct: " + name + ": " + std::to_string(img.width) + "x" + std::to_string(img.height) +
             " cropped to " + std::to_string(p.crop.width) + "x" + std::to_string(p.crop.height) + " at (" +
             std::to_string(p.crop.x0) + ", " + std::to_string(p.crop.y0) +
             "): the model's aspect and at most its field of view");
  }
  p.resized = p.rgb.size(0) != data.image_height || p.rgb.size(1) != data.image_width;
  if (p.resized) p.rgb = resize_photo(p.rgb, data.image_width, data.image_height);
  p.intrinsics = g.rescaled(data.image_width, data.image_height);
  return p;
}

std::vector<Object3d> objects_of(const Reconstruction& r, const geometry::FrustumGrid& grid) {
  const auto& det = r.prediction2d.detections;
  const int64_t D = det.scores.defined() ? det.scores.size(0) : 0;
  const torch::Tensor inst = r.panoptic.volume.instance;
  std::vector<Object3d> objects;
  for (const auto& [id, cls] : r.panoptic.instance_classes) {
    Object3d o;
    o.id = id;
    o.semantic_class = cls;
    o.name = class_name(cls);
    o.voxels = r.panoptic.instance_voxels.at(id);
    for (int64_t d = 0; d < D; ++d)
      if (r.channels[static_cast<size_t>(d)] == id) {
        o.detection = d;
        o.score = det.scores[d].item<double>();
        o.detected_class = det.labels[d].item<int64_t>();
      }
    const torch::Tensor vox = inst.eq(id).nonzero().to(torch::kDouble);
    if (vox.size(0) > 0) {
      const torch::Tensor lo = std::get<0>(vox.min(0)) - 0.5, hi = std::get<0>(vox.max(0)) + 0.5;
      const auto a = grid.grid_to_camera({lo[0].item<double>(), lo[1].item<double>(), lo[2].item<double>()});
      const auto b = grid.grid_to_camera({hi[0].item<double>(), hi[1].item<double>(), hi[2].item<double>()});
      o.has_box = true;
      o.box_min = {a[0], a[1], a[2]};
      o.box_max = {b[0], b[1], b[2]};
    }
    objects.push_back(std::move(o));
  }
  return objects;
}

namespace {

/// The model's inference precision, overridden by `precision` when given, as it will run here.
std::string apply_precision(PanopticModel& m, const std::string& precision) {
  if (!precision.empty()) m.model3d->options.bf16_inference = model3d::parse_inference_precision(precision, "precision");
  const bool bf16 = m.model3d->options.bf16_inference && sparse::bf16_inference_available();
  if (m.model3d->options.bf16_inference)
    log_info(bf16 ? "reconstruct: 3D convolutions with bfloat16 products (AVX512_BF16), float accumulation"
                  : "reconstruct: bfloat16 asked for, but this CPU has no AVX512_BF16: float32");
  return bf16 ? "bfloat16" : "float32";
}

}  // namespace

PhotoReconstructor::PhotoReconstructor(PanopticModel model, const std::string& precision, const std::string& source)
    : precision_(apply_precision(model, precision)),
      reconstructor_(model.model2d, model.model3d, Config::from_json(model.config, source + ":config_json")) {}

PhotoReconstructor PhotoReconstructor::from_file(const std::string& model_path, const std::string& precision) {
  return PhotoReconstructor(load_panoptic_model(model_path), precision, model_path);
}

PhotoReconstructor::Result PhotoReconstructor::run(const io::Image8& photo,
                                                   const std::optional<geometry::Intrinsics>& intrinsics,
                                                   const std::string& name) {
  PreparedPhoto p = prepare_photo(photo, intrinsics, config(), name);
  Reconstruction r = reconstructor_.run(data::normalize_rgb(p.rgb), p.intrinsics);
  const torch::Tensor& depth = r.prediction2d.depth;
  geometry::FrustumGrid grid =
      model_grid(config(), p.intrinsics.rescaled(static_cast<int>(depth.size(1)), static_cast<int>(depth.size(0))));
  std::vector<Object3d> objects = objects_of(r, grid);
  return Result{std::move(p), std::move(r), std::move(grid), std::move(objects)};
}

}  // namespace p3d::reconstruct
