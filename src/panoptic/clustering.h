// SPDX-License-Identifier: MIT
#pragma once

#include <torch/arg.h>
#include <torch/types.h>

#include <vector>

namespace p3d::panoptic {

struct ClusteringOptions {
  /// Surface voxels: |distance| < surface_threshold.
  TORCH_ARG(double, surface_threshold) = 1.0;
  /// A voxel joins a cluster when its centre lies within `radius` voxels of a voxel of the
  /// cluster. The paper uses 2 cm on its 3 cm grid, which would connect no two voxels at all; the
  /// default 1.75 voxels (just over sqrt(3) = 1.732) joins the 26 neighbours of a voxel, i.e.
  /// surface voxels touching at a face, edge or corner, at any grid resolution.
  TORCH_ARG(double, radius) = 1.75;
  /// Clusters with fewer voxels are dropped (their voxels keep their class, instance 0).
  TORCH_ARG(int64_t, min_voxels) = 1;
};

struct Cluster {
  int32_t id = 0;        // 1..K in order of discovery (x, y, z scan of the seeds)
  int32_t semantic = 0;  // the thing class of all its voxels
  int64_t voxels = 0;
  double confidence = 0;  // mean semantic probability of its voxels (1 without probabilities)
};

struct ClusteringResult {
  torch::Tensor instance;  // [D0, D1, D2] int32, 0 = no instance
  std::vector<Cluster> clusters;
};

/// Bottom-up instances from semantic labels (paper, "Instance Clustering", the "w/o IP" and
/// "+ IC" baselines): greedy breadth-first search over surface voxels with the same thing label
/// (1..9), a voxel joining the cluster when within `radius` of a cluster voxel; an unreached voxel
/// seeds the next cluster. Stuff voxels get no instance (each stuff class is one segment).
/// `distance`: [D0, D1, D2] float32; `semantic`: integer labels of the same shape; `probability`
/// (optional): float32 probability of each voxel's label, averaged into the confidence.
ClusteringResult cluster_instances(const torch::Tensor& distance, const torch::Tensor& semantic,
                                   const torch::Tensor& probability = {}, const ClusteringOptions& options = {});

}  // namespace p3d::panoptic
