// SPDX-License-Identifier: MIT
#pragma once

#include <torch/types.h>

#include <utility>
#include <vector>

/// Box and region operations of the Mask R-CNN stage. Boxes are [N, 4] float (x1, y1, x2, y2) in
/// continuous pixel coordinates: pixel (i, j) covers [i, i + 1) x [j, j + 1), so an inclusive
/// pixel box (x_min .. x_max) is (x_min, y_min, x_max + 1, y_max + 1).
namespace p3d::model2d {

/// Area of each box: [N] = (x2 - x1) * (y2 - y1).
torch::Tensor box_area(const torch::Tensor& boxes);
/// Pairwise IoU: a [N, 4], b [M, 4] -> [N, M] float.
torch::Tensor box_iou(const torch::Tensor& a, const torch::Tensor& b);
/// Clips boxes [N, 4] to [0, width] x [0, height].
torch::Tensor clip_boxes(const torch::Tensor& boxes, int64_t width, int64_t height);

/// Greedy non-maximum suppression: visits boxes by decreasing score (ties: lower index first) and
/// drops every later box whose IoU with a kept one is > `iou_threshold`. Returns the kept indices
/// [K] int64 in decreasing score order.
torch::Tensor nms(const torch::Tensor& boxes, const torch::Tensor& scores, double iou_threshold);
/// NMS within each label separately (boxes of different labels never suppress each other).
torch::Tensor batched_nms(const torch::Tensor& boxes, const torch::Tensor& scores, const torch::Tensor& labels,
                          double iou_threshold);

/// RoIAlign (He et al. 2017) with exact bilinear sampling and the half-pixel alignment of
/// torchvision's `aligned=True`: the RoI (x1, y1, x2, y2) * spatial_scale - 0.5 is split into
/// output_size x output_size bins; each bin averages sampling_ratio^2 regularly spaced bilinear
/// samples. Samples outside [-1, H] x [-1, W] contribute 0; others are clamped to the border.
/// input: [N, C, H, W] float/double (any memory layout; channels-last is read without a copy);
/// rois: [R, 5] (batch index, x1, y1, x2, y2). Returns [R, C, output_size, output_size] in
/// channels-last memory; differentiable w.r.t. input (own backward).
torch::Tensor roi_align(const torch::Tensor& input, const torch::Tensor& rois, int64_t output_size,
                        double spatial_scale, int64_t sampling_ratio);

/// Box deltas (dx, dy, dw, dh) as in Faster R-CNN with per-coordinate weights.
struct BoxCoder {
  std::array<double, 4> weights{1.0, 1.0, 1.0, 1.0};
  double clip = 4.135166556742356;  // log(1000 / 16): largest dw, dh decoded

  /// Deltas [N, 4] that take `reference` [N, 4] to `target` [N, 4].
  torch::Tensor encode(const torch::Tensor& target, const torch::Tensor& reference) const;
  /// Boxes [N, 4k] from deltas [N, 4k] applied to `reference` [N, 4].
  torch::Tensor decode(const torch::Tensor& deltas, const torch::Tensor& reference) const;
};

/// Anchors of one feature map: [H * W * A, 4] ordered by (y, x, anchor), anchor index a =
/// size_index * ratios.size() + ratio_index; centres at ((x + 0.5) * stride, (y + 0.5) * stride);
/// ratio = height / width, area = size^2.
torch::Tensor make_anchors(int64_t feature_height, int64_t feature_width, double stride,
                           const std::vector<double>& sizes, const std::vector<double>& ratios);

/// For each of the M columns of iou [G, M]: the index of its best row when that IoU >= high,
/// -1 when < low, -2 in between. With `allow_low_quality`, columns that are the best match of
/// some row (ties included) keep that row even below `high`. G = 0 gives all -1.
torch::Tensor match_boxes(const torch::Tensor& iou, int64_t num_columns, double high, double low,
                          bool allow_low_quality);

/// Samples at most `batch` indices of `labels` [M] (1 positive, 0 negative, other ignored), at
/// most batch * positive_fraction of them positive, uniformly at random (from `generator`, torch's
/// default one when none). Returns (positive indices, negative indices), int64.
std::pair<torch::Tensor, torch::Tensor> sample_labels(const torch::Tensor& labels, int64_t batch,
                                                      double positive_fraction,
                                                      c10::optional<at::Generator> generator = c10::nullopt);

}  // namespace p3d::model2d
