// SPDX-License-Identifier: MIT
#include "panoptic/fusion.h"

#include <algorithm>
#include <array>
#include <cmath>

#include "core/labels.h"
#include "geometry/panoptic_mesh.h"

namespace p3d::panoptic {

FusionResult panoptic_fusion(const torch::Tensor& distance, const torch::Tensor& semantic,
                             const torch::Tensor& instance, const std::vector<int32_t>& kept_instances,
                             const torch::Tensor& frustum_mask, const FusionOptions& options,
                             const std::map<int32_t, int32_t>& given_classes) {
  TORCH_CHECK(distance.dim() == 3 && distance.scalar_type() == torch::kFloat32,
              "panoptic_fusion: distance must be a 3D float32 volume, got ", distance.sizes(), " ",
              distance.scalar_type());
  TORCH_CHECK(semantic.sizes() == distance.sizes() && instance.sizes() == distance.sizes(),
              "panoptic_fusion: semantic ", semantic.sizes(), " and instance ", instance.sizes(),
              " must match distance ", distance.sizes());
  TORCH_CHECK(!frustum_mask.defined() || frustum_mask.sizes() == distance.sizes(),
              "panoptic_fusion: frustum mask must match distance ", distance.sizes());
  const torch::Tensor dist = distance.contiguous();
  const torch::Tensor sem = semantic.to(torch::kInt32).contiguous();
  const torch::Tensor ins = instance.to(torch::kInt32).contiguous();
  const torch::Tensor mask = frustum_mask.defined() ? frustum_mask.to(torch::kBool).contiguous() : frustum_mask;
  const float* d = dist.data_ptr<float>();
  const int32_t* s = sem.data_ptr<int32_t>();
  const int32_t* in = ins.data_ptr<int32_t>();
  const bool* fm = mask.defined() ? mask.data_ptr<bool>() : nullptr;
  const int64_t n = dist.numel();
  const float tau = static_cast<float>(options.surface_threshold());
  auto surface = [&](int64_t i) { return std::abs(d[i]) < tau && (!fm || fm[i]); };

  // Majority thing label per instance id (a given class: any non-stuff surface voxel counts).
  std::map<int32_t, std::array<int64_t, kNumClasses>> counts;
  for (int64_t i = 0; i < n; ++i) {
    if (!surface(i) || in[i] == 0) continue;
    if (!is_thing_class(s[i]) && !(given_classes.count(in[i]) && !is_stuff_class(s[i]))) continue;
    counts[in[i]][static_cast<size_t>(s[i])]++;
  }
  FusionResult r;
  for (const auto& [id, c] : counts) {
    if (!kept_instances.empty() && std::find(kept_instances.begin(), kept_instances.end(), id) == kept_instances.end())
      continue;
    int32_t label = 0;
    int64_t best = 0;
    for (int k = kFirstThingClass; k <= kLastThingClass; ++k)
      if (c[k] > best) {
        best = c[k];
        label = k;
      }
    if (const auto g = given_classes.find(id); g != given_classes.end()) label = g->second;
    r.instance_classes[id] = label;
  }

  r.semantic = torch::zeros(dist.sizes(), torch::kInt32);
  r.instance = torch::zeros(dist.sizes(), torch::kInt32);
  int32_t* os = r.semantic.data_ptr<int32_t>();
  int32_t* oi = r.instance.data_ptr<int32_t>();
  std::vector<int64_t> unlabelled;
  for (int64_t i = 0; i < n; ++i) {
    if (!surface(i)) continue;
    if (is_stuff_class(s[i])) {
      os[i] = s[i];
      continue;
    }
    const auto it = in[i] != 0 ? r.instance_classes.find(in[i]) : r.instance_classes.end();
    if (it != r.instance_classes.end()) {
      os[i] = it->second;
      oi[i] = it->first;
    } else {
      unlabelled.push_back(i);
    }
  }
  // Nearest-label fill, reading the labels before filling (so the result does not depend on order).
  const std::array<int64_t, 3> dims{dist.size(0), dist.size(1), dist.size(2)};
  std::vector<std::pair<int32_t, int32_t>> fill(unlabelled.size(), {0, 0});
  for (size_t k = 0; k < unlabelled.size(); ++k) {
    const int64_t i = unlabelled[k];
    const geometry::Vec3 p{static_cast<double>(i / (dims[1] * dims[2])), static_cast<double>((i / dims[2]) % dims[1]),
                           static_cast<double>(i % dims[2])};
    const int64_t v = geometry::nearest_labelled_voxel(os, dims, p, static_cast<int>(options.fill_radius()));
    if (v >= 0) fill[k] = {os[v], oi[v]};
  }
  for (size_t k = 0; k < unlabelled.size(); ++k) {
    os[unlabelled[k]] = fill[k].first;
    oi[unlabelled[k]] = fill[k].second;
  }
  return r;
}

}  // namespace p3d::panoptic
