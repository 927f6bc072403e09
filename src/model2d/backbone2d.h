// SPDX-License-Identifier: MIT
#pragma once

#include <torch/arg.h>
#include <torch/nn/cloneable.h>
#include <torch/nn/module.h>
#include <torch/nn/modules/container/modulelist.h>
#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/modules/conv.h>
#include "model2d/conv2d.h"
#include "model2d/group_norm.h"
#include <torch/nn/pimpl.h>
#include <torch/types.h>

#include <array>
#include <vector>

namespace p3d::model2d {

/// Normalisation used everywhere in the 2D stage: GroupNorm. Training starts from scratch (no
/// ImageNet weights) at batch sizes of 4-8 on CPU, where BatchNorm statistics are noisy and
/// differ between training and inference; GroupNorm has neither problem. The number of groups is
/// the largest divisor of `channels` that is <= `max_groups`. Parameter names stay those of
/// BatchNorm in torchvision (`bn1.weight`, `bn1.bias`): a torchvision checkpoint maps onto it
/// except for the running statistics, which GroupNorm has none of. The module is model2d::GroupNorm
/// (group_norm.h: the same function, fast in the channels-last layout the network runs in).
GroupNorm make_norm(int64_t channels, int64_t max_groups = 32);

/// The projection shortcut of a residual block (`downsample.0` 1x1 conv with the block's stride,
/// `downsample.1` norm), or nullptr when the block keeps its shape and adds its input directly.
torch::nn::Sequential make_downsample(int64_t in_channels, int64_t out_channels, int64_t stride);

/// torchvision's BasicBlock: conv3x3(stride) - norm - relu - conv3x3 - norm, + shortcut
/// (`downsample.0` 1x1 conv, `downsample.1` norm when the shape changes), relu.
class BasicBlockImpl : public torch::nn::Cloneable<BasicBlockImpl> {
 public:
  BasicBlockImpl(int64_t in_channels, int64_t out_channels, int64_t stride);
  void reset() override;
  torch::Tensor forward(const torch::Tensor& x);

  int64_t in_channels, out_channels, stride;
  ChannelsLastConv2d conv1 = nullptr, conv2 = nullptr;
  GroupNorm bn1 = nullptr, bn2 = nullptr;
  torch::nn::Sequential downsample = nullptr;
};
TORCH_MODULE(BasicBlock);

struct ResNet18Options {
  /// Width of layer1; layers 2-4 double it (torchvision: 64 -> 64/128/256/512).
  TORCH_ARG(int64_t, base_width) = 64;
};

/// Outputs of every encoder block: [B, C_i, H/s_i, W/s_i] for strides 4, 8, 16, 32.
struct EncoderFeatures {
  torch::Tensor layer1, layer2, layer3, layer4;
};

/// ResNet-18 encoder with torchvision's layout and parameter names (`conv1`, `bn1`,
/// `layer1.0.conv1`, ..., `layer4.1.bn2`, `layerN.0.downsample.{0,1}`); no `fc` (not used).
/// Input: [B, 3, H, W] float32 normalised image.
class ResNet18Impl : public torch::nn::Cloneable<ResNet18Impl> {
 public:
  explicit ResNet18Impl(ResNet18Options options = {});
  void reset() override;
  EncoderFeatures forward(const torch::Tensor& image);
  /// Channels of layer1..layer4.
  std::array<int64_t, 4> channels() const;

  ResNet18Options options;
  ChannelsLastConv2d conv1 = nullptr;
  GroupNorm bn1 = nullptr;
  torch::nn::Sequential layer1 = nullptr, layer2 = nullptr, layer3 = nullptr, layer4 = nullptr;
};
TORCH_MODULE(ResNet18);

/// Up-projection block of Laina et al. / Hu et al.: bilinear resize to `size`, then
/// relu( (k x k conv-norm-relu -> 3x3 conv-norm) + (k x k conv-norm) ), k = 5 in both papers.
class UpProjectionImpl : public torch::nn::Cloneable<UpProjectionImpl> {
 public:
  UpProjectionImpl(int64_t in_channels, int64_t out_channels, int64_t kernel = 5);
  void reset() override;
  /// x: [B, in, h, w] -> [B, out, size[0], size[1]] (size = {height, width}).
  torch::Tensor forward(const torch::Tensor& x, std::array<int64_t, 2> size);

  int64_t in_channels, out_channels, kernel;
  ChannelsLastConv2d conv1 = nullptr, conv2 = nullptr, conv_skip = nullptr;
  GroupNorm norm1 = nullptr, norm2 = nullptr, norm_skip = nullptr;
};
TORCH_MODULE(UpProjection);

using Channels4 = std::array<int64_t, 4>;

struct DepthDecoderOptions {
  DepthDecoderOptions(Channels4 encoder_channels, int64_t out_width, int64_t out_height)
      : encoder_channels_(encoder_channels), out_width_(out_width), out_height_(out_height) {}
  TORCH_ARG(Channels4, encoder_channels);
  TORCH_ARG(int64_t, out_width);
  TORCH_ARG(int64_t, out_height);
  /// D: width after the 1x1 conv on layer4 and after each of the four up-projections.
  TORCH_ARG(int64_t, bottleneck_channels) = 256;
  TORCH_ARG(std::vector<int64_t>, up_channels) = std::vector<int64_t>{128, 64, 32, 16};
  /// MFF: channels each encoder block is up-projected to.
  TORCH_ARG(int64_t, mff_channels) = 16;
  /// Kernel of the two large convs of every up-projection (Laina et al., Hu et al.: 5).
  TORCH_ARG(int64_t, up_kernel) = 5;
  /// Kernel of the MFF fusion conv and of the two R convs (Hu et al.: 5).
  TORCH_ARG(int64_t, refine_kernel) = 5;
  /// Width of the two R convs; 0 (Hu et al.): the θ width up_channels.back() + 4 * mff_channels.
  /// They run at the output resolution, so at 160x120 two 80-channel 3x3 convs are 2.2 GMAC per
  /// image, 40% of the decoder.
  TORCH_ARG(int64_t, refine_channels) = 0;
  /// false (Hu et al.): each MFF up-projection resizes its block to the output size first and
  /// convolves there; true: it convolves at the block's own resolution and the 16-channel result
  /// is resized — the same layers at 1/4..1/64 of the cost (the full-resolution 5x5 convs of
  /// 512/256/128/64 input channels are ~15 GMAC at 160x120, more than the rest of the stage).
  TORCH_ARG(bool, mff_at_block_resolution) = false;
};

struct DepthOutput {
  torch::Tensor depth;  // [B, 1, out_h, out_w] metres
  torch::Tensor theta;  // [B, up_channels.back() + 4 * mff_channels, out_h, out_w] = concat(D, MFF)
};

/// Depth decoder of Hu et al. 2019 (D + MFF + R). D: 1x1 conv-norm-relu on layer4, four
/// up-projections to out/8, out/4, out/2, out. MFF: each encoder block up-projected to
/// mff_channels at the output size, concatenated, 5x5 conv-norm-relu. R: concat(D, MFF) -> two
/// 5x5 conv-norm-relu (refine_channels wide) -> 5x5 conv -> 1 channel. θ = concat(D, MFF).
class DepthDecoderImpl : public torch::nn::Cloneable<DepthDecoderImpl> {
 public:
  explicit DepthDecoderImpl(DepthDecoderOptions options);
  void reset() override;
  DepthOutput forward(const EncoderFeatures& features);
  int64_t theta_channels() const;

  DepthDecoderOptions options;
  ChannelsLastConv2d d_conv = nullptr;
  GroupNorm d_norm = nullptr;
  torch::nn::ModuleList d_up = nullptr, mff_up = nullptr;
  ChannelsLastConv2d mff_conv = nullptr, r_conv1 = nullptr, r_conv2 = nullptr, r_out = nullptr;
  GroupNorm mff_norm = nullptr, r_norm1 = nullptr, r_norm2 = nullptr;
};
TORCH_MODULE(DepthDecoder);

}  // namespace p3d::model2d
