// SPDX-License-Identifier: MIT
#include "lifting/lifting.h"

#include <algorithm>
#include <cmath>
#include <random>

#include "core/error.h"

namespace p3d::lifting {

LiftedVolume lift(const geometry::FrustumGrid& grid, const at::Tensor& depth, const at::Tensor& theta,
                  const at::Tensor& instances, int64_t band, uint64_t seed, const at::Tensor& frustum) {
  const auto& k = grid.options().intrinsics;
  TORCH_CHECK(depth.defined() && depth.dim() == 2 && depth.scalar_type() == at::kFloat,
              "lift: depth must be [h, w] float32, got ", depth.sizes());
  const int64_t h = depth.size(0), w = depth.size(1);
  P3D_CHECK_INPUT(h == k.height && w == k.width, "lift: depth is ", w, "x", h, " but the grid's intrinsics are for ",
                  k.width, "x", k.height);
  TORCH_CHECK(band >= 0, "lift: band must be >= 0, got ", band);
  for (const auto* map : {&theta, &instances})
    if (map->defined())
      TORCH_CHECK(map->dim() == 3 && map->size(1) == h && map->size(2) == w, "lift: feature maps must be [C, ", h,
                  ", ", w, "], got ", map->sizes());
  const auto& dims = grid.grid_dims();
  const bool* fm = nullptr;
  at::Tensor frustum_c;
  if (frustum.defined()) {
    TORCH_CHECK(frustum.scalar_type() == at::kBool && frustum.dim() == 3 && frustum.size(0) == dims[0] &&
                    frustum.size(1) == dims[1] && frustum.size(2) == dims[2],
                "lift: frustum mask must be bool of the grid's dims, got ", frustum.sizes());
    frustum_c = frustum.contiguous();
    fm = frustum_c.data_ptr<bool>();
  }

  const at::Tensor depth_c = depth.contiguous();
  const std::vector<geometry::BackprojectedPixel> px =
      geometry::backproject_depth(grid, depth_c.data_ptr<float>(), static_cast<int>(w), static_cast<int>(h));
  struct Candidate {
    int64_t flat;
    uint64_t priority;
    int64_t pixel;
    float distance;
    int32_t x, y, z;
  };
  std::vector<Candidate> cand;
  cand.reserve(px.size() * static_cast<size_t>(2 * band + 1));
  std::mt19937_64 rng(seed);
  for (const auto& p : px) {
    const double gz = grid.camera_to_grid(p.camera)[2];
    for (int64_t o = -band; o <= band; ++o) {
      const geometry::Index3 v{p.voxel[0], p.voxel[1], p.voxel[2] + o};
      if (!grid.in_bounds(v)) continue;
      const int64_t flat = grid.flat_index(v);
      if (fm != nullptr && !fm[flat]) continue;
      cand.push_back({flat, rng(), static_cast<int64_t>(p.v) * w + p.u, static_cast<float>(gz - static_cast<double>(v[2])),
                      static_cast<int32_t>(v[0]), static_cast<int32_t>(v[1]), static_cast<int32_t>(v[2])});
    }
  }
  // One candidate per voxel: the one of highest random priority.
  std::sort(cand.begin(), cand.end(), [](const Candidate& a, const Candidate& b) {
    return a.flat != b.flat ? a.flat < b.flat : a.priority > b.priority;
  });
  cand.erase(std::unique(cand.begin(), cand.end(), [](const Candidate& a, const Candidate& b) { return a.flat == b.flat; }),
             cand.end());

  const auto m = static_cast<int64_t>(cand.size());
  LiftedVolume out;
  out.coords = at::empty({m, 3}, at::kInt);
  out.pixels = at::empty({m}, at::kLong);
  out.distance = at::empty({m}, at::kFloat);
  auto* c = out.coords.data_ptr<int32_t>();
  auto* pix = out.pixels.data_ptr<int64_t>();
  auto* d = out.distance.data_ptr<float>();
  for (int64_t i = 0; i < m; ++i) {
    c[3 * i] = cand[i].x;
    c[3 * i + 1] = cand[i].y;
    c[3 * i + 2] = cand[i].z;
    pix[i] = cand[i].pixel;
    d[i] = cand[i].distance;
  }
  std::vector<at::Tensor> parts{at::sign(out.distance).unsqueeze(1), out.distance.abs().unsqueeze(1)};
  for (const auto* map : {&theta, &instances})
    if (map->defined()) parts.push_back(map->to(at::kFloat).reshape({map->size(0), h * w}).index_select(1, out.pixels).t());
  out.features = at::cat(parts, 1).contiguous();
  return out;
}

sparse::SparseTensor to_sparse(const std::vector<LiftedVolume>& items, sparse::ManagerPtr manager) {
  TORCH_CHECK(!items.empty(), "lift: empty batch");
  std::vector<at::Tensor> coords, features;
  for (size_t b = 0; b < items.size(); ++b) {
    const auto& it = items[b];
    const at::Tensor batch = at::full({it.coords.size(0), 1}, static_cast<int32_t>(b), at::kInt);
    coords.push_back(at::cat({batch, it.coords}, 1));
    features.push_back(it.features);
  }
  return sparse::SparseTensor::from_coordinates(at::cat(coords, 0), at::cat(features, 0), 1, std::move(manager));
}

std::vector<int64_t> inference_channels(const at::Tensor& scores, double score_threshold, int64_t max_instances) {
  std::vector<int64_t> channels;
  const at::Tensor s = scores.to(at::kFloat).contiguous();
  int64_t next = 1;
  for (int64_t k = 0; k < s.numel(); ++k) {
    const bool lifted = s.data_ptr<float>()[k] > score_threshold && next <= max_instances;
    channels.push_back(lifted ? next++ : -1);
  }
  return channels;
}

std::vector<int64_t> training_channels(const at::Tensor& pred_masks, const at::Tensor& gt_masks,
                                       const std::vector<int32_t>& gt_ids, double match_iou) {
  const int64_t n_pred = pred_masks.defined() ? pred_masks.size(0) : 0;
  std::vector<int64_t> channels(static_cast<size_t>(n_pred), -1);
  const int64_t n_gt = gt_masks.defined() ? gt_masks.size(0) : 0;
  TORCH_CHECK(static_cast<int64_t>(gt_ids.size()) == n_gt, "lift: ", n_gt, " ground-truth masks but ", gt_ids.size(),
              " ids");
  if (n_pred == 0 || n_gt == 0) return channels;
  TORCH_CHECK(pred_masks.sizes().slice(1) == gt_masks.sizes().slice(1), "lift: predicted masks ", pred_masks.sizes(),
              " and ground-truth masks ", gt_masks.sizes(), " differ in size");
  const at::Tensor p = pred_masks.ge(0.5).reshape({n_pred, -1}).to(at::kFloat);
  const at::Tensor g = gt_masks.reshape({n_gt, -1}).to(at::kFloat);
  const at::Tensor inter = at::mm(p, g.t());
  const at::Tensor uni = p.sum(1, true) + g.sum(1).unsqueeze(0) - inter;
  const at::Tensor iou = (inter / uni.clamp_min(1)).contiguous();
  const float* a = iou.data_ptr<float>();
  std::vector<bool> taken(static_cast<size_t>(n_gt), false);
  for (int64_t d = 0; d < n_pred; ++d) {
    int64_t best = -1;
    float best_iou = static_cast<float>(match_iou);
    for (int64_t k = 0; k < n_gt; ++k)
      if (!taken[k] && a[d * n_gt + k] > best_iou) {
        best = k;
        best_iou = a[d * n_gt + k];
      }
    if (best >= 0) {
      taken[best] = true;
      channels[d] = gt_ids[best];
    }
  }
  return channels;
}

at::Tensor instance_maps(const at::Tensor& masks, const std::vector<int64_t>& channels, int64_t max_instances,
                         int64_t height, int64_t width) {
  const int64_t n = masks.defined() ? masks.size(0) : 0;
  TORCH_CHECK(static_cast<int64_t>(channels.size()) == n, "lift: ", n, " masks but ", channels.size(), " channels");
  std::vector<at::Tensor> maps(static_cast<size_t>(max_instances + 1));
  if (n > 0) {
    const at::Tensor small = at::adaptive_avg_pool2d(masks.to(at::kFloat).unsqueeze(0), {height, width}).squeeze(0);
    for (int64_t d = 0; d < n; ++d) {
      const int64_t c = channels[d];
      if (c < 0) continue;
      TORCH_CHECK(c >= 1 && c <= max_instances, "lift: channel ", c, " outside 1..", max_instances);
      TORCH_CHECK(!maps[c].defined(), "lift: two detections in channel ", c);
      maps[c] = small[d];
    }
  }
  const at::Tensor zeros = at::zeros({height, width}, at::kFloat);
  at::Tensor covered = at::zeros({height, width}, at::kBool);
  for (int64_t c = 1; c <= max_instances; ++c) {
    if (!maps[c].defined())
      maps[c] = zeros;
    else
      covered = covered.logical_or(maps[c].ge(0.5));
  }
  maps[0] = covered.logical_not().to(at::kFloat);
  return at::stack(maps, 0);
}

}  // namespace p3d::lifting
