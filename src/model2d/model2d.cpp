// SPDX-License-Identifier: MIT
#include "model2d/model2d.h"

#include <torch/nn/functional/conv.h>
#include <torch/nn/functional/padding.h>
#include <torch/nn/functional/upsampling.h>
#include <torch/serialize/archive.h>

#include <cmath>
#include <filesystem>
#include <optional>

#include "core/atomic_file.h"
#include "core/error.h"
#include "core/module_state.h"
#include "model2d/autocast.h"

namespace p3d::model2d {

namespace F = torch::nn::functional;

Model2dOptions Model2dOptions::from_config(const Config& c) {
  Model2dOptions o;
  const auto in = c.get_int_list("model2d.input_size", 2), ds = c.get_int_list("model2d.depth_size", 2);
  o.input_width = in[0];
  o.input_height = in[1];
  o.depth_width = ds[0];
  o.depth_height = ds[1];
  o.theta_channels = c.get_int("model2d.theta_channels");
  o.depth_alpha = c.get_double("model2d.depth_alpha");
  o.depth_relative_error = c.has("model2d.depth_relative_error") && c.get_bool("model2d.depth_relative_error");
  o.resnet.base_width(c.get_int("model2d.resnet_base_width"));
  o.decoder_bottleneck = c.get_int("model2d.decoder.bottleneck");
  o.decoder_up_channels = c.get_int_list("model2d.decoder.up_channels", 4);
  o.mff_channels = c.get_int("model2d.decoder.mff_channels");
  o.up_kernel = c.get_int("model2d.decoder.up_kernel");
  o.refine_kernel = c.get_int("model2d.decoder.refine_kernel");
  o.refine_channels = c.get_int("model2d.decoder.refine_channels");
  o.mff_at_block_resolution = c.get_bool("model2d.decoder.mff_at_block_resolution");
  for (const auto& [key, k] : {std::pair<const char*, int64_t>{"up_kernel", o.up_kernel}, {"refine_kernel", o.refine_kernel}})
    P3D_CHECK_INPUT(k > 0 && k % 2 == 1, c.source(), ": model2d.decoder.", key, " must be odd and positive, got ", k);
  P3D_CHECK_INPUT(o.refine_channels > 0, c.source(), ": model2d.decoder.refine_channels must be positive, got ",
                  o.refine_channels);
  const int64_t theta = o.decoder_up_channels.back() + 4 * o.mff_channels;
  P3D_CHECK_INPUT(theta == o.theta_channels, c.source(), ": model2d.theta_channels = ", o.theta_channels,
                  " but the decoder gives up_channels[3] + 4 * mff_channels = ", theta);
  P3D_CHECK_INPUT(o.input_width > 0 && o.input_height > 0 && o.depth_width > 0 && o.depth_height > 0, c.source(),
                  ": model2d.input_size / depth_size must be positive");
  auto& d = o.detection;
  const std::string p = "model2d.detection.";
  d.in_channels = 4 * o.resnet.base_width();
  d.num_classes = c.get_int(p + "num_classes");
  d.feature_stride = c.get_double(p + "feature_stride");
  d.anchor_sizes = c.get_double_list(p + "anchor_sizes");
  d.anchor_ratios = c.get_double_list(p + "anchor_ratios");
  const auto rpn_iou = c.get_double_list(p + "rpn_iou", 2);
  d.rpn_positive_iou = rpn_iou[0];
  d.rpn_negative_iou = rpn_iou[1];
  d.rpn_batch = c.get_int(p + "rpn_batch");
  d.rpn_positive_fraction = c.get_double(p + "rpn_positive_fraction");
  d.rpn_pre_nms_train = c.get_int(p + "rpn_pre_nms_train");
  d.rpn_post_nms_train = c.get_int(p + "rpn_post_nms_train");
  d.rpn_pre_nms_test = c.get_int(p + "rpn_pre_nms_test");
  d.rpn_post_nms_test = c.get_int(p + "rpn_post_nms_test");
  d.rpn_nms = c.get_double(p + "rpn_nms");
  d.roi_size = c.get_int(p + "roi_size");
  d.sampling_ratio = c.get_int(p + "sampling_ratio");
  d.head_bottleneck = c.get_int(p + "head_bottleneck");
  d.head_channels = c.get_int(p + "head_channels");
  d.head_blocks = c.get_int(p + "head_blocks");
  d.roi_positive_iou = c.get_double(p + "roi_positive_iou");
  d.roi_batch = c.get_int(p + "roi_batch");
  d.roi_positive_fraction = c.get_double(p + "roi_positive_fraction");
  const auto bw = c.get_double_list(p + "box_weights", 4);
  d.box_weights = {bw[0], bw[1], bw[2], bw[3]};
  d.mask_stage_stride = c.get_int(p + "mask_stage_stride");
  P3D_CHECK_INPUT(d.mask_stage_stride == 1 || d.mask_stage_stride == 2, c.source(), ": ", p,
                  "mask_stage_stride must be 1 or 2, got ", d.mask_stage_stride);
  P3D_CHECK_INPUT(d.num_classes >= 2 && !d.anchor_sizes.empty() && !d.anchor_ratios.empty(), c.source(), ": ", p,
                  "needs num_classes >= 2 and anchors");
  if (c.has(p + "mask_fine_layers")) o.mask_fine_layers = c.get_int_list(p + "mask_fine_layers");
  for (size_t i = 0; i < o.mask_fine_layers.size(); ++i)
    P3D_CHECK_INPUT((o.mask_fine_layers[i] == 1 || o.mask_fine_layers[i] == 2) &&
                        (i == 0 || o.mask_fine_layers[i] > o.mask_fine_layers[i - 1]),
                    c.source(), ": ", p, "mask_fine_layers must be increasing encoder layers among 1 and 2");
  d.score_threshold = c.get_double(p + "score_threshold");
  d.detection_nms = c.get_double(p + "detection_nms");
  // Optional: model files written before it have per-class NMS.
  d.class_agnostic_nms = c.has(p + "class_agnostic_nms") && c.get_bool(p + "class_agnostic_nms");
  d.max_detections = c.get_int(p + "max_detections");
  const std::string w = "model2d.loss_weights.";
  auto& lw = o.weights;
  lw.depth = c.get_double(w + "depth");
  lw.depth_gradient = c.get_double(w + "depth_gradient");
  lw.depth_normal = c.get_double(w + "depth_normal");
  lw.rpn_objectness = c.get_double(w + "rpn_objectness");
  lw.rpn_box = c.get_double(w + "rpn_box");
  lw.roi_class = c.get_double(w + "roi_class");
  lw.roi_box = c.get_double(w + "roi_box");
  lw.mask = c.get_double(w + "mask");
  return o;
}

// ---- depth losses ----

namespace {

torch::Tensor masked_mean(const torch::Tensor& values, const torch::Tensor& mask) {
  const torch::Tensor m = mask.to(values.scalar_type());
  return (values * m).sum() / m.sum().clamp_min(1);
}

torch::Tensor gradient_valid(const torch::Tensor& gt) {
  // A pixel's Sobel response is trustworthy when its whole 3x3 neighbourhood has GT depth.
  const torch::Tensor invalid = (gt <= 0).to(torch::kFloat).unsqueeze(1);
  const torch::Tensor any_invalid = F::max_pool2d(F::pad(invalid, F::PadFuncOptions({1, 1, 1, 1}).mode(torch::kReplicate)),
                                                  F::MaxPool2dFuncOptions(3).stride(1));
  return any_invalid.squeeze(1) == 0;
}

}  // namespace

torch::Tensor depth_log_l1_loss(const torch::Tensor& pred, const torch::Tensor& gt, double alpha) {
  return masked_mean(torch::log((pred - gt).abs() + alpha) - std::log(alpha), gt > 0);
}

torch::Tensor depth_log_l1_relative_loss(const torch::Tensor& pred, const torch::Tensor& gt, double alpha) {
  const torch::Tensor valid = gt > 0;
  // Invalid pixels divide by 1 instead of 0; masked_mean leaves them out.
  const torch::Tensor g = torch::where(valid, gt, torch::ones_like(gt));
  return masked_mean(torch::log((pred - gt).abs() / g + alpha) - std::log(alpha), valid);
}

std::pair<torch::Tensor, torch::Tensor> sobel(const torch::Tensor& depth) {
  TORCH_CHECK(depth.dim() == 3, "sobel: expected [B, h, w], got ", depth.sizes());
  const auto opts = depth.options();
  const torch::Tensor kx = torch::tensor({-1, 0, 1, -2, 0, 2, -1, 0, 1}, opts).view({1, 1, 3, 3});
  const torch::Tensor ky = torch::tensor({-1, -2, -1, 0, 0, 0, 1, 2, 1}, opts).view({1, 1, 3, 3});
  const torch::Tensor x = F::pad(depth.unsqueeze(1), F::PadFuncOptions({1, 1, 1, 1}).mode(torch::kReplicate));
  return {F::conv2d(x, kx).squeeze(1), F::conv2d(x, ky).squeeze(1)};
}

torch::Tensor depth_gradient_loss(const torch::Tensor& pred, const torch::Tensor& gt, double alpha) {
  const auto [px, py] = sobel(pred);
  const auto [gx, gy] = sobel(gt);
  const torch::Tensor v = gradient_valid(gt);
  const double la = std::log(alpha);
  return masked_mean(torch::log((px - gx).abs() + alpha) - la, v) + masked_mean(torch::log((py - gy).abs() + alpha) - la, v);
}

torch::Tensor depth_normal_loss(const torch::Tensor& pred, const torch::Tensor& gt) {
  const auto [px, py] = sobel(pred);
  const auto [gx, gy] = sobel(gt);
  const torch::Tensor dot = px * gx + py * gy + 1;
  const torch::Tensor np = torch::sqrt(px * px + py * py + 1), ng = torch::sqrt(gx * gx + gy * gy + 1);
  return masked_mean(1 - dot / (np * ng), gradient_valid(gt));
}

// ---- model ----

Model2dImpl::Model2dImpl(Model2dOptions options_) : options(std::move(options_)) { reset(); }

void Model2dImpl::reset() {
  encoder = register_module("encoder", ResNet18(options.resnet));
  DepthDecoderOptions d(encoder->channels(), options.depth_width, options.depth_height);
  d.bottleneck_channels(options.decoder_bottleneck).up_channels(options.decoder_up_channels).mff_channels(options.mff_channels);
  d.up_kernel(options.up_kernel).refine_kernel(options.refine_kernel).refine_channels(options.refine_channels);
  d.mff_at_block_resolution(options.mff_at_block_resolution);
  depth = register_module("depth", DepthDecoder(d));
  TORCH_CHECK(depth->theta_channels() == options.theta_channels, "Model2d: theta_channels ", options.theta_channels,
              " != decoder output ", depth->theta_channels());
  MaskRcnnOptions m = options.detection;
  m.in_channels = encoder->channels()[2];
  m.mask_fine.clear();
  for (const int64_t layer : options.mask_fine_layers) {
    // ResNet layer l's cells are 2^(3 - l) times finer than layer3's (C4).
    const double stride = m.feature_stride / static_cast<double>(int64_t{1} << (3 - layer));
    m.mask_fine.push_back({"mask_lateral_layer" + std::to_string(layer), encoder->channels()[layer - 1], stride});
  }
  detection = register_module("detection", MaskRcnn(m));
}

torch::Tensor Model2dImpl::to_input(const torch::Tensor& images) const {
  TORCH_CHECK(images.dim() == 4 && images.size(1) == 3, "Model2d: images must be [B, 3, H, W], got ", images.sizes());
  if (images.size(2) == options.input_height && images.size(3) == options.input_width) return images;
  return F::interpolate(images, F::InterpolateFuncOptions()
                                    .size(std::vector<int64_t>{options.input_height, options.input_width})
                                    .mode(torch::kBilinear)
                                    .align_corners(false)
                                    .antialias(true));
}

Model2dOutput Model2dImpl::forward(const torch::Tensor& images, bool bfloat16_autocast) {
  if (bfloat16_autocast) {
    TORCH_CHECK(images.scalar_type() == torch::kFloat, "Model2d: bfloat16 autocast needs float32 images, got ",
                images.scalar_type());
    TORCH_CHECK(bfloat16_convolutions_available(),
                "Model2d: bfloat16 autocast needs bfloat16 convolutions, which this CPU's oneDNN cannot run (AVX-512 needed)");
  }
  EncoderFeatures f;
  DepthOutput d;
  {
    const Bfloat16Autocast autocast(bfloat16_autocast);
    f = encoder->forward(to_input(images));
    d = depth->forward(f);
  }
  // Autocast's bfloat16 outputs back to float32; without it the model's own dtype (float64 runs).
  const auto out = [&](const torch::Tensor& t) { return bfloat16_autocast ? t.to(torch::kFloat) : t; };
  std::vector<torch::Tensor> fine;
  for (const int64_t layer : options.mask_fine_layers) fine.push_back(out(layer == 1 ? f.layer1 : f.layer2));
  return {out(d.depth.squeeze(1)), out(d.theta), out(f.layer3), fine};
}

LossTerms Model2dImpl::loss_terms(const Batch2d& batch, bool bfloat16_autocast) {
  const Model2dOutput out = forward(batch.images, bfloat16_autocast);
  TORCH_CHECK(batch.depth.dim() == 3 && batch.depth.size(0) == out.depth.size(0), "Model2d::losses: GT depth ",
              batch.depth.sizes(), " vs prediction ", out.depth.sizes());
  const auto& w = options.weights;
  LossTerms l = depth_loss_terms(out.depth, batch.depth);
  // Boxes to model-input pixels; masks stay at image resolution (mask_scale maps back).
  const double sx = static_cast<double>(options.input_width) / batch.images.size(3);
  const double sy = static_cast<double>(options.input_height) / batch.images.size(2);
  std::vector<InstanceTargets> targets = batch.instances;
  const torch::Tensor scale = torch::tensor({sx, sy, sx, sy}, torch::kFloat);
  for (auto& t : targets) {
    t.boxes = t.boxes.to(torch::kFloat).reshape({-1, 4}) * scale;
    t.mask_scale = 1.0 / sx;
  }
  const std::map<std::string, double> detection_weights{{"rpn_objectness", w.rpn_objectness}, {"rpn_box", w.rpn_box},
                                                        {"roi_class", w.roi_class},           {"roi_box", w.roi_box},
                                                        {"mask", w.mask}};
  for (auto& [k, t] :
       detection->losses(out.c4, {options.input_height, options.input_width}, targets, bfloat16_autocast, out.mask_fine)
           .terms)
    l.add(k, t.mean, t.count, detection_weights.at(k));
  return l;
}

LossTerms Model2dImpl::depth_loss_terms(const torch::Tensor& depth, const torch::Tensor& gt_depth) const {
  TORCH_CHECK(depth.dim() == 3 && gt_depth.dim() == 3 && gt_depth.size(0) == depth.size(0),
              "Model2d::depth_loss_terms: GT depth ", gt_depth.sizes(), " vs prediction ", depth.sizes());
  // GT depth at another size than the model's output is resampled (nearest: no mixing of valid
  // and invalid pixels).
  const torch::Tensor gt =
      gt_depth.sizes() == depth.sizes()
          ? gt_depth
          : F::interpolate(gt_depth.unsqueeze(1), F::InterpolateFuncOptions()
                                                      .size(std::vector<int64_t>{depth.size(1), depth.size(2)})
                                                      .mode(torch::kNearest))
                .squeeze(1);
  const auto& w = options.weights;
  const double alpha = options.depth_alpha;
  LossTerms l;
  const auto depth_pixels = static_cast<double>((gt > 0).sum().item<int64_t>());
  const auto gradient_pixels = static_cast<double>(gradient_valid(gt).sum().item<int64_t>());
  l.add("depth", options.depth_relative_error ? depth_log_l1_relative_loss(depth, gt, alpha) : depth_log_l1_loss(depth, gt, alpha),
        depth_pixels, w.depth);
  l.add("depth_gradient", depth_gradient_loss(depth, gt, alpha), gradient_pixels, w.depth_gradient);
  l.add("depth_normal", depth_normal_loss(depth, gt), gradient_pixels, w.depth_normal);
  return l;
}

std::map<std::string, torch::Tensor> Model2dImpl::losses(const Batch2d& batch, bool bfloat16_autocast) {
  return loss_terms(batch, bfloat16_autocast).means();
}

std::vector<Prediction2d> Model2dImpl::predict(const torch::Tensor& images, bool keep_graph) {
  std::optional<torch::NoGradGuard> no_grad;
  if (!keep_graph) no_grad.emplace();
  const Model2dOutput out = forward(images);
  const double s = static_cast<double>(images.size(3)) / options.input_width;
  const double sy = static_cast<double>(images.size(2)) / options.input_height;
  std::vector<Prediction2d> preds(static_cast<size_t>(images.size(0)));
  for (int64_t b = 0; b < images.size(0); ++b) {
    preds[static_cast<size_t>(b)].depth = out.depth[b];
    preds[static_cast<size_t>(b)].theta = out.theta[b].contiguous();
  }
  // Detections and masks are choices, never differentiated.
  const torch::NoGradGuard no_grad_detection;
  std::vector<torch::Tensor> fine;
  for (const auto& f : out.mask_fine) fine.push_back(f.detach());
  std::vector<Detections> dets = detection->detect(out.c4.detach(), {options.input_height, options.input_width}, fine);
  const torch::Tensor scale = torch::tensor({s, sy, s, sy}, torch::kFloat);
  for (int64_t b = 0; b < images.size(0); ++b) {
    Prediction2d& p = preds[static_cast<size_t>(b)];
    p.detections = dets[static_cast<size_t>(b)];
    p.masks = paste_masks(p.detections.mask_probs, p.detections.boxes, images.size(2), images.size(3), s);
    p.detections.boxes = p.detections.boxes * scale;
  }
  return preds;
}

void write_model_state(const Model2d& model, torch::serialize::OutputArchive& archive, torch::Dtype weights) {
  write_module_state(*model, archive, weights);
}

std::vector<std::string> read_model_state(Model2d& model, torch::serialize::InputArchive& archive,
                                          const std::string& path, const std::vector<std::string>& may_be_absent) {
  return read_module_state(*model, archive, path, "", may_be_absent);
}

std::vector<std::string> Model2dImpl::zero_started_modules() const {
  std::vector<std::string> names;
  for (const auto& f : detection->options.mask_fine) names.push_back("detection." + f.name);
  return names;
}

torch::serialize::InputArchive open_model_archive(const std::string& path) { return open_archive(path); }

nlohmann::json read_model_config(torch::serialize::InputArchive& archive, const std::string& path) {
  c10::IValue v;
  P3D_CHECK_INPUT(archive.try_read("config_json", v) && v.isString(), path, ": no config_json entry (not a 2D model file)");
  try {
    return nlohmann::json::parse(v.toStringRef());
  } catch (const nlohmann::json::exception& e) {
    throw InputError(path + ": config_json is not JSON (" + e.what() + ")");
  }
}

void save_model2d(Model2d& model, const nlohmann::json& config, const std::string& path, torch::Dtype weights) {
  TORCH_CHECK(weights == torch::kFloat || weights == torch::kHalf, "save_model2d: weights are stored as float32 or float16");
  torch::serialize::OutputArchive archive;
  write_model_state(model, archive, weights);
  archive.write("config_json", c10::IValue(config.dump()));
  write_file_atomic(path, [&](std::ostream& out) { archive.save_to(out); });
}

Model2d load_model2d(const std::string& path, nlohmann::json* config_out) {
  torch::serialize::InputArchive archive = open_model_archive(path);
  return read_model2d(archive, path, config_out);
}

Model2d read_model2d(torch::serialize::InputArchive& archive, const std::string& path, nlohmann::json* config_out) {
  const nlohmann::json json = read_model_config(archive, path);
  Model2d model = nullptr;
  {
    const SkipParameterInit from_file;
    model = Model2d(Model2dOptions::from_config(Config::from_json(json, path + ":config_json")));
  }
  read_model_state(model, archive, path);
  if (config_out) *config_out = json;
  return model;
}

}  // namespace p3d::model2d
