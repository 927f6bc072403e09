// SPDX-License-Identifier: MIT
#include "model3d/targets.h"

#include <algorithm>
#include <cmath>

#include "core/error.h"
#include "geometry/volume_blocks.h"

namespace p3d::model3d {

namespace {
torch::Tensor gather(const torch::Tensor& volume, const torch::Tensor& index) {
  return volume.reshape({-1}).index_select(0, index.reshape({-1})).view(index.sizes());
}
}  // namespace

torch::Tensor model_frustum_mask(const torch::Tensor& data_mask, const Model3dOptions& options) {
  return geometry::any_in_blocks(data_mask, options.grid_factor);
}

Targets3d make_targets(const data::Sample& s, const Model3dOptions& o, const std::vector<int32_t>& lifted_ids) {
  TORCH_CHECK(s.distance.defined() && s.semantic3d.defined() && s.instance3d.defined() && s.weighting3d.defined() &&
                  s.frustum_mask.defined(),
              "make_targets: sample ", s.name, " lacks geometry, segmentation or weighting");
  TORCH_CHECK(s.instance3d.scalar_type() == torch::kUInt8, "make_targets: instance ids must be the 2D/3D target ids");
  const int64_t f = o.grid_factor;
  const torch::Tensor best = geometry::nearest_surface_in_blocks(s.distance, f);
  const torch::Tensor nearest = gather(s.distance, best);
  const torch::Tensor surface = nearest.abs().lt(1.0);
  const torch::Tensor distance = nearest.abs() / static_cast<float>(f);
  const torch::Tensor semantic = gather(s.semantic3d, best).masked_fill(surface.logical_not(), 0);
  torch::Tensor instance = gather(s.instance3d, best).masked_fill(surface.logical_not(), 0);
  // Objects without a lifted 2D mask have no channel: their voxels are "no instance".
  std::vector<uint8_t> keep(256, 0);
  for (int32_t id : lifted_ids)
    if (id > 0 && id < 256) keep[static_cast<size_t>(id)] = 1;
  const torch::Tensor keep_t = torch::from_blob(keep.data(), {256}, torch::kUInt8).to(torch::kBool);
  instance = instance.masked_fill(keep_t.index_select(0, instance.reshape({-1}).to(torch::kLong)).view(instance.sizes()).logical_not(), 0);
  const torch::Tensor weight = gather(s.weighting3d, best);
  const torch::Tensor frustum = geometry::any_in_blocks(s.frustum_mask, f);

  Targets3d t;
  t.distance = distance.clamp_max(static_cast<float>(o.truncation)).contiguous();
  for (int64_t l = 0; l < o.levels; ++l) {
    const int64_t st = o.stride(l);
    LevelTargets lt;
    const double threshold = o.occupancy_thresholds[static_cast<size_t>(l)];
    lt.occupancy = data::downscale_trilinear(distance, st).lt(threshold).contiguous();
    lt.semantic = st == 1 ? semantic.contiguous() : data::max_pool_labels(semantic, 2 * st, st, st / 2);
    lt.instance = st == 1 ? instance.contiguous() : data::max_pool_labels(instance, 2 * st, st, st / 2);
    lt.weight = data::downscale_trilinear(weight, st).contiguous();
    lt.frustum = geometry::any_in_blocks(frustum, st);
    t.levels.push_back(lt);
  }
  return t;
}

}  // namespace p3d::model3d

namespace p3d::model3d {

ClassFrequencies count_surface_classes(const data::Dataset& dataset, int64_t num_classes, int64_t max_images) {
  ClassFrequencies f;
  f.voxels.assign(static_cast<size_t>(num_classes), 0);
  const auto n = static_cast<int64_t>(dataset.size());
  const int64_t take = max_images > 0 ? std::min(max_images, n) : n;
  for (int64_t j = 0; j < take; ++j) {
    const auto i = static_cast<size_t>(j * n / take);
    const auto s = dataset.try_load(i);
    if (!s) continue;
    const torch::Tensor labels = s->semantic3d.masked_select(s->distance.abs().lt(1.0)).to(torch::kLong);
    const torch::Tensor counts = torch::bincount(labels, {}, num_classes);
    P3D_CHECK_INPUT(counts.numel() == num_classes, dataset.name(i), ": semantic label above ", num_classes - 1);
    for (int64_t c = 0; c < num_classes; ++c) f.voxels[static_cast<size_t>(c)] += counts[c].item<int64_t>();
    ++f.images;
  }
  return f;
}

std::vector<double> inverse_log_frequency_weights(const ClassFrequencies& counts, double c, double free_space) {
  int64_t labelled = 0;
  for (size_t k = 1; k < counts.voxels.size(); ++k) labelled += counts.voxels[k];
  P3D_CHECK_INPUT(labelled > 0, "class weights: no labelled surface voxel in ", counts.images, " images");
  std::vector<double> w{free_space};
  for (size_t k = 1; k < counts.voxels.size(); ++k)
    w.push_back(1.0 / std::log(c + static_cast<double>(counts.voxels[k]) / static_cast<double>(labelled)));
  return w;
}

}  // namespace p3d::model3d
