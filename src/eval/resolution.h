// SPDX-License-Identifier: MIT
#pragma once

#include <torch/types.h>

#include <array>
#include <cstdint>
#include <string>

#include "eval/panoptic_quality.h"
#include "geometry/frustum_grid.h"

namespace p3d::eval {

/// The resolution at which PRQ is computed, as a whole number of data voxels per evaluation voxel
/// along each axis (paper, "Panoptic Reconstruction Metric": 3 cm for the synthetic 3D-Front, 6 cm
/// for the real Matterport3D; both datasets store 3 cm volumes, so factor 1 and 2).
/// `voxel_size` and `data_voxel_size` in metres; `dims`: the data grid. Throws InputError when
/// voxel_size is not a whole multiple (>= 1) of data_voxel_size within 1e-6 m, or a grid dim is
/// not divisible by the factor.
int evaluation_factor(double voxel_size, double data_voxel_size, const std::array<int64_t, 3>& dims);

/// The paper's evaluation voxel size of a dataset: 0.03 m for "front3d", 0.06 m for "matterport".
double default_evaluation_voxel_size(const std::string& dataset);

/// A panoptic volume brought to a grid `factor` times coarser (FrustumGrid::downsampled: coarse
/// voxel j is the block of fine voxels factor*j .. factor*j + factor-1 on every axis), the rule of
/// DESIGN.md for the 6 cm grid. Per block:
///   distance: the block's value of smallest magnitude (sign kept) divided by `factor`, i.e. in
///             coarse voxel units (a coarse voxel is surface, |d| < 1, when one of its fine voxels
///             is closer than `factor` fine voxels to the surface);
///   semantic, instance: those of that same fine voxel, the block's voxel nearest to the surface
///             (ties: the first in lexicographic (dx, dy, dz) order), when it is a fine surface
///             voxel (|d| < surface_threshold); else 0. The ground truth carries labels on its
///             surface voxels only, so this keeps every input (ground truth, a voxelized mesh
///             labelled in a band, a prediction labelled everywhere) to one rule: a coarse voxel
///             is labelled when its block holds a labelled fine surface voxel.
/// Input: distance [D0, D1, D2] float32; semantic, instance uint8 or int32 of the same shape, each
/// Di divisible by factor (InputError otherwise). Output: float32 / int32 / int32 of
/// [D0/f, D1/f, D2/f]. factor 1 returns the volume unchanged (labels as int32).
PanopticVolume downsample_volume(const PanopticVolume& volume, int factor, double surface_threshold = 1.0);

/// What a camera with depth map `depth` ([H, W] float32 metres, z-depth, at the size of
/// grid.options().intrinsics; 0 or non-finite = no depth) observed of `grid`, as [D0, D1, D2] bool:
/// the voxels whose centre projects (nearest pixel) onto a pixel with depth and lies at most one
/// voxel behind that depth, i.e. the visible surface and the free space in front of it. The rest
/// (behind the visible surface, or seen by no pixel) is occluded: the part of the geometry a
/// method has to complete.
torch::Tensor observed_region(const geometry::FrustumGrid& grid, const torch::Tensor& depth);

/// A coarse voxel lies inside the frustum when any voxel of its block does (max-pool with kernel
/// and stride `factor`). [D0, D1, D2] bool -> [D0/f, D1/f, D2/f] bool.
torch::Tensor downsample_mask(const torch::Tensor& mask, int factor);

}  // namespace p3d::eval
