// SPDX-License-Identifier: MIT
#include "panoptic/clustering.h"

#include <cmath>
#include <deque>

#include "core/labels.h"

namespace p3d::panoptic {

ClusteringResult cluster_instances(const torch::Tensor& distance, const torch::Tensor& semantic,
                                   const torch::Tensor& probability, const ClusteringOptions& options) {
  TORCH_CHECK(distance.dim() == 3 && distance.scalar_type() == torch::kFloat32,
              "cluster_instances: distance must be a 3D float32 volume, got ", distance.sizes(), " ",
              distance.scalar_type());
  TORCH_CHECK(semantic.sizes() == distance.sizes(), "cluster_instances: semantic ", semantic.sizes(),
              " must match distance ", distance.sizes());
  TORCH_CHECK(!probability.defined() || probability.sizes() == distance.sizes(),
              "cluster_instances: probability must match distance ", distance.sizes());
  TORCH_CHECK(options.radius() >= 1.0, "cluster_instances: radius must be >= 1 voxel, got ", options.radius());
  const torch::Tensor dist = distance.contiguous();
  const torch::Tensor sem = semantic.to(torch::kInt32).contiguous();
  const torch::Tensor prob = probability.defined() ? probability.to(torch::kFloat32).contiguous() : probability;
  const float* d = dist.data_ptr<float>();
  const int32_t* s = sem.data_ptr<int32_t>();
  const float* pr = prob.defined() ? prob.data_ptr<float>() : nullptr;
  const std::array<int64_t, 3> dims{dist.size(0), dist.size(1), dist.size(2)};
  const int64_t n = dist.numel();
  const float tau = static_cast<float>(options.surface_threshold());

  // Integer offsets within the radius (the origin excluded).
  std::vector<std::array<int, 3>> offsets;
  const int r = static_cast<int>(std::floor(options.radius()));
  const double r2 = options.radius() * options.radius();
  for (int dx = -r; dx <= r; ++dx)
    for (int dy = -r; dy <= r; ++dy)
      for (int dz = -r; dz <= r; ++dz)
        if ((dx || dy || dz) && dx * dx + dy * dy + dz * dz <= r2) offsets.push_back({dx, dy, dz});

  ClusteringResult result;
  result.instance = torch::zeros(dist.sizes(), torch::kInt32);
  int32_t* out = result.instance.data_ptr<int32_t>();
  // -1 marks a thing surface voxel not yet visited.
  for (int64_t i = 0; i < n; ++i)
    if (std::abs(d[i]) < tau && is_thing_class(s[i])) out[i] = -1;

  std::vector<int64_t> members;
  std::deque<int64_t> queue;
  int32_t next_id = 1;
  for (int64_t seed = 0; seed < n; ++seed) {
    if (out[seed] != -1) continue;
    const int32_t label = s[seed];
    members.clear();
    out[seed] = next_id;
    queue.push_back(seed);
    while (!queue.empty()) {
      const int64_t v = queue.front();
      queue.pop_front();
      members.push_back(v);
      const int64_t x = v / (dims[1] * dims[2]), y = (v / dims[2]) % dims[1], z = v % dims[2];
      for (const auto& o : offsets) {
        const int64_t nx = x + o[0], ny = y + o[1], nz = z + o[2];
        if (nx < 0 || ny < 0 || nz < 0 || nx >= dims[0] || ny >= dims[1] || nz >= dims[2]) continue;
        const int64_t u = (nx * dims[1] + ny) * dims[2] + nz;
        if (out[u] != -1 || s[u] != label) continue;
        out[u] = next_id;
        queue.push_back(u);
      }
    }
    if (static_cast<int64_t>(members.size()) < options.min_voxels()) {
      for (const int64_t v : members) out[v] = 0;
      continue;
    }
    Cluster c;
    c.id = next_id++;
    c.semantic = label;
    c.voxels = static_cast<int64_t>(members.size());
    double sum = 0;
    for (const int64_t v : members) sum += pr ? pr[v] : 1.0;
    c.confidence = sum / static_cast<double>(members.size());
    result.clusters.push_back(c);
  }
  return result;
}

}  // namespace p3d::panoptic
