// SPDX-License-Identifier: MIT
#include "model2d/conv2d.h"

#include <ATen/Context.h>
#include <torch/csrc/autograd/grad_mode.h>
#include <torch/nn/modules/utils.h>

#include "core/module_state.h"

namespace p3d::model2d {

namespace {
void store_channels_last(torch::Tensor& weight) {
  torch::NoGradGuard no_grad;
  weight.set_data(weight.contiguous(at::MemoryFormat::ChannelsLast));
}
}  // namespace

// Under SkipParameterInit the base is built as a 1x1 convolution of one channel, so its
// constructor's random initialisation (kaiming_uniform_ of every weight: ~0.3 s for the cpu 2D
// stage's 11M) draws one number instead; the real options and uninitialised channels-last tensors
// then take its place. Otherwise the base is built as before: same draws, same weights.
torch::nn::Conv2dOptions ChannelsLastConv2dImpl::base_options(const torch::nn::Conv2dOptions& options) {
  if (!SkipParameterInit::active()) return options;
  return torch::nn::Conv2dOptions(1, 1, 1).bias(options.bias());
}

ChannelsLastConv2dImpl::ChannelsLastConv2dImpl(torch::nn::Conv2dOptions options_)
    : torch::nn::Conv2dImpl(base_options(options_)) {
  if (!SkipParameterInit::active()) {
    store_channels_last(weight);  // the base constructor ran the base reset()
    return;
  }
  TORCH_CHECK(c10::get_if<torch::enumtype::kZeros>(&options_.padding_mode()) &&
                  c10::get_if<torch::ExpandingArray<2>>(&options_.padding()),
              "ChannelsLastConv2d: zero padding of explicit size only");
  TORCH_CHECK(options_.in_channels() % options_.groups() == 0 && options_.out_channels() % options_.groups() == 0,
              "ChannelsLastConv2d: channels must be divisible by groups");
  options = torch::nn::detail::ConvNdOptions<2>(options_.in_channels(), options_.out_channels(), options_.kernel_size())
                .stride(options_.stride())
                .padding(options_.padding())
                .dilation(options_.dilation())
                .transposed(false)
                .output_padding(0)
                .groups(options_.groups())
                .bias(options_.bias())
                .padding_mode(options_.padding_mode());
  _reversed_padding_repeated_twice =
      torch::nn::modules::utils::_reverse_repeat_vector(*c10::get_if<torch::ExpandingArray<2>>(&options.padding()), 2);
  torch::NoGradGuard no_grad;
  const auto& k = *options.kernel_size();
  weight.set_data(torch::empty({options.out_channels(), options.in_channels() / options.groups(), k[0], k[1]},
                               torch::TensorOptions().memory_format(at::MemoryFormat::ChannelsLast)));
  if (options.bias()) bias.set_data(torch::empty({options.out_channels()}));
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
