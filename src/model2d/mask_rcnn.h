// SPDX-License-Identifier: MIT
#pragma once

#include <torch/nn/cloneable.h>
#include <torch/nn/module.h>
#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/modules/conv.h>
#include <torch/nn/modules/linear.h>
#include "model2d/conv2d.h"
#include "core/loss_terms.h"
#include "model2d/group_norm.h"
#include <torch/nn/pimpl.h>
#include <torch/types.h>

#include <array>
#include <map>
#include <optional>
#include <string>
#include <vector>

namespace p3d::model2d {

/// Mask R-CNN in the C4 layout (no FPN) on ResNet layer3 features (ARCHITECTURE.md). All sizes
/// come from the config (`model2d.detection`, see Model2dOptions::from_config).
struct MaskRcnnOptions {
  int64_t in_channels = 256;    // C4 channels
  double feature_stride = 16;   // input pixels per C4 cell
  std::vector<double> anchor_sizes{32, 64, 128, 256, 512};
  std::vector<double> anchor_ratios{0.5, 1.0, 2.0};
  // RPN
  double rpn_positive_iou = 0.7, rpn_negative_iou = 0.3;
  int64_t rpn_batch = 256;
  double rpn_positive_fraction = 0.5;
  int64_t rpn_pre_nms_train = 500, rpn_post_nms_train = 500, rpn_pre_nms_test = 250, rpn_post_nms_test = 250;
  double rpn_nms = 0.3;
  // RoI heads
  int64_t roi_size = 14, sampling_ratio = 2;
  int64_t head_bottleneck = 128, head_channels = 512, head_blocks = 3;
  int64_t num_classes = 10;  // background + 9 thing classes
  double roi_positive_iou = 0.5;
  int64_t roi_batch = 512;
  double roi_positive_fraction = 0.25;
  std::array<double, 4> box_weights{10, 10, 5, 5};
  /// Stride of the mask head's first bottleneck: 2 gives 14x14 masks (the reference), 1 gives
  /// 28x28 (the paper's text); the mask side is roi_size * 2 / mask_stage_stride.
  int64_t mask_stage_stride = 2;
  /// Finer encoder maps for the mask head (config `model2d.detection.mask_fine_layers`): each
  /// one's RoIAlign (roi_size bins, 1 / stride scale) goes through a 1x1 convolution to
  /// in_channels and is added to the C4 RoIAlign before the mask stage. The convolutions start at
  /// zero, so a model trained without them predicts the same when a fine-tuning starts from it.
  /// Why: at the cpu config's 160x120 input a C4 cell is 16 model pixels wide, coarser than the
  /// legs, frames and stands of medium objects, whose masks then score half their boxes.
  struct FineFeature {
    std::string name;  // the 1x1 convolution's module name
    int64_t channels;  // of the map
    double stride;     // input pixels per cell
  };
  std::vector<FineFeature> mask_fine;
  // inference
  double score_threshold = 0.3, detection_nms = 0.3;
  /// false: NMS within each class (Mask R-CNN's); true: across classes, so one object found as
  /// two classes keeps only its best-scoring detection, which matters when the detections are
  /// lifted into the 3D stage's instance channels (one channel per object).
  bool class_agnostic_nms = false;
  int64_t max_detections = 100;

  int64_t num_anchors() const { return static_cast<int64_t>(anchor_sizes.size() * anchor_ratios.size()); }
  int64_t mask_size() const { return roi_size * 2 / mask_stage_stride; }
};

/// GT instances of one image.
struct InstanceTargets {
  torch::Tensor boxes;   // [K, 4] float32, model-input pixels (x1, y1, x2, y2), continuous
  torch::Tensor labels;  // [K] int64 in 1..num_classes-1
  torch::Tensor masks;   // [K, Hm, Wm] float32 0/1
  double mask_scale = 1.0;  // mask pixels per model-input pixel
  /// Seeds this image's anchor and RoI sampling (its own generator), so an image's loss does not
  /// depend on the other images of its batch (a batch split across processes trains alike);
  /// none: torch's default generator.
  std::optional<uint64_t> sampling_seed;
};

/// Detections of one image, sorted by decreasing score.
struct Detections {
  torch::Tensor boxes;       // [D, 4] float32, model-input pixels
  torch::Tensor scores;      // [D] float32
  torch::Tensor labels;      // [D] int64
  torch::Tensor mask_probs;  // [D, M, M] float32 sigmoid of the predicted class's mask logits
};

/// ResNet-50-style bottleneck block: 1x1 (in -> mid) - norm - relu - 3x3 stride - norm - relu -
/// 1x1 (mid -> out) - norm, + shortcut (1x1 stride conv + norm when the shape changes), relu.
class BottleneckImpl : public torch::nn::Cloneable<BottleneckImpl> {
 public:
  BottleneckImpl(int64_t in_channels, int64_t mid_channels, int64_t out_channels, int64_t stride);
  void reset() override;
  torch::Tensor forward(const torch::Tensor& x);

  int64_t in_channels, mid_channels, out_channels, stride;
  ChannelsLastConv2d conv1 = nullptr, conv2 = nullptr, conv3 = nullptr;
  GroupNorm bn1 = nullptr, bn2 = nullptr, bn3 = nullptr;
  torch::nn::Sequential downsample = nullptr;
};
TORCH_MODULE(Bottleneck);

/// A ConvTranspose2d of kernel 2 and stride 2 (no padding, groups or dilation; with bias) applied
/// to x [R, Ci, h, w]: each input pixel writes its own 2x2 output block, so the op is one GEMM of
/// the channels-last pixels with the weight, the same result as `deconv(x)` up to float rounding
/// (LibTorch 1.13 runs transposed convs through im2col, several times slower).
/// Returns [R, Co, 2h, 2w] in channels-last memory.
torch::Tensor deconv_2x2(const torch::Tensor& x, const torch::nn::ConvTranspose2dImpl& deconv);

/// RPN objectness + box-delta losses, box classification/regression losses and the mask loss.
/// Every function returns a scalar; empty inputs give a zero that still carries the graph.
/// BCE-with-logits of the sampled anchors (mean) and smooth-l1 (beta) of the positives' deltas,
/// summed and divided by the number of sampled anchors. logits [S], labels [S] (0/1 float),
/// deltas/targets [P, 4].
torch::Tensor rpn_loss_objectness(const torch::Tensor& logits, const torch::Tensor& labels);
torch::Tensor box_regression_loss(const torch::Tensor& deltas, const torch::Tensor& targets, int64_t num_sampled,
                                  double beta);
/// Cross-entropy of class_logits [R, K] against labels [R] int64 (mean).
torch::Tensor roi_classification_loss(const torch::Tensor& class_logits, const torch::Tensor& labels);
/// Per-pixel BCE of mask_logits [P, K, M, M] at each RoI's GT class labels [P] against
/// targets [P, M, M] (mean over all pixels).
torch::Tensor mask_loss(const torch::Tensor& mask_logits, const torch::Tensor& labels, const torch::Tensor& targets);

/// Pastes per-detection masks [D, M, M] (probabilities) into an image of out_h x out_w: output
/// pixel (x, y), at centre (x + 0.5, y + 0.5) / scale in box coordinates, samples its mask
/// bilinearly (clamped to the mask's edge cells); 0 outside the box. boxes [D, 4] in model-input
/// pixels, scale = output pixels per model-input pixel. Returns [D, out_h, out_w] float32.
/// Only the pixels inside each box are computed (the same values as a grid_sample over the
/// whole image with border padding, to float rounding).
torch::Tensor paste_masks(const torch::Tensor& mask_probs, const torch::Tensor& boxes, int64_t out_h, int64_t out_w,
                          double scale);

class MaskRcnnImpl : public torch::nn::Cloneable<MaskRcnnImpl> {
 public:
  explicit MaskRcnnImpl(MaskRcnnOptions options);
  void reset() override;

  /// Losses on a batch: c4 [B, C, h, w], image_size {height, width} of the model input, one
  /// InstanceTargets per image. Keys: rpn_objectness, rpn_box (both over the sampled anchors),
  /// roi_class, roi_box (over the sampled RoIs), mask (over the positive RoIs' mask pixels);
  /// weights 1.
  /// `bfloat16_autocast` (training): the RoI heads' convolution stages and layers under bfloat16
  /// autocast, their logits and deltas back in float32 (RPN, box coding and losses stay float32).
  /// `fine`: the maps of options.mask_fine, in its order (none when it is empty).
  LossTerms losses(const torch::Tensor& c4, std::array<int64_t, 2> image_size,
                   const std::vector<InstanceTargets>& targets, bool bfloat16_autocast = false,
                   const std::vector<torch::Tensor>& fine = {});
  /// Inference: score >= score_threshold, per-class NMS, at most max_detections per image.
  std::vector<Detections> detect(const torch::Tensor& c4, std::array<int64_t, 2> image_size,
                                 const std::vector<torch::Tensor>& fine = {});

  /// RPN proposals per image ([P, 4] float32, detached) and the raw RPN outputs.
  struct RpnOutput {
    torch::Tensor objectness;  // [B, h * w * A]
    torch::Tensor deltas;      // [B, h * w * A, 4]
    torch::Tensor anchors;     // [h * w * A, 4]
    std::vector<torch::Tensor> proposals;
  };
  RpnOutput rpn(const torch::Tensor& c4, std::array<int64_t, 2> image_size, bool training);
  /// Class logits [R, K] and box deltas [R, 4K] of RoIs [R, 5] (batch index, box).
  /// Both float32; `bfloat16_autocast` as in losses().
  std::pair<torch::Tensor, torch::Tensor> box_head(const torch::Tensor& c4, const torch::Tensor& rois,
                                                   bool bfloat16_autocast = false);
  /// Mask logits [R, K, M, M] of RoIs [R, 5]; `fine` as in losses().
  torch::Tensor mask_head(const torch::Tensor& c4, const torch::Tensor& rois, bool bfloat16_autocast = false,
                          const std::vector<torch::Tensor>& fine = {});

  MaskRcnnOptions options;
  ChannelsLastConv2d rpn_conv = nullptr, rpn_objectness = nullptr, rpn_deltas = nullptr;
  torch::nn::Sequential box_stage = nullptr, mask_stage = nullptr;
  torch::nn::Linear cls_score = nullptr, bbox_pred = nullptr;
  torch::nn::ConvTranspose2d mask_deconv = nullptr;
  ChannelsLastConv2d mask_logits = nullptr;
  std::vector<ChannelsLastConv2d> mask_laterals;  // one per options.mask_fine entry
};
TORCH_MODULE(MaskRcnn);

}  // namespace p3d::model2d
