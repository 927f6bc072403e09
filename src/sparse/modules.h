// SPDX-License-Identifier: MIT
// LibTorch modules around the functional sparse ops of sparse/ops.h, for the 3D network: each
// holds its parameters (registered by name, so they save, load, clone and move like those of
// torch::nn modules) and calls the functional op with them. Tensors carry the device; the
// modules' parameters must be on the features' device (the ops check it).
//
//   SparseConv3d conv(SparseConv3dOptions(16, 32, 3).stride(2));
//   SparseTensor y = conv(x);            // == conv3d(x, conv->weight, conv->bias, {3, 2})
#pragma once

#include <torch/arg.h>
#include <torch/nn/cloneable.h>
#include <torch/nn/module.h>
#include <torch/nn/pimpl.h>

#include <ostream>

#include "sparse/ops.h"
#include "sparse/sparse_tensor.h"

namespace p3d::sparse {

/// Options of the three convolution modules. Weight [k^3, in_channels, out_channels] (the
/// functional ops' layout), bias [out_channels].
struct SparseConvOptions {
  SparseConvOptions(int64_t in_channels, int64_t out_channels, int64_t kernel_size)
      : in_channels_(in_channels), out_channels_(out_channels), kernel_size_(kernel_size) {}
  /// The functional ops' options with these values.
  ConvOptions conv_options() const {
    return ConvOptions(kernel_size_).stride(stride_).algorithm(algorithm_).backend(backend_);
  }
  TORCH_ARG(int64_t, in_channels);
  TORCH_ARG(int64_t, out_channels);
  TORCH_ARG(int64_t, kernel_size);
  /// Convolution: output stride = input stride * stride; transposed: input stride / stride.
  TORCH_ARG(int64_t, stride) = 1;
  TORCH_ARG(bool, bias) = true;
  TORCH_ARG(ConvAlgorithm, algorithm) = ConvAlgorithm::kAuto;
  TORCH_ARG(ConvBackend, backend) = ConvBackend::kAuto;
};
using SparseConv3dOptions = SparseConvOptions;
using SparseConvTranspose3dOptions = SparseConvOptions;
using SparseGenerativeConvTranspose3dOptions = SparseConvOptions;

namespace detail {
/// Shared parameters of the convolution modules. Kaiming-normal weights (He et al. 2015: normal
/// with std sqrt(2 / fan_in), the ReLU gain) with fan_in = in_channels * k^3 / stride^3 for the
/// transposed ones (the inputs that reach one output) and in_channels * k^3 otherwise; zero bias.
class SparseConvBase {
 public:
  explicit SparseConvBase(SparseConvOptions options) : options(std::move(options)) {}
  SparseConvOptions options;
  at::Tensor weight;  ///< [k^3, in_channels, out_channels]
  at::Tensor bias;    ///< [out_channels], undefined without bias

 protected:
  void register_conv_parameters(torch::nn::Module& self, bool transposed);
  void reset_conv_parameters(bool transposed);
  void check_input(const SparseTensor& x, const char* name) const;
  void print_conv(std::ostream& stream, const char* name) const;
};
}  // namespace detail

/// Sparse convolution (sparse/ops.h conv3d).
class SparseConv3dImpl : public torch::nn::Cloneable<SparseConv3dImpl>, public detail::SparseConvBase {
 public:
  explicit SparseConv3dImpl(SparseConv3dOptions options);
  void reset() override;
  /// Draws new parameters (Kaiming-normal weight, zero bias).
  void reset_parameters();
  SparseTensor forward(const SparseTensor& x);
  void pretty_print(std::ostream& stream) const override;
};
TORCH_MODULE(SparseConv3d);

/// Transposed convolution (sparse/ops.h conv_transpose3d) onto `target` when given, else onto the
/// set x was downsampled from, else (stride 2) the generated children.
class SparseConvTranspose3dImpl : public torch::nn::Cloneable<SparseConvTranspose3dImpl>,
                                  public detail::SparseConvBase {
 public:
  explicit SparseConvTranspose3dImpl(SparseConvTranspose3dOptions options);
  void reset() override;
  void reset_parameters();
  SparseTensor forward(const SparseTensor& x, const CoordinateSetPtr& target = nullptr);
  void pretty_print(std::ostream& stream) const override;
};
TORCH_MODULE(SparseConvTranspose3d);

/// Generative transposed convolution (sparse/ops.h generative_conv_transpose3d): the output holds
/// every coordinate the kernel reaches from the input voxels.
class SparseGenerativeConvTranspose3dImpl
    : public torch::nn::Cloneable<SparseGenerativeConvTranspose3dImpl>,
      public detail::SparseConvBase {
 public:
  explicit SparseGenerativeConvTranspose3dImpl(SparseGenerativeConvTranspose3dOptions options);
  void reset() override;
  void reset_parameters();
  /// `region`: see generative_conv_transpose3d.
  SparseTensor forward(const SparseTensor& x, const at::Tensor& region = {});
  void pretty_print(std::ostream& stream) const override;
};
TORCH_MODULE(SparseGenerativeConvTranspose3d);

struct SparseBatchNormOptions {
  /* implicit */ SparseBatchNormOptions(int64_t num_features) : num_features_(num_features) {}
  TORCH_ARG(int64_t, num_features);
  TORCH_ARG(double, eps) = 1e-5;
  /// Weight of the current batch in the running statistics (torch::nn::BatchNorm's momentum).
  TORCH_ARG(double, momentum) = 0.1;
  TORCH_ARG(bool, affine) = true;
};

/// Batch norm over all voxels of all batch items (sparse/ops.h batch_norm), with running
/// statistics: batch statistics in train(), the running ones in eval(). Parameters `weight`
/// (ones) and `bias` (zeros) when affine; buffers `running_mean`, `running_var`,
/// `num_batches_tracked` (the names of torch::nn::BatchNorm).
class SparseBatchNormImpl : public torch::nn::Cloneable<SparseBatchNormImpl> {
 public:
  explicit SparseBatchNormImpl(SparseBatchNormOptions options);
  void reset() override;
  /// Ones/zeros for weight/bias, running statistics back to mean 0, variance 1.
  void reset_parameters();
  SparseTensor forward(const SparseTensor& x);
  void pretty_print(std::ostream& stream) const override;

  SparseBatchNormOptions options;
  at::Tensor weight, bias;                                       ///< [C] when affine
  at::Tensor running_mean, running_var, num_batches_tracked;     ///< [C], [C], scalar int64
};
TORCH_MODULE(SparseBatchNorm);

struct SparseInstanceNormOptions {
  /* implicit */ SparseInstanceNormOptions(int64_t num_features) : num_features_(num_features) {}
  TORCH_ARG(int64_t, num_features);
  TORCH_ARG(double, eps) = 1e-5;
  /// torch::nn::InstanceNorm's default is false; the 3D network's decoders use true.
  TORCH_ARG(bool, affine) = false;
};

/// Instance norm per batch item and channel over that item's voxels (sparse/ops.h
/// instance_norm); no running statistics (the same in train and eval). Parameters `weight`
/// (ones) and `bias` (zeros) when affine.
class SparseInstanceNormImpl : public torch::nn::Cloneable<SparseInstanceNormImpl> {
 public:
  explicit SparseInstanceNormImpl(SparseInstanceNormOptions options);
  void reset() override;
  void reset_parameters();
  SparseTensor forward(const SparseTensor& x);
  /// relu(forward(x) + residual) (residual: features on x's set, or undefined), fused into one
  /// pass at inference (sparse/ops.h instance_norm_relu).
  SparseTensor forward_relu(const SparseTensor& x, const SparseTensor& residual = {});
  void pretty_print(std::ostream& stream) const override;

  SparseInstanceNormOptions options;
  at::Tensor weight, bias;  ///< [C] when affine
};
TORCH_MODULE(SparseInstanceNorm);

}  // namespace p3d::sparse
