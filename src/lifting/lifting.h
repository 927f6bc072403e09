// SPDX-License-Identifier: MIT
// Lifting the 2D stage's outputs into the frustum grid (paper, "Lifting 2D Features to 3D"): the
// sparse feature volume F = (F_d, F_f, F_i) that the 3D network starts from.
//
// Which voxels (per pixel of the depth map, h x w = the grid's intrinsics size, 160 x 120):
//   - every pixel with predicted depth > 0 (finite) is back-projected at its integer pixel indices
//     exactly as geometry::backproject_depth does: camera point p, continuous grid coordinates
//     g = grid.camera_to_grid(p), voxel v = round(g) (the convention measured on real data);
//   - it is repeated at v + (0, 0, k) for k = -band .. band (the grid's z axis is the camera's
//     depth axis), and each copy carries the projective distance d = g_z - (v_z + k) in voxels:
//     positive in front of the predicted surface, ~0 on it, negative behind (unseen);
//   - copies outside the grid, or outside `frustum` when one is given, are dropped;
//   - a voxel reached by several copies (several pixels, or overlapping bands) takes one of them,
//     chosen uniformly at random from `seed` (the reference samples randomly too).
// Channels, in this order: sign(d), |d| (F_d, 2); θ at the pixel (F_f, theta channels) when
// given; the N + 1 instance maps at the pixel (F_i) when given. Output voxels are sorted by their
// flat grid index (x * D1 + y) * D2 + z.
//
// Instance maps (F_i): channel c in 1..N holds the mask probability of the detection given
// channel c, channel 0 is 1 where no lifted mask covers the pixel (probability >= 0.5) and 0
// elsewhere. Which detection gets which channel:
//   - inference: detection k (sorted by score) takes channel k + 1 when its score exceeds the
//     threshold, for the first N such detections;
//   - training: each detection, in score order, takes the not yet matched ground-truth mask of
//     largest IoU when that IoU exceeds `match_iou`, and with it the ground-truth object's id
//     (the dataset's 2D/3D target id, a seeded permutation of 1..N with shuffle_instance_ids);
//     unmatched detections are not lifted.
#pragma once

#include <ATen/ATen.h>

#include <cstdint>
#include <vector>

#include "geometry/frustum_grid.h"
#include "model2d/mask_rcnn.h"
#include "sparse/sparse_tensor.h"

namespace p3d::lifting {

/// The lifted voxels of one image.
struct LiftedVolume {
  at::Tensor coords;    ///< [M, 3] int32 grid voxel (x, y, z), ascending flat index
  at::Tensor features;  ///< [M, C] float32, channels as above
  at::Tensor pixels;    ///< [M] int64 index v * w + u of the pixel each voxel took
  at::Tensor distance;  ///< [M] float32 projective distance d of each voxel (voxels)
};

/// Lifts one image. `depth` [h, w] float32 metres (0 / non-finite = no depth); `theta` [C, h, w]
/// or undefined (no F_f); `instances` [N + 1, h, w] or undefined (no F_i); `frustum` [D0, D1, D2]
/// bool or undefined. h x w must equal the grid's intrinsics size. Differentiable in theta and
/// instances.
LiftedVolume lift(const geometry::FrustumGrid& grid, const at::Tensor& depth, const at::Tensor& theta,
                  const at::Tensor& instances, int64_t band, uint64_t seed, const at::Tensor& frustum = {});

/// A batch of lifted images as one SparseTensor (stride 1, batch index = position in `items`).
sparse::SparseTensor to_sparse(const std::vector<LiftedVolume>& items, sparse::ManagerPtr manager = nullptr);

/// Inference channels: [D] with the channel (1..max_instances) of each detection or -1.
std::vector<int64_t> inference_channels(const at::Tensor& scores, double score_threshold, int64_t max_instances);

/// Training channels: `pred_masks` [D, H, W] float probabilities (binarised at 0.5) in score
/// order, `gt_masks` [K, H, W] bool, `gt_ids` [K] target ids. [D] channel or -1.
std::vector<int64_t> training_channels(const at::Tensor& pred_masks, const at::Tensor& gt_masks,
                                       const std::vector<int32_t>& gt_ids, double match_iou);

/// The N + 1 instance maps at h x w: `masks` [D, H, W] probabilities at image resolution, area-
/// resized to h x w (H, W multiples of h, w) and written into the channel of each detection
/// (-1: not lifted; two detections never share a channel). Returns [N + 1, h, w] float32.
at::Tensor instance_maps(const at::Tensor& masks, const std::vector<int64_t>& channels, int64_t max_instances,
                         int64_t height, int64_t width);

}  // namespace p3d::lifting
