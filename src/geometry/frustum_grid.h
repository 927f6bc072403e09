// SPDX-License-Identifier: MIT
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include "geometry/camera.h"

namespace p3d::geometry {

using Index3 = std::array<int64_t, 3>;

/// Parameters of the camera-frustum voxel grid (DESIGN.md, "the frustum grid").
struct FrustumGridOptions {
  /// Intrinsics at the lifting resolution (160x120 for both configs).
  Intrinsics intrinsics;
  /// Edge length of a voxel in metres (0.03 in the paper).
  double voxel_size = 0.03;
  /// Depth range of the frustum in metres.
  double depth_min = 0.4;
  double depth_max = 6.0;
  /// Number of voxels per axis (axis 0 = x right, 1 = y down, 2 = z forward).
  std::array<int64_t, 3> grid_dims{256, 256, 256};
  /// Integer offset added to every voxel index after centring. The preprocessed 3D-Front data
  /// needs (0, 1, 1): with it 99% of back-projected GT depth pixels land on surface voxels,
  /// without it 43% (measured on a real sample; the reference floors instead and is off by one).
  std::array<int64_t, 3> index_offset{0, 1, 1};
};

/// The frustum grid: a camera point p (metres) has continuous grid coordinates
///   g = p / voxel_size - min_corner + pad + index_offset,
/// and lies in voxel round(g). Voxel (i, j, k) has its centre at g = (i, j, k).
/// min_corner is the per-axis minimum of the 8 frustum corners (pixel corners (0,0), (0,H),
/// (W,H), (W,0) at depth_min and depth_max) in voxel units, dims = ceil(max/s - min) is the
/// frustum's extent and pad = floor((grid_dims - dims) / 2) centres it in the grid.
/// For the 3D-Front intrinsics at 160x120, 3 cm, 0.4-6 m, 256^3:
/// min = (-114.748, -85.881, 13.333), dims = (231, 174, 187), pad = (12, 41, 34).
class FrustumGrid {
 public:
  explicit FrustumGrid(const FrustumGridOptions& options);

  const FrustumGridOptions& options() const { return options_; }
  const Vec3& min_corner() const { return min_corner_; }
  const Index3& frustum_dims() const { return frustum_dims_; }
  const Index3& pad() const { return pad_; }
  const std::array<int64_t, 3>& grid_dims() const { return grid_dims_; }
  int64_t num_voxels() const { return grid_dims_[0] * grid_dims_[1] * grid_dims_[2]; }
  /// Edge length of one voxel of this grid in metres.
  double voxel_size() const { return voxel_size_; }

  /// Continuous grid coordinates of camera point p.
  Vec3 camera_to_grid(const Vec3& p) const;
  /// Camera point (metres) at continuous grid coordinates g.
  Vec3 grid_to_camera(const Vec3& g) const;
  /// Voxel containing camera point p (may lie outside the grid: check in_bounds).
  Index3 voxel_of(const Vec3& p) const;
  bool in_bounds(const Index3& v) const;
  /// Flat row-major index (x * Dy + y) * Dz + z, the layout of a numpy (Dx, Dy, Dz) array.
  int64_t flat_index(const Index3& v) const { return (v[0] * grid_dims_[1] + v[1]) * grid_dims_[2] + v[2]; }

  /// A grid `factor` times coarser covering the same space: its voxel j is the block of voxels
  /// factor*j .. factor*j + factor-1 of this grid (how the cpu config derives 128^3 from 256^3).
  FrustumGrid downsampled(int factor) const;

  /// 1 for voxels whose centre lies inside the frustum (depth in [depth_min, depth_max] and
  /// projecting into [0, W] x [0, H]), else 0. Layout as flat_index, size num_voxels().
  /// block > 1: the mask of the `block` times coarser grid whose voxel is 1 when any voxel of its
  /// block is (= any_in_blocks of the full mask, computed without it); grid_dims must divide.
  std::vector<uint8_t> compute_frustum_mask(int64_t block = 1) const;

 private:
  FrustumGrid() = default;

  FrustumGridOptions options_;
  Vec3 min_corner_{};
  Index3 frustum_dims_{};
  Index3 pad_{};
  std::array<int64_t, 3> grid_dims_{};
  double voxel_size_ = 0;
  // g = p * scale_ + shift_ per axis.
  Vec3 scale_{};
  Vec3 shift_{};
};

/// A depth pixel back-projected into the grid.
struct BackprojectedPixel {
  int32_t u = 0, v = 0;  // pixel column, row
  Vec3 camera{};         // camera point (metres)
  Index3 voxel{};        // voxel_of(camera)
};

/// Back-projects every valid pixel (finite depth > 0) of a row-major H x W depth map (metres)
/// whose intrinsics are grid.options().intrinsics (so H x W must match their size) at integer
/// pixel indices. Pixels whose voxel falls outside the grid are kept with in_bounds false
/// available through grid.in_bounds(voxel).
std::vector<BackprojectedPixel> backproject_depth(const FrustumGrid& grid, const float* depth, int width,
                                                  int height);

}  // namespace p3d::geometry
