// SPDX-License-Identifier: MIT
// Operations on SparseTensor, all batched and differentiable in features and weights
// (custom autograd functions for the convolutions and poolings, LibTorch ops elsewhere).
//
// Coordinate conventions, with p = (k - 1) / 2 (integer division) for a kernel of size k and
// kernel offsets d - p, d in [0, k)^3, kernel index dx*k*k + dy*k + dz:
//
//   conv3d, stride S, input stride s:  output coordinates floor(c / (S s)) * (S s) of the input
//     coordinates (the input set itself for S = 1);
//       out[c] = bias + sum_d x[c + (d - p) s] W[d]
//     which equals dense conv3d(kernel k, stride S, padding p) on the dense view (index c / s),
//     evaluated on the active output sites. Missing inputs count as zero.
//   conv_transpose3d, stride S, input stride s, output stride s' = s / S:
//       out[c] = bias + sum_d x[c - (d - p) s'] W[d]
//     i.e. input voxel c scatters to c + (d - p) s', which equals dense conv_transpose3d(kernel k,
//     stride S, padding p) on the active output sites: kernel 4 / stride 2 is ConvTranspose 4/2/1,
//     kernel 2 / stride 2 writes the 8 children. With the same k and S it is exactly the adjoint
//     of conv3d (the same kernel map, read the other way).
//     Output coordinates: `target` when given, else the finer set this tensor's set was
//     downsampled from (U-Net skips), else (S = 2) the 8 children of every voxel.
//   generative_conv_transpose3d: the same sum onto all coordinates c + (d - p) s' of every input
//     voxel (the full support of dense conv_transpose3d; SG-NN style growth).
//   max/avg pooling: the windows of conv3d (kernel k, stride S, padding p) over the active inputs
//     (max: dense max_pool3d with empty voxels at -inf; avg: the mean of the active inputs).
//
// Weights are [K = k^3, C_in, C_out] in the feature dtype; weight_from_dense() converts dense
// conv3d weights [C_out, C_in, k, k, k] and weight_from_dense_transposed() dense
// conv_transpose3d weights [C_in, C_out, k, k, k].
#pragma once

#include <ATen/ATen.h>
#include <torch/arg.h>

#include <string>
#include <vector>

#include "sparse/sparse_tensor.h"

namespace p3d::sparse {

/// Formulation of the convolutions' feature products. kFused (output-stationary implicit GEMM):
/// every output row is the product of its K gathered neighbour rows [K*C_in] with the stacked
/// weights [K*C_in, C_out], missing neighbours counting as zero rows (no scatter, no atomics,
/// but arithmetic on the missing ones). kPerOffset: per kernel offset, gather the n_k active
/// pairs, multiply, scatter-add (only active pairs; the pairs of one offset never collide).
/// kAuto picks per product by the kernel map's fill ratio (and the backend). With kSimd the
/// weight gradient always runs over the active pairs only.
enum class ConvAlgorithm { kAuto, kFused, kPerOffset };

/// Who does the arithmetic. kBlas: gathered row blocks multiplied by at::mm (OpenBLAS); the
/// reference. kSimd: register-tiled kernels that read the input rows through the kernel map with
/// no gathered copy (sparse/conv_kernels.h), compiled for several instruction sets and run on
/// the best one this CPU has (simd_target()). kAuto: kSimd, except on a CPU with none of the
/// vector targets, where it takes kBlas unless a target was set by name. Both give the same
/// values up to summation order. (A device backend would be picked the same way, from the
/// tensors' device, behind the same API.)
enum class ConvBackend { kAuto, kBlas, kSimd };

/// Instruction sets ("targets") of ConvBackend::kSimd (and of RoIAlign's channel loops,
/// simd_axpy()) that this build and CPU run, best first,
/// e.g. {"avx512", "avx2", "sse4", "scalar"} on an x86-64 CPU with AVX-512, {"neon", "scalar"}
/// on ARM. The last one is the scalar fallback, which always runs.
std::vector<std::string> simd_targets();

/// The target ConvBackend::kSimd runs now: the best one, or the one set by set_simd_target() or
/// (before any set_simd_target() call) by the environment variable P3D_SIMD_TARGET, read on
/// first use. An unknown or unsupported name in P3D_SIMD_TARGET is an error at that first use.
std::string simd_target();

/// Runs ConvBackend::kSimd on `name` (one of simd_targets(), case-insensitive) from now on, in
/// the whole process; "" goes back to the best target. Meant for tests and benchmarks (e.g. the
/// AVX2 code on an AVX-512 machine); not while convolutions run on other threads.
///   set_simd_target("avx2");  // ... measure ...;  set_simd_target("");
void set_simd_target(const std::string& name);

/// y[0, n) += a * x[0, n) in float on the current SIMD target (simd_target(), so
/// P3D_SIMD_TARGET and set_simd_target() choose it too): the channel loop of the 2D stage's
/// RoIAlign, which thus runs and is tested on every target as the convolutions are. The pointer
/// is valid until the next set_simd_target().
using AxpyKernel = void (*)(float* y, const float* x, float a, int64_t n);
AxpyKernel simd_axpy();

/// Reduced-precision inference: while a guard lives on a thread, the convolutions on that thread
/// that record no gradient (no grad mode, or no input requiring one) and take the register-tiled
/// output-stationary path (ConvBackend::kSimd, ConvAlgorithm::kFused or kAuto on a dense map,
/// float features, C_out > 1) round their features and weights to bfloat16 and accumulate in
/// float, with the CPU's bf16 dot products (bf16_inference_available()): half the instructions
/// and half the gathered bytes of the float kernel, ~3 significant digits per product. Elsewhere
/// (training, other paths, CPUs without the instructions) nothing changes. A guard sets the
/// request to `enabled` for its lifetime and restores the one before it.
///   { sparse::Bf16InferenceGuard bf16; out = model(x); }
class Bf16InferenceGuard {
 public:
  explicit Bf16InferenceGuard(bool enabled = true);
  ~Bf16InferenceGuard();
  Bf16InferenceGuard(const Bf16InferenceGuard&) = delete;
  Bf16InferenceGuard& operator=(const Bf16InferenceGuard&) = delete;

 private:
  bool previous_;
};

/// Whether this thread is inside an enabled Bf16InferenceGuard.
bool bf16_inference_requested();

/// Whether this CPU and the current SIMD target (set_simd_target) have the bf16 dot products
/// (x86-64 AVX512_BF16: AMD Zen 4 and later, Intel Cooper Lake, Sapphire Rapids and later).
bool bf16_inference_available();

struct ConvOptions {
  /* implicit */ ConvOptions(int64_t kernel_size = 3) : kernel_size_(kernel_size) {}
  TORCH_ARG(int64_t, kernel_size);
  TORCH_ARG(int64_t, stride) = 1;
  TORCH_ARG(ConvAlgorithm, algorithm) = ConvAlgorithm::kAuto;
  TORCH_ARG(ConvBackend, backend) = ConvBackend::kAuto;
};

/// Sparse convolution. weight [k^3, C_in, C_out], bias [C_out] or undefined.
SparseTensor conv3d(const SparseTensor& x, const at::Tensor& weight, const at::Tensor& bias,
                    const ConvOptions& options);

/// Transposed convolution onto `target` (stride x.stride() / S) or the generated set (see above).
SparseTensor conv_transpose3d(const SparseTensor& x, const at::Tensor& weight,
                              const at::Tensor& bias, const ConvOptions& options,
                              const CoordinateSetPtr& target = nullptr);

/// Generative transposed convolution: output = every coordinate the kernel reaches; with
/// `region` (bool [B, X, Y, Z] at the output stride, see expand_coordinates) only those inside
/// it: the same as pruning the full output to the region, without computing what is dropped.
SparseTensor generative_conv_transpose3d(const SparseTensor& x, const at::Tensor& weight,
                                         const at::Tensor& bias, const ConvOptions& options,
                                         const at::Tensor& region = {});

/// Features of a convolution given a kernel map (what the three ops above call):
/// features [n_in, C_in], weight [K, C_in, C_out] -> [n_out, C_out]. Differentiable in both.
at::Tensor conv_features(const at::Tensor& features, const at::Tensor& weight,
                         const KernelMapPtr& map, ConvAlgorithm algorithm = ConvAlgorithm::kAuto,
                         ConvBackend backend = ConvBackend::kAuto);

/// [C_out, C_in, k, k, k] -> [k^3, C_in, C_out].
at::Tensor weight_from_dense(const at::Tensor& w);
/// [C_in, C_out, k, k, k] -> [k^3, C_in, C_out].
at::Tensor weight_from_dense_transposed(const at::Tensor& w);

/// The voxels where mask ([N] bool) is true; new coordinate set, same manager and stride.
SparseTensor prune(const SparseTensor& x, const at::Tensor& mask);

/// Channel concatenation over the union of both coordinate sets (same stride): [N_u, C_a + C_b],
/// rows of a first, features missing on one side are zero.
SparseTensor cat(const SparseTensor& a, const SparseTensor& b);
/// Sum over the union of both coordinate sets (same stride and channels; missing = zero).
SparseTensor add(const SparseTensor& a, const SparseTensor& b);

/// Batch norm over all voxels of all batch items (at::batch_norm on the features).
SparseTensor batch_norm(const SparseTensor& x, const at::Tensor& weight, const at::Tensor& bias,
                        const at::Tensor& running_mean, const at::Tensor& running_var,
                        bool training, double momentum = 0.1, double eps = 1e-5);
/// Instance norm: per batch item and channel, over that item's voxels (biased variance);
/// weight/bias [C] or undefined. At inference on one batch item: the fused pass of
/// instance_norm_relu (without residual and ReLU).
SparseTensor instance_norm(const SparseTensor& x, const at::Tensor& weight = {},
                           const at::Tensor& bias = {}, double eps = 1e-5);
/// relu(instance_norm(x, weight, bias, eps) + residual): `residual` [N, C] features on x's set,
/// or undefined for none. Without a gradient to record (no grad mode, or no input requiring one)
/// and with one batch item, the norm, the sum and the ReLU are one pass over the features after
/// one pass of statistics (sum and sum of squares in double, over fixed row blocks: the same
/// result for any number of threads); otherwise the composition of the ATen ops.
SparseTensor instance_norm_relu(const SparseTensor& x, const at::Tensor& weight, const at::Tensor& bias,
                                double eps, const at::Tensor& residual = {});

SparseTensor relu(const SparseTensor& x);
SparseTensor leaky_relu(const SparseTensor& x, double negative_slope = 0.01);
SparseTensor sigmoid(const SparseTensor& x);
/// Any feature-wise function f([N, C]) -> [N, C'].
template <class F>
SparseTensor map_features(const SparseTensor& x, F&& f) {
  return x.with_features(f(x.features()));
}

/// Max pooling (kernel k, stride S; output set as conv3d's).
SparseTensor max_pool3d(const SparseTensor& x, int64_t kernel_size, int64_t stride);
/// Average over the active inputs of each window.
SparseTensor avg_pool3d(const SparseTensor& x, int64_t kernel_size, int64_t stride);

}  // namespace p3d::sparse
