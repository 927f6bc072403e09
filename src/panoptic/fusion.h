// SPDX-License-Identifier: MIT
#pragma once

#include <torch/arg.h>
#include <torch/types.h>

#include <map>
#include <vector>

namespace p3d::panoptic {

struct FusionOptions {
  /// τ_s: voxels with |distance| < surface_threshold are labelled. 1.5 covers the marching-cubes
  /// surface at iso 1.0 with a half-voxel margin (the reference labels |distance| <= 1.5).
  TORCH_ARG(double, surface_threshold) = 1.5;
  /// Surface voxels left unlabelled take the labels of the nearest labelled voxel within this
  /// many voxels (Chebyshev radius of the search); farther ones stay 0.
  TORCH_ARG(int64_t, fill_radius) = 3;
};

/// The fused panoptic volume: [D0, D1, D2] int32 class and instance id (0 = none) per voxel.
struct FusionResult {
  torch::Tensor semantic, instance;
  /// Class of each kept instance id (the majority thing label of its surface voxels).
  std::map<int32_t, int32_t> instance_classes;
};

/// Panoptic fusion (paper, end of "Sparse Generative Panoptic 3D Scene Reconstruction").
/// Inputs, all [D0, D1, D2] on the CPU: `distance` float32 (unsigned or signed, voxel units),
/// `semantic` integer labels of the semantic head (argmax), `instance` integer ids of the instance
/// head (argmax channel, 0 = none). `kept_instances`: ids whose channel had a 2D detection (empty
/// = all ids kept). `frustum_mask` (bool, optional): voxels outside stay 0.
/// Every surface voxel (|distance| < τ_s) gets its semantic label when that label is stuff
/// (stuff precedence, as the paper found more robust); otherwise the class and id of its instance,
/// where an instance's class is the majority thing label (1..9; ties: smaller class) of its
/// surface voxels and instances without a thing label are dropped. Surface voxels left without a
/// label (a thing label without instance, free space without instance) take the labels of the
/// nearest labelled voxel (Euclidean, within fill_radius). Other voxels are 0.
/// `given_classes` (id -> thing class): instances whose class is known (the class of the lifted
/// 2D detection, the paper's "semantic label ... of the predicted instance mask") take it instead
/// of the majority, and are kept on every surface voxel of theirs without a stuff label.
FusionResult panoptic_fusion(const torch::Tensor& distance, const torch::Tensor& semantic,
                             const torch::Tensor& instance, const std::vector<int32_t>& kept_instances = {},
                             const torch::Tensor& frustum_mask = {}, const FusionOptions& options = {},
                             const std::map<int32_t, int32_t>& given_classes = {});

}  // namespace p3d::panoptic
