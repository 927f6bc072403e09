// SPDX-License-Identifier: MIT
#pragma once

#include <torch/nn/cloneable.h>
#include <torch/nn/module.h>
#include <torch/nn/options/normalization.h>
#include <torch/nn/pimpl.h>
#include <torch/types.h>

namespace p3d::model2d {

/// GroupNorm of x [N, C, H, W] float/double with `groups` groups of C / groups channels:
/// y = (x - mean) / sqrt(var + eps) * weight[c] + bias[c], mean and (biased) var over each
/// group's channels and all pixels of one sample — torch::group_norm's definition, equal to it
/// up to float rounding (statistics are accumulated in double).
///
/// Works in channels-last memory (x is made channels-last; y and the input gradient are
/// channels-last): LibTorch 1.13's own GroupNorm is slow on it (forward up to 50x on the RoI
/// heads' many small maps) and its backward returns NCHW gradients, which sends every convolution
/// and ReLU backward upstream onto its slow mixed-layout paths. Differentiable w.r.t. x, weight
/// and bias (own backward, once-differentiable); deterministic for any thread count.
torch::Tensor group_norm(const torch::Tensor& x, int64_t groups, const torch::Tensor& weight, const torch::Tensor& bias,
                         double eps = 1e-5);

/// Module form with torch::nn::GroupNorm's options and parameter names (`weight`, `bias`), so
/// that checkpoints of either load into the other.
class GroupNormImpl : public torch::nn::Cloneable<GroupNormImpl> {
 public:
  explicit GroupNormImpl(torch::nn::GroupNormOptions options);
  void reset() override;
  torch::Tensor forward(const torch::Tensor& x);

  torch::nn::GroupNormOptions options;
  torch::Tensor weight, bias;
};
TORCH_MODULE(GroupNorm);

}  // namespace p3d::model2d
