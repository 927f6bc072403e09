// SPDX-License-Identifier: MIT
// The 3D stage's targets at the model grid, from a sample of the data grid (256^3 files).
#pragma once

#include <torch/types.h>

#include <vector>

#include "data/dataset.h"
#include "model3d/model3d.h"

namespace p3d::model3d {

/// Targets of one sample (loaded with kGeometry | kSegmentation3d | kWeighting, 2D/3D target ids
/// as the dataset assigns them). Finest level, from the data grid by grid_factor^3 blocks
/// (geometry/volume_blocks.h, the rule of the 6 cm evaluation): per block the voxel nearest to
/// the surface gives the distance (|d| / grid_factor, model voxels), the labels (when it is a data
/// surface voxel, |d| < 1, else 0) and the weight; the frustum mask is set when any voxel of the
/// block is. Coarser levels (stride s): occupancy = trilinear downscale (align_corners, as the
/// reference) of the finest |distance| below that level's threshold, labels = max-pool (kernel
/// 2s, stride s, padding s/2; the reference's (4,2,1) and (8,4,2)), weights = trilinear downscale,
/// frustum = any. The finest occupancy is |distance| < its threshold, the finest distance target
/// |distance| clipped to the truncation. Instance targets keep only the ids in `lifted_ids`
/// (objects whose channel carries a lifted 2D mask); every other voxel is channel 0.
Targets3d make_targets(const data::Sample& sample, const Model3dOptions& options,
                       const std::vector<int32_t>& lifted_ids);

/// The model grid's frustum mask from the data grid's ([D0, D1, D2] bool): any voxel of a block.
torch::Tensor model_frustum_mask(const torch::Tensor& data_mask, const Model3dOptions& options);

}  // namespace p3d::model3d

namespace p3d::model3d {

/// Surface-voxel class statistics of a file list and the semantic class weights derived from
/// them (config `model3d.semantic_class_weights`).
struct ClassFrequencies {
  std::vector<int64_t> voxels;  ///< per class 0..num_classes-1: data-grid voxels with |d| < 1 and that label
  int64_t images = 0;
};
/// Counts the labelled surface voxels (|distance| < 1, label != 0) of `max_images` images spread
/// evenly over the dataset (0: all); the dataset must load kGeometry | kSegmentation3d.
ClassFrequencies count_surface_classes(const data::Dataset& dataset, int64_t num_classes, int64_t max_images = 0);
/// Inverse log-frequency weights (ENet's form): w_c = 1 / ln(c + f_c) for c >= 1, f_c the class's
/// share of the labelled surface voxels (a class never seen gets the weight of f = 0);
/// free space (class 0) gets `free_space`.
std::vector<double> inverse_log_frequency_weights(const ClassFrequencies& counts, double c = 1.2,
                                                  double free_space = 0.001);

}  // namespace p3d::model3d
