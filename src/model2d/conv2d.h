// SPDX-License-Identifier: MIT
#pragma once

#include <torch/nn/modules/conv.h>
#include <torch/nn/pimpl.h>
#include <torch/types.h>

namespace p3d::model2d {

/// torch::nn::Conv2d (same options, parameters and names; `as<torch::nn::Conv2d>()` finds it)
/// for the channels-last network, with two differences that change no value beyond float
/// rounding:
/// - the weight is stored channels-last, so oneDNN does not copy it into that layout on every
///   call (layer4's 512x512x3x3 weights are 9.4 MB each);
/// - built while a SkipParameterInit lives (weights read from a file next), it allocates its
///   tensors without LibTorch's random initialisation;
/// - inference on one image always runs oneDNN. LibTorch 1.13 sends batch-1 3x3 convolutions of
///   at most 20480 input values (layer3/layer4 at 160x120 input) to its im2col + GEMM path,
///   which there takes 4.6 ms instead of 2.0 ms per 512-channel conv.
class ChannelsLastConv2dImpl : public torch::nn::Conv2dImpl {
 public:
  explicit ChannelsLastConv2dImpl(torch::nn::Conv2dOptions options);
  void reset() override;
  torch::Tensor forward(const torch::Tensor& x);

 private:
  static torch::nn::Conv2dOptions base_options(const torch::nn::Conv2dOptions& options);
};
TORCH_MODULE(ChannelsLastConv2d);

/// A k x k convolution with "same" padding (k / 2), the building block of the 2D stage.
ChannelsLastConv2d make_conv(int64_t in, int64_t out, int64_t k, int64_t stride = 1, bool bias = false);

}  // namespace p3d::model2d
