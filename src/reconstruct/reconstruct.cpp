// SPDX-License-Identifier: MIT
#include "reconstruct/reconstruct.h"

#include <chrono>

#include "core/error.h"
#include "core/labels.h"
#include "data/dataset.h"
#include "geometry/panoptic_mesh.h"
#include "geometry/volume_blocks.h"
#include "lifting/lifting.h"
#include "panoptic/clustering.h"
#include "panoptic/fusion.h"

namespace p3d::reconstruct {

geometry::FrustumGrid data_grid(const Config& config, const geometry::Intrinsics& depth_intrinsics) {
  geometry::FrustumGridOptions o = data::DatasetOptions::from_config(config, data::DatasetKind::kFront3d).grid;
  o.intrinsics = depth_intrinsics;
  return geometry::FrustumGrid(o);
}

geometry::FrustumGrid model_grid(const Config& config, const geometry::Intrinsics& depth_intrinsics) {
  return data_grid(config, depth_intrinsics).downsampled(static_cast<int>(config.get_int("model3d.grid_factor")));
}

namespace {
/// Flat indices (x * Y + y) * Z + z of the voxels of a batch-1 sparse tensor.
torch::Tensor flat_indices(const sparse::SparseTensor& x, const c10::IntArrayRef dims) {
  const torch::Tensor c = x.coordinates().to(torch::kLong);
  TORCH_CHECK(c.size(0) == 0 || c.select(1, 0).max().item<int64_t>() == 0, "reconstruct: one image at a time");
  const int64_t s = x.stride();
  return (c.select(1, 1).div(s, "floor") * dims[1] + c.select(1, 2).div(s, "floor")) * dims[2] +
         c.select(1, 3).div(s, "floor");
}
// Voxels per instance id of an instance volume (one bincount pass), indexed by id.
std::vector<int64_t> instance_voxel_counts(const torch::Tensor& instance) {
  const torch::Tensor counts = instance.reshape({-1}).to(torch::kLong).bincount().contiguous();
  return {counts.data_ptr<int64_t>(), counts.data_ptr<int64_t>() + counts.numel()};
}
}  // namespace

lifting::LiftedVolume lift_prediction(const model2d::Prediction2d& p, const std::vector<int64_t>& channels,
                                      const model3d::Model3dOptions& o, const geometry::FrustumGrid& grid,
                                      const torch::Tensor& frustum, uint64_t seed) {
  const int64_t h = p.depth.size(0), w = p.depth.size(1);
  const torch::Tensor maps =
      o.use_instances ? lifting::instance_maps(p.masks, channels, o.max_instances, h, w) : torch::Tensor();
  return lifting::lift(grid, p.depth, o.use_features ? p.theta : torch::Tensor(), maps,
                       static_cast<int64_t>(o.truncation), seed, frustum);
}

PanopticPrediction panoptic_from_output(const model3d::Output3d& output, const model3d::Model3dOptions& options,
                                        const torch::Tensor& frustum, const std::vector<int64_t>& lifted_channels,
                                        const torch::Tensor& detection_labels) {
  TORCH_CHECK(frustum.dim() == 3 && frustum.scalar_type() == torch::kBool, "reconstruct: frustum must be [X, Y, Z] bool");
  const auto dims = frustum.sizes();
  torch::Tensor distance = torch::full(dims, static_cast<float>(options.truncation), torch::kFloat);
  torch::Tensor semantic = torch::zeros(dims, torch::kInt32), instance = torch::zeros(dims, torch::kInt32);
  const bool complete = static_cast<int64_t>(output.levels.size()) == options.levels;
  if (complete && output.levels.back().distance.defined() && output.levels.back().distance.size() > 0) {
    torch::NoGradGuard no_grad;
    const model3d::LevelOutput& lo = output.levels.back();
    const torch::Tensor flat = flat_indices(lo.distance, dims);
    distance.view({-1}).index_put_({flat}, lo.distance.features().select(1, 0).clamp(0, options.truncation));
    semantic.view({-1}).index_put_({flat}, lo.semantic.features().argmax(1).to(torch::kInt32));
    if (lo.instance.defined()) instance.view({-1}).index_put_({flat}, lo.instance.features().argmax(1).to(torch::kInt32));
  }
  std::vector<int32_t> kept;
  if (options.use_instances) {
    // {0} keeps no instance when no detection was lifted (an empty list would keep all).
    kept.push_back(0);
    for (int64_t c : lifted_channels)
      if (c > 0) kept.push_back(static_cast<int32_t>(c));
  } else {
    instance = panoptic::cluster_instances(distance, semantic).instance;
  }
  std::map<int32_t, int32_t> given;
  if (options.use_instances && options.instance_class_from_detection && detection_labels.defined()) {
    TORCH_CHECK(detection_labels.numel() == static_cast<int64_t>(lifted_channels.size()),
                "reconstruct: one label per detection needed");
    const torch::Tensor labels = detection_labels.to(torch::kLong).contiguous();
    for (size_t d = 0; d < lifted_channels.size(); ++d)
      if (lifted_channels[d] > 0) given[static_cast<int32_t>(lifted_channels[d])] = static_cast<int32_t>(labels[static_cast<int64_t>(d)].item<int64_t>());
  }
  panoptic::FusionResult fused =
      panoptic::panoptic_fusion(distance, semantic, instance, kept, frustum, panoptic::FusionOptions(), given);
  if (options.grid_factor > 1) {
    // The ground truth at the model grid labels a voxel when its block of data voxels holds a
    // labelled surface voxel (eval::downsample_volume), i.e. when its distance, in model voxels,
    // is below 1 / grid_factor; the distance head is trained on exactly that distance. Labels out
    // to the fusion's band would make every predicted segment about one voxel layer thicker than
    // its ground truth (the shipped cpu model with ground-truth depth and 2D instances on 28 views:
    // PRQ 29.1 with them, 33.8 without).
    const torch::Tensor beyond = distance.ge(1.0 / static_cast<double>(options.grid_factor));
    fused.semantic.masked_fill_(beyond, 0);
    fused.instance.masked_fill_(beyond, 0);
  }
  if (options.thing_label_distance > 0) {
    // Objects only: wall and floor lose more to a thinner band than they gain (on 9 test views
    // of the shipped model: things PRQ up, wall PRQ down from 0.4 on; README "The shipped 3D model").
    const torch::Tensor beyond = distance.ge(options.thing_label_distance) & fused.semantic.ge(kFirstThingClass) &
                                 fused.semantic.le(kLastThingClass);
    fused.semantic.masked_fill_(beyond, 0);
    fused.instance.masked_fill_(beyond, 0);
  }
  PanopticPrediction p;
  p.volume = {distance, fused.semantic, fused.instance};
  p.instance_classes = fused.instance_classes;
  const std::vector<int64_t> counts = instance_voxel_counts(fused.instance);
  for (const auto& [id, cls] : fused.instance_classes) {
    const int64_t n = static_cast<size_t>(id) < counts.size() ? counts[static_cast<size_t>(id)] : 0;
    if (n > 0)
      p.instance_voxels[id] = n;
    else
      p.instance_classes.erase(id);  // every voxel of it lay beyond the label band
  }
  return p;
}

Reconstructor::Reconstructor(model2d::Model2d model2d, model3d::Model3d model3d, Config config)
    : model2d_(std::move(model2d)), model3d_(std::move(model3d)), config_(std::move(config)) {
  model2d_->eval();
  model3d_->eval();
}

const torch::Tensor& Reconstructor::frustum_mask(const geometry::Intrinsics& k) {
  for (const auto& [ki, mask] : masks_)
    if (ki.fx == k.fx && ki.fy == k.fy && ki.cx == k.cx && ki.cy == k.cy && ki.width == k.width && ki.height == k.height)
      return mask;
  // A few cameras kept: a photo folder or 3D-Front has one, but every Matterport image has its
  // own, and a mask per image of a long list would grow without bound (16 MB each at 256^3).
  constexpr size_t kKeptMasks = 4;
  if (masks_.size() >= kKeptMasks) masks_.erase(masks_.begin());
  // The data grid's mask reduced to the model grid by any-in-block, as training reduces the
  // dataset's frustum_mask.npz (computed block-wise, without the 256^3 mask).
  const geometry::FrustumGrid grid = data_grid(config_, k);
  const int64_t f = model3d_->options.grid_factor;
  std::vector<uint8_t> m = grid.compute_frustum_mask(f);
  const auto& d = grid.grid_dims();
  masks_.emplace_back(k, torch::from_blob(m.data(), {d[0] / f, d[1] / f, d[2] / f}, torch::kUInt8).to(torch::kBool));
  return masks_.back().second;
}

PanopticPrediction backprojection_prediction(const model2d::Prediction2d& p, const std::vector<int64_t>& channels,
                                             const model3d::Model3dOptions& o, const geometry::FrustumGrid& grid,
                                             const torch::Tensor& frustum) {
  TORCH_CHECK(frustum.dim() == 3 && frustum.scalar_type() == torch::kBool, "reconstruct: frustum must be [X, Y, Z] bool");
  const int64_t h = p.depth.size(0), w = p.depth.size(1);
  const auto dims = frustum.sizes();
  PanopticPrediction r;
  torch::Tensor distance = torch::full(dims, static_cast<float>(o.truncation), torch::kFloat);
  torch::Tensor semantic = torch::zeros(dims, torch::kInt32), instance = torch::zeros(dims, torch::kInt32);
  const lifting::LiftedVolume lifted = lifting::lift(grid, p.depth, {}, {}, /*band=*/0, /*seed=*/0, frustum);
  if (lifted.coords.size(0) > 0) {
    const torch::Tensor c = lifted.coords.to(torch::kLong);
    const torch::Tensor flat = (c.select(1, 0) * dims[1] + c.select(1, 1)) * dims[2] + c.select(1, 2);
    distance.view({-1}).index_fill_(0, flat, 0.0f);
    // Per pixel: the lifted channel whose mask covers it (channel 0 = none), and that detection's class.
    const torch::Tensor maps = lifting::instance_maps(p.masks, channels, o.max_instances, h, w);  // [N+1, h, w]
    const torch::Tensor pixel_channel = maps.argmax(0).view({-1}).to(torch::kInt32);
    std::vector<int32_t> channel_class(static_cast<size_t>(o.instance_channels()), 0);
    const torch::Tensor labels = p.detections.labels.to(torch::kLong).contiguous();
    for (size_t d = 0; d < channels.size(); ++d)
      if (channels[d] > 0) channel_class[static_cast<size_t>(channels[d])] = static_cast<int32_t>(labels[d].item<int64_t>());
    const torch::Tensor voxel_channel = pixel_channel.index_select(0, lifted.pixels);
    const torch::Tensor voxel_class =
        torch::tensor(channel_class, torch::kInt32).index_select(0, voxel_channel.to(torch::kLong));
    semantic.view({-1}).index_put_({flat}, voxel_class);
    instance.view({-1}).index_put_({flat}, voxel_channel);
    const std::vector<int64_t> counts = instance_voxel_counts(instance);
    for (size_t ch = 1; ch < channel_class.size(); ++ch) {
      const int64_t n = ch < counts.size() ? counts[ch] : 0;
      if (channel_class[ch] == 0 || n == 0) continue;
      r.instance_classes[static_cast<int32_t>(ch)] = channel_class[ch];
      r.instance_voxels[static_cast<int32_t>(ch)] = n;
    }
  }
  r.volume = {distance, semantic, instance};
  return r;
}

Reconstruction Reconstructor::run(const torch::Tensor& image, const geometry::Intrinsics& intrinsics, bool with_mesh,
                                  uint64_t seed, const torch::Tensor& depth, Method method,
                                  const GivenInstances& instances) {
  torch::NoGradGuard no_grad;
  using clock = std::chrono::steady_clock;
  auto t0 = clock::now();
  auto lap = [&](const char* stage) {
    const auto t1 = clock::now();
    const double s = std::chrono::duration<double>(t1 - t0).count();
    t0 = t1;
    return std::make_pair(std::string(stage), s);
  };
  const model3d::Model3dOptions& o = model3d_->options;
  Reconstruction r;
  r.prediction2d = model2d_->predict(image.unsqueeze(0)).at(0);
  if (depth.defined()) {
    P3D_CHECK_INPUT(depth.sizes() == r.prediction2d.depth.sizes(), "reconstruct: the given depth is ", depth.sizes(),
                    ", the 2D stage's depth ", r.prediction2d.depth.sizes());
    r.prediction2d.depth = depth.to(torch::kFloat).contiguous();
  }
  if (instances.defined()) {
    const int64_t K = instances.masks.size(0);
    P3D_CHECK_INPUT(instances.masks.dim() == 3 && instances.masks.size(1) == image.size(1) &&
                        instances.masks.size(2) == image.size(2) && instances.labels.numel() == K &&
                        instances.boxes.sizes() == torch::IntArrayRef({K, 4}),
                    "reconstruct: given instances need boxes [K, 4], labels [K] and masks [K, H, W] at the image's ",
                    image.size(1), "x", image.size(2), ", got masks ", instances.masks.sizes());
    model2d::Detections d;
    d.boxes = instances.boxes.to(torch::kFloat);
    d.labels = instances.labels.to(torch::kLong);
    d.scores = torch::ones({K});
    r.prediction2d.detections = d;
    r.prediction2d.masks = instances.masks.to(torch::kFloat).contiguous();
  }
  r.seconds.insert(lap("2d"));

  const auto& p2 = r.prediction2d;
  const int64_t h = p2.depth.size(0), w = p2.depth.size(1);
  const geometry::Intrinsics k = intrinsics.rescaled(static_cast<int>(w), static_cast<int>(h));
  const geometry::FrustumGrid grid = model_grid(config_, k);
  const torch::Tensor& frustum = frustum_mask(k);
  r.channels = lifting::inference_channels(p2.detections.scores, o.lift_score_threshold, o.max_instances);
  if (method == Method::kBackprojection) {
    // No 3D network: the depth's own voxels, not the lifted band, are the prediction.
    r.panoptic = backprojection_prediction(p2, r.channels, o, grid, frustum);
    r.seconds.insert(lap("fusion"));
  } else {
    const lifting::LiftedVolume lifted = lift_prediction(p2, r.channels, o, grid, frustum, seed);
    r.lifted_voxels = lifted.coords.size(0);
    r.seconds.insert(lap("lifting"));
    model3d::Output3d out;
    if (r.lifted_voxels > 0)
      out = model3d_->forward(lifting::to_sparse({lifted}), model3d::frustum_pyramid(frustum, o));
    r.seconds.insert(lap("3d"));
    r.panoptic = panoptic_from_output(out, o, frustum, r.channels, p2.detections.labels);
    r.seconds.insert(lap("fusion"));
  }
  if (with_mesh) {
    const eval::PanopticVolume& v = r.panoptic.volume;
    r.mesh = geometry::extract_panoptic_mesh(v.distance.contiguous().data_ptr<float>(),
                                             v.semantic.contiguous().data_ptr<int32_t>(),
                                             v.instance.contiguous().data_ptr<int32_t>(), grid);
    r.seconds.insert(lap("mesh"));
  }
  return r;
}

}  // namespace p3d::reconstruct
