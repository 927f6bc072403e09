// SPDX-License-Identifier: MIT
#include "model2d/conv2d.h"

#include <ATen/Context.h>
#include <torch/csrc/autograd/grad_mode.h>

namespace p3d::model2d {

namespace {
void store_channels_last(torch::Tensor& weight) {
  torch::NoGradGuard no_grad;
  weight.set_data(weight.contiguous(at::MemoryFormat::ChannelsLast));
}
}  // namespace

ChannelsLastConv2dImpl::ChannelsLastConv2dImpl(torch::nn::Conv2dOptions options_)
    : torch::nn::Conv2dImpl(std::move(options_)) {
  store_channels_last(weight);  // the base constructor ran the base reset()
}

void ChannelsLastConv2dImpl::reset() {
  torch::nn::Conv2dImpl::reset();
  store_channels_last(weight);
}

torch::Tensor ChannelsLastConv2dImpl::forward(const torch::Tensor& x) {
  const auto* padding = c10::get_if<torch::ExpandingArray<2>>(&options.padding());
  const bool single_image_inference = !torch::GradMode::is_enabled() && x.dim() == 4 && x.size(0) == 1 &&
                                      x.scalar_type() == torch::kFloat && x.device().is_cpu() && at::hasMKLDNN();
  if (single_image_inference && padding != nullptr && c10::get_if<torch::enumtype::kZeros>(&options.padding_mode()))
    return at::mkldnn_convolution(x.contiguous(at::MemoryFormat::ChannelsLast), weight, bias, *padding, options.stride(),
                                  options.dilation(), options.groups());
  return torch::nn::Conv2dImpl::forward(x);
}

ChannelsLastConv2d make_conv(int64_t in, int64_t out, int64_t k, int64_t stride, bool bias) {
  return ChannelsLastConv2d(torch::nn::Conv2dOptions(in, out, k).stride(stride).padding(k / 2).bias(bias));
}

}  // namespace p3d::model2d
