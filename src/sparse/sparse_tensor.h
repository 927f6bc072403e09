// SPDX-License-Identifier: MIT
// SparseTensor and its coordinate manager.
//
// Conventions (shared by every op in sparse/ops.h):
//   - Coordinates are int32 rows (batch, x, y, z) in voxels of the finest grid. A tensor of stride
//     s has all spatial coordinates multiple of s (MinkowskiEngine's convention), so tensors of
//     different levels live in one frame and a voxel at stride s covers [c, c + s) on each axis.
//   - Dense views index a voxel by (coordinate - origin) / stride: `to_dense` with origin o and
//     stride s puts coordinate c at index (c - o) / s. Batch items never interact.
//   - Features: [N, C], float32 or float64, row i belongs to coordinate row i.
//   - Device: the features' device. Only the CPU path exists so far; ops check for it. Coordinates
//     and kernel maps are always on the CPU; a CUDA path would keep this API.
#pragma once

#include <ATen/ATen.h>

#include <array>
#include <map>
#include <memory>
#include <mutex>
#include <tuple>

#include "sparse/coordinate_map.h"

namespace p3d::sparse {

/// Caches coordinate sets derived from others (strided, expanded) and the kernel maps between
/// them, so that layers sharing strides reuse them. One manager per input (per forward pass);
/// every SparseTensor derived from an input shares its manager. Thread-safe.
class CoordinateManager {
 public:
  /// floor(c / (s * factor)) * (s * factor) of `in` (cached). Remembers `in` as the parent of
  /// the result, for transposed convolutions back to stride s.
  CoordinateSetPtr downsample(const CoordinateSetPtr& in, int64_t factor);
  /// The support of a transposed convolution (see expand_coordinates), cached; restricted to a
  /// region (not cached) when `region` is given.
  CoordinateSetPtr expand(const CoordinateSetPtr& in, int64_t kernel_size, int64_t factor,
                          const at::Tensor& region = {});
  /// The finer set that `coarse` was downsampled from with `factor`, or nullptr.
  CoordinateSetPtr parent(const CoordinateSetPtr& coarse, int64_t factor) const;
  /// Kernel map of a convolution (transposed = false: input = output + offset * in->stride) or
  /// of a transposed convolution (input = output - offset * out->stride), cached by
  /// (in, out, kernel size, transposed).
  KernelMapPtr kernel_map(const CoordinateSetPtr& in, const CoordinateSetPtr& out,
                          int64_t kernel_size, bool transposed);
  /// Number of cached kernel maps and their bytes.
  int64_t cached_kernel_maps() const;
  int64_t kernel_map_bytes() const;

 private:
  mutable std::mutex mutex_;
  std::map<std::pair<int64_t, int64_t>, CoordinateSetPtr> downsampled_;
  std::map<std::pair<int64_t, int64_t>, CoordinateSetPtr> parents_;
  std::map<std::tuple<int64_t, int64_t, int64_t>, CoordinateSetPtr> expanded_;
  std::map<std::tuple<int64_t, int64_t, int64_t, bool>, KernelMapPtr> maps_;
};
using ManagerPtr = std::shared_ptr<CoordinateManager>;

/// A batch of sparse voxel grids: unique coordinates + features + stride + manager.
class SparseTensor {
 public:
  SparseTensor() = default;
  /// features [N, C] float (CPU), coords.size() == N; manager nullptr makes a new one.
  SparseTensor(at::Tensor features, CoordinateSetPtr coords, ManagerPtr manager = nullptr);

  /// From unique coordinates [N, 4] int32/int64 (batch, x, y, z), multiples of `stride`, and
  /// features [N, C]. Throws on duplicates (use quantize() for raw points).
  static SparseTensor from_coordinates(const at::Tensor& coords, at::Tensor features,
                                       int64_t stride = 1, ManagerPtr manager = nullptr);

  const at::Tensor& features() const { return features_; }
  /// [N, 4] int32 (batch, x, y, z).
  const at::Tensor& coordinates() const { return coords_->coords; }
  const CoordinateSetPtr& coordinate_set() const { return coords_; }
  const ManagerPtr& manager() const { return manager_; }
  int64_t stride() const { return coords_->stride; }
  int64_t size() const { return coords_->size(); }
  int64_t channels() const { return features_.size(1); }
  c10::Device device() const { return features_.device(); }
  bool defined() const { return coords_ != nullptr; }
  /// Same coordinates and manager, other features ([N, C'] ).
  SparseTensor with_features(at::Tensor features) const;

 private:
  at::Tensor features_;
  CoordinateSetPtr coords_;
  ManagerPtr manager_;
};

/// How quantize() resolves several points falling into one voxel.
enum class Quantization {
  kRandom,  ///< one of them, chosen uniformly with the global torch generator (the paper)
  kFirst,   ///< the first in row order
  kMean,    ///< the mean of their features
};

/// Integer voxel coordinates of points: rows (batch[i], floor(p_i / voxel_size)).
///   points [N, 3] float, batch [N] integer; returns [N, 4] int32.
at::Tensor voxelize_points(const at::Tensor& points, const at::Tensor& batch, double voxel_size);

/// A SparseTensor from coordinates with duplicates ([N, 4] integer, multiples of `stride`) and
/// features [N, C]; unique voxels in order of first occurrence. Differentiable in the features.
SparseTensor quantize(const at::Tensor& coords, const at::Tensor& features, Quantization mode,
                      int64_t stride = 1, ManagerPtr manager = nullptr);

/// Dense [B, C, X, Y, Z] view: voxel c of batch b at index (c - origin) / stride, empty voxels
/// `default_value`. Every voxel must fall inside (checked). Differentiable in the features.
at::Tensor to_dense(const SparseTensor& x, int64_t batch_size, std::array<int64_t, 3> shape,
                    std::array<int64_t, 3> origin = {0, 0, 0}, double default_value = 0.0);

/// The voxels of dense [B, C, X, Y, Z] where mask [B, X, Y, Z] (bool) is true; index i maps to
/// coordinate origin + i * stride. Differentiable in `dense`.
SparseTensor from_dense(const at::Tensor& dense, const at::Tensor& mask, int64_t stride = 1,
                        std::array<int64_t, 3> origin = {0, 0, 0}, ManagerPtr manager = nullptr);

/// Features at query coordinates [M, 4] integer: [M, C] (default_value where absent) and the
/// found mask [M] bool. Differentiable in x's features.
std::pair<at::Tensor, at::Tensor> features_at(const SparseTensor& x, const at::Tensor& query,
                                              double default_value = 0.0);

}  // namespace p3d::sparse
