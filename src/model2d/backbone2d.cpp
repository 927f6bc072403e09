// SPDX-License-Identifier: MIT
#include "model2d/backbone2d.h"

#include <torch/nn/functional/activation.h>
#include <torch/nn/functional/upsampling.h>

#include "core/module_state.h"

namespace p3d::model2d {

namespace F = torch::nn::functional;

namespace {

torch::nn::Sequential make_layer(int64_t in, int64_t out, int64_t stride) {
  torch::nn::Sequential layer;
  layer->push_back(BasicBlock(in, out, stride));
  layer->push_back(BasicBlock(out, out, 1));
  return layer;
}

torch::Tensor resize_to(const torch::Tensor& x, std::array<int64_t, 2> size) {
  if (x.size(2) == size[0] && x.size(3) == size[1]) return x;
  return F::interpolate(x, F::InterpolateFuncOptions()
                               .size(std::vector<int64_t>{size[0], size[1]})
                               .mode(torch::kBilinear)
                               .align_corners(false));
}

}  // namespace

GroupNorm make_norm(int64_t channels, int64_t max_groups) {
  int64_t groups = std::min(channels, max_groups);
  while (channels % groups != 0) --groups;
  return GroupNorm(torch::nn::GroupNormOptions(groups, channels));
}

torch::nn::Sequential make_downsample(int64_t in_channels, int64_t out_channels, int64_t stride) {
  if (stride == 1 && in_channels == out_channels) return nullptr;
  torch::nn::Sequential ds;
  ds->push_back(make_conv(in_channels, out_channels, 1, stride));
  ds->push_back(make_norm(out_channels));
  return ds;
}

BasicBlockImpl::BasicBlockImpl(int64_t in_channels_, int64_t out_channels_, int64_t stride_)
    : in_channels(in_channels_), out_channels(out_channels_), stride(stride_) {
  reset();
}

void BasicBlockImpl::reset() {
  conv1 = register_module("conv1", make_conv(in_channels, out_channels, 3, stride));
  bn1 = register_module("bn1", make_norm(out_channels));
  conv2 = register_module("conv2", make_conv(out_channels, out_channels, 3));
  bn2 = register_module("bn2", make_norm(out_channels));
  if (auto ds = make_downsample(in_channels, out_channels, stride)) downsample = register_module("downsample", ds);
  // Zero-initialised last norm of each residual branch: every block starts as the identity,
  // which makes from-scratch training markedly more stable (Goyal et al. 2017).
  torch::NoGradGuard no_grad;
  bn2->weight.zero_();
}

torch::Tensor BasicBlockImpl::forward(const torch::Tensor& x) {
  // In-place relu/add on fresh norm outputs: GroupNorm's backward needs its input, not its output.
  torch::Tensor y = bn1(conv1(x)).relu_();
  y = bn2(conv2(y));
  return y.add_(downsample ? downsample->forward(x) : x).relu_();
}

ResNet18Impl::ResNet18Impl(ResNet18Options options_) : options(options_) { reset(); }

void ResNet18Impl::reset() {
  const int64_t w = options.base_width();
  TORCH_CHECK(w > 0, "ResNet18: base_width must be positive, got ", w);
  conv1 = register_module("conv1", make_conv(3, w, 7, 2));
  bn1 = register_module("bn1", make_norm(w));
  layer1 = register_module("layer1", make_layer(w, w, 1));
  layer2 = register_module("layer2", make_layer(w, 2 * w, 2));
  layer3 = register_module("layer3", make_layer(2 * w, 4 * w, 2));
  layer4 = register_module("layer4", make_layer(4 * w, 8 * w, 2));
  if (SkipParameterInit::active()) return;  // the weights come from a file
  for (auto& m : modules(/*include_self=*/false))
    if (auto* c = m->as<torch::nn::Conv2d>())
      torch::nn::init::kaiming_normal_(c->weight, 0.0, torch::kFanOut, torch::kReLU);
}

std::array<int64_t, 4> ResNet18Impl::channels() const {
  const int64_t w = options.base_width();
  return {w, 2 * w, 4 * w, 8 * w};
}

EncoderFeatures ResNet18Impl::forward(const torch::Tensor& image) {
  TORCH_CHECK(image.dim() == 4 && image.size(1) == 3, "ResNet18: expected [B, 3, H, W], got ", image.sizes());
  // Channels-last (NHWC) activations from here on, through the decoder and the detection heads:
  // oneDNN then convolves without reordering every input and output, and LibTorch 1.13's
  // max-pool and bilinear resize are 10-30x faster in it than in NCHW (GroupNorm: group_norm.h).
  torch::Tensor x = bn1(conv1(image.contiguous(at::MemoryFormat::ChannelsLast))).relu_();
  x = F::max_pool2d(x, F::MaxPool2dFuncOptions(3).stride(2).padding(1));
  EncoderFeatures f;
  f.layer1 = layer1->forward(x);
  f.layer2 = layer2->forward(f.layer1);
  f.layer3 = layer3->forward(f.layer2);
  f.layer4 = layer4->forward(f.layer3);
  return f;
}

UpProjectionImpl::UpProjectionImpl(int64_t in_channels_, int64_t out_channels_, int64_t kernel_)
    : in_channels(in_channels_), out_channels(out_channels_), kernel(kernel_) {
  reset();
}

void UpProjectionImpl::reset() {
  TORCH_CHECK(kernel % 2 == 1 && kernel > 0, "UpProjection: kernel must be odd and positive, got ", kernel);
  conv1 = register_module("conv1", make_conv(in_channels, out_channels, kernel));
  norm1 = register_module("norm1", make_norm(out_channels));
  conv2 = register_module("conv2", make_conv(out_channels, out_channels, 3));
  norm2 = register_module("norm2", make_norm(out_channels));
  conv_skip = register_module("conv_skip", make_conv(in_channels, out_channels, kernel));
  norm_skip = register_module("norm_skip", make_norm(out_channels));
}

torch::Tensor UpProjectionImpl::forward(const torch::Tensor& x, std::array<int64_t, 2> size) {
  const torch::Tensor up = resize_to(x, size);
  torch::Tensor a = norm2(conv2(norm1(conv1(up)).relu_()));
  return a.add_(norm_skip(conv_skip(up))).relu_();
}

DepthDecoderImpl::DepthDecoderImpl(DepthDecoderOptions options_) : options(std::move(options_)) { reset(); }

void DepthDecoderImpl::reset() {
  const auto& enc = options.encoder_channels();
  const auto& up = options.up_channels();
  TORCH_CHECK(up.size() == 4, "DepthDecoder: up_channels needs 4 entries, got ", up.size());
  const int64_t b = options.bottleneck_channels(), m = options.mff_channels();
  d_conv = register_module("d_conv", make_conv(enc[3], b, 1));
  d_norm = register_module("d_norm", make_norm(b));
  d_up = register_module("d_up", torch::nn::ModuleList());
  int64_t in = b;
  const int64_t uk = options.up_kernel();
  for (int64_t c : up) {
    d_up->push_back(UpProjection(in, c, uk));
    in = c;
  }
  mff_up = register_module("mff_up", torch::nn::ModuleList());
  for (int64_t c : enc) mff_up->push_back(UpProjection(c, m, uk));
  const int64_t k = options.refine_kernel();
  TORCH_CHECK(k % 2 == 1 && k > 0, "DepthDecoder: refine_kernel must be odd and positive, got ", k);
  mff_conv = register_module("mff_conv", make_conv(4 * m, 4 * m, k));
  mff_norm = register_module("mff_norm", make_norm(4 * m));
  const int64_t t = theta_channels();
  const int64_t r = options.refine_channels() > 0 ? options.refine_channels() : t;
  r_conv1 = register_module("r_conv1", make_conv(t, r, k));
  r_norm1 = register_module("r_norm1", make_norm(r));
  r_conv2 = register_module("r_conv2", make_conv(r, r, k));
  r_norm2 = register_module("r_norm2", make_norm(r));
  r_out = register_module("r_out", make_conv(r, 1, k, 1, /*bias=*/true));
}

int64_t DepthDecoderImpl::theta_channels() const {
  return options.up_channels().back() + 4 * options.mff_channels();
}

DepthOutput DepthDecoderImpl::forward(const EncoderFeatures& f) {
  const int64_t H = options.out_height(), W = options.out_width();
  torch::Tensor d = d_norm(d_conv(f.layer4)).relu_();
  for (size_t i = 0; i < d_up->size(); ++i) {
    const int64_t div = int64_t{1} << (d_up->size() - 1 - i);  // out/8, out/4, out/2, out
    d = d_up[i]->as<UpProjectionImpl>()->forward(d, {(H + div - 1) / div, (W + div - 1) / div});
  }
  d = resize_to(d, {H, W});
  const torch::Tensor* blocks[4] = {&f.layer1, &f.layer2, &f.layer3, &f.layer4};
  std::vector<torch::Tensor> parts;
  for (size_t i = 0; i < 4; ++i) {
    const torch::Tensor& x = *blocks[i];
    auto* up = mff_up[i]->as<UpProjectionImpl>();
    parts.push_back(options.mff_at_block_resolution() ? resize_to(up->forward(x, {x.size(2), x.size(3)}), {H, W})
                                                      : up->forward(x, {H, W}));
  }
  const torch::Tensor mff = mff_norm(mff_conv(torch::cat(parts, 1))).relu_();
  DepthOutput out;
  out.theta = torch::cat({d, mff}, 1);
  torch::Tensor r = r_norm1(r_conv1(out.theta)).relu_();
  r = r_norm2(r_conv2(r)).relu_();
  out.depth = r_out(r);
  return out;
}

}  // namespace p3d::model2d
