// SPDX-License-Identifier: MIT
#include "sparse/modules.h"

#include <ATen/ATen.h>

#include <cmath>

#include "core/module_state.h"

namespace p3d::sparse {

namespace detail {

void SparseConvBase::register_conv_parameters(torch::nn::Module& self, bool transposed) {
  const SparseConvOptions& o = options;
  TORCH_CHECK(o.in_channels() >= 1 && o.out_channels() >= 1, "sparse: convolution channels must be >= 1, got ",
              o.in_channels(), " -> ", o.out_channels());
  TORCH_CHECK(o.kernel_size() >= 1 && o.kernel_size() <= 7, "sparse: kernel size must be in [1, 7], got ",
              o.kernel_size());
  TORCH_CHECK(o.stride() >= 1, "sparse: stride must be >= 1, got ", o.stride());
  const int64_t K = o.kernel_size() * o.kernel_size() * o.kernel_size();
  weight = self.register_parameter("weight", at::empty({K, o.in_channels(), o.out_channels()}));
  if (o.bias())
    bias = self.register_parameter("bias", at::empty({o.out_channels()}));
  else
    bias = at::Tensor();
  reset_conv_parameters(transposed);
}

void SparseConvBase::reset_conv_parameters(bool transposed) {
  const SparseConvOptions& o = options;
  const double volume = std::pow(static_cast<double>(o.kernel_size()), 3);
  const double reach = transposed ? volume / std::pow(static_cast<double>(o.stride()), 3) : volume;
  const double fan_in = static_cast<double>(o.in_channels()) * std::max(reach, 1.0);
  if (SkipParameterInit::active()) return;  // the weights come from a file
  at::NoGradGuard guard;
  weight.normal_(0.0, std::sqrt(2.0 / fan_in));
  if (bias.defined()) bias.zero_();
}

void SparseConvBase::check_input(const SparseTensor& x, const char* name) const {
  TORCH_CHECK(x.defined(), "sparse: ", name, " of an undefined tensor");
  TORCH_CHECK(x.channels() == options.in_channels(), "sparse: ", name, " has ", options.in_channels(),
              " input channels, the tensor has ", x.channels());
}

void SparseConvBase::print_conv(std::ostream& stream, const char* name) const {
  stream << "p3d::sparse::" << name << "(" << options.in_channels() << ", " << options.out_channels()
         << ", kernel_size=" << options.kernel_size() << ", stride=" << options.stride();
  if (!options.bias()) stream << ", bias=false";
  stream << ")";
}

}  // namespace detail

SparseConv3dImpl::SparseConv3dImpl(SparseConv3dOptions options) : SparseConvBase(std::move(options)) {
  reset();
}
void SparseConv3dImpl::reset() { register_conv_parameters(*this, /*transposed=*/false); }
void SparseConv3dImpl::reset_parameters() { reset_conv_parameters(/*transposed=*/false); }
SparseTensor SparseConv3dImpl::forward(const SparseTensor& x) {
  check_input(x, "SparseConv3d");
  return conv3d(x, weight, bias, options.conv_options());
}
void SparseConv3dImpl::pretty_print(std::ostream& stream) const { print_conv(stream, "SparseConv3d"); }

SparseConvTranspose3dImpl::SparseConvTranspose3dImpl(SparseConvTranspose3dOptions options)
    : SparseConvBase(std::move(options)) {
  reset();
}
void SparseConvTranspose3dImpl::reset() { register_conv_parameters(*this, /*transposed=*/true); }
void SparseConvTranspose3dImpl::reset_parameters() { reset_conv_parameters(/*transposed=*/true); }
SparseTensor SparseConvTranspose3dImpl::forward(const SparseTensor& x, const CoordinateSetPtr& target) {
  check_input(x, "SparseConvTranspose3d");
  return conv_transpose3d(x, weight, bias, options.conv_options(), target);
}
void SparseConvTranspose3dImpl::pretty_print(std::ostream& stream) const {
  print_conv(stream, "SparseConvTranspose3d");
}

SparseGenerativeConvTranspose3dImpl::SparseGenerativeConvTranspose3dImpl(
    SparseGenerativeConvTranspose3dOptions options)
    : SparseConvBase(std::move(options)) {
  reset();
}
void SparseGenerativeConvTranspose3dImpl::reset() { register_conv_parameters(*this, /*transposed=*/true); }
void SparseGenerativeConvTranspose3dImpl::reset_parameters() { reset_conv_parameters(/*transposed=*/true); }
SparseTensor SparseGenerativeConvTranspose3dImpl::forward(const SparseTensor& x, const at::Tensor& region) {
  check_input(x, "SparseGenerativeConvTranspose3d");
  return generative_conv_transpose3d(x, weight, bias, options.conv_options(), region);
}
void SparseGenerativeConvTranspose3dImpl::pretty_print(std::ostream& stream) const {
  print_conv(stream, "SparseGenerativeConvTranspose3d");
}

// ---------------------------------------------------------------------------------------------

namespace {
// The per-channel scale and shift of the norms: parameters `weight` and `bias` [c] when affine.
void register_affine(torch::nn::Module& self, int64_t c, bool affine, at::Tensor& weight, at::Tensor& bias) {
  if (affine) {
    weight = self.register_parameter("weight", at::empty({c}));
    bias = self.register_parameter("bias", at::empty({c}));
  } else {
    weight = bias = at::Tensor();
  }
}
void reset_affine(at::Tensor& weight, at::Tensor& bias) {
  at::NoGradGuard guard;
  if (weight.defined()) weight.fill_(1.0);
  if (bias.defined()) bias.zero_();
}
}  // namespace

SparseBatchNormImpl::SparseBatchNormImpl(SparseBatchNormOptions options) : options(std::move(options)) {
  reset();
}

void SparseBatchNormImpl::reset() {
  const int64_t c = options.num_features();
  TORCH_CHECK(c >= 1, "sparse: batch norm features must be >= 1, got ", c);
  register_affine(*this, c, options.affine(), weight, bias);
  running_mean = register_buffer("running_mean", at::empty({c}));
  running_var = register_buffer("running_var", at::empty({c}));
  num_batches_tracked = register_buffer("num_batches_tracked", at::zeros({}, at::kLong));
  reset_parameters();
}

void SparseBatchNormImpl::reset_parameters() {
  reset_affine(weight, bias);
  at::NoGradGuard guard;
  running_mean.zero_();
  running_var.fill_(1.0);
  num_batches_tracked.zero_();
}

SparseTensor SparseBatchNormImpl::forward(const SparseTensor& x) {
  TORCH_CHECK(x.defined() && x.channels() == options.num_features(), "sparse: batch norm of ",
              options.num_features(), " features applied to ", x.defined() ? x.channels() : 0, " channels");
  if (is_training()) {
    at::NoGradGuard guard;
    num_batches_tracked.add_(1);
  }
  return batch_norm(x, weight, bias, running_mean, running_var, is_training(), options.momentum(),
                    options.eps());
}

void SparseBatchNormImpl::pretty_print(std::ostream& stream) const {
  stream << "p3d::sparse::SparseBatchNorm(" << options.num_features() << ", eps=" << options.eps()
         << ", momentum=" << options.momentum() << ", affine=" << (options.affine() ? "true" : "false") << ")";
}

SparseInstanceNormImpl::SparseInstanceNormImpl(SparseInstanceNormOptions options)
    : options(std::move(options)) {
  reset();
}

void SparseInstanceNormImpl::reset() {
  const int64_t c = options.num_features();
  TORCH_CHECK(c >= 1, "sparse: instance norm features must be >= 1, got ", c);
  register_affine(*this, c, options.affine(), weight, bias);
  reset_parameters();
}

void SparseInstanceNormImpl::reset_parameters() { reset_affine(weight, bias); }

namespace {
void check_norm_input(const SparseInstanceNormOptions& options, const SparseTensor& x) {
  TORCH_CHECK(x.defined() && x.channels() == options.num_features(), "sparse: instance norm of ",
              options.num_features(), " features applied to ", x.defined() ? x.channels() : 0, " channels");
}
}  // namespace

SparseTensor SparseInstanceNormImpl::forward(const SparseTensor& x) {
  check_norm_input(options, x);
  return instance_norm(x, weight, bias, options.eps());
}

SparseTensor SparseInstanceNormImpl::forward_relu(const SparseTensor& x, const SparseTensor& residual) {
  check_norm_input(options, x);
  TORCH_CHECK(!residual.defined() || residual.coordinate_set() == x.coordinate_set(),
              "sparse: instance norm's residual on another coordinate set");
  return instance_norm_relu(x, weight, bias, options.eps(), residual.defined() ? residual.features() : at::Tensor());
}

void SparseInstanceNormImpl::pretty_print(std::ostream& stream) const {
  stream << "p3d::sparse::SparseInstanceNorm(" << options.num_features() << ", eps=" << options.eps()
         << ", affine=" << (options.affine() ? "true" : "false") << ")";
}

}  // namespace p3d::sparse
