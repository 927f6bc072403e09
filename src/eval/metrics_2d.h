// SPDX-License-Identifier: MIT
#pragma once

#include <nlohmann/json.hpp>
#include <torch/types.h>

#include <cstdint>
#include <map>
#include <vector>

namespace p3d::data {
class Dataset;
}
namespace p3d::model2d {
class Model2dImpl;
}

/// 2D metrics: depth error statistics and COCO-style box / mask average precision.
namespace p3d::eval {

/// Depth metrics accumulated over all valid pixels (GT > 0) of all images added (pixel-weighted,
/// not a mean of per-image values). Predictions are clamped to >= 1e-3 m for the ratio.
class DepthMetrics {
 public:
  /// pred, gt: [h, w] float metres.
  void add(const torch::Tensor& pred, const torch::Tensor& gt);
  int64_t pixels() const { return count_; }
  double abs_rel() const;  // mean |d - g| / g
  double rmse() const;     // sqrt(mean (d - g)^2)
  double delta1() const;   // fraction with max(d / g, g / d) < 1.25
  /// mean (d - g) / g: negative when the prediction is nearer than the truth on average.
  double signed_rel() const;
  /// Not a metric of metric depth, a diagnosis of its error: the abs-rel after each image's
  /// prediction is scaled by s = median(g) / median(d) over its valid pixels (the scale-free
  /// error monocular depth work reports), so abs_rel() - abs_rel_median_scaled() is what wrong
  /// global scale costs.
  double abs_rel_median_scaled() const;
  /// The images' s (in the order added; images without valid pixels have none).
  const std::vector<double>& scale_ratios() const { return scale_ratios_; }

 private:
  double abs_rel_sum_ = 0, signed_rel_sum_ = 0, sq_sum_ = 0, scaled_abs_rel_sum_ = 0;
  int64_t delta1_count_ = 0, count_ = 0;
  std::vector<double> scale_ratios_;
};

/// COCO's object-size ranges, on the GT area (mask pixels when masks are given, else box area)
/// in pixels of the evaluated image: small < 32², medium 32²..96², large >= 96².
enum class AreaRange { kAll, kSmall, kMedium, kLarge };

/// COCO-style AP (pycocotools' evaluation): per class and IoU threshold, detections of all images
/// sorted by score are greedily matched to the unmatched GT of the same class with the highest
/// IoU (>= threshold); precision is made monotone and sampled at the 101 recall points 0, 0.01,
/// ..., 1; AP is the mean over classes that have GT. `ap()` averages the thresholds
/// 0.50:0.05:0.95. For an area range, GT outside it is ignored (a detection matched to it counts
/// neither way; matches to GT inside the range are preferred) and so are unmatched detections
/// whose own area (box, or mask pixels for mask AP) lies outside it.
class DetectionAp {
 public:
  /// One image: GT boxes [G, 4], labels [G] int64, masks [G, H, W] bool; predicted boxes [D, 4],
  /// scores [D], labels [D], masks [D, H, W] bool (masks may be undefined for box-only use).
  void add(const torch::Tensor& gt_boxes, const torch::Tensor& gt_labels, const torch::Tensor& gt_masks,
           const torch::Tensor& boxes, const torch::Tensor& scores, const torch::Tensor& labels,
           const torch::Tensor& masks);
  /// AP at one IoU threshold, on boxes (mask = false) or masks; NaN when no image has GT.
  double ap_at(double iou_threshold, bool mask, AreaRange range = AreaRange::kAll) const;
  double ap(bool mask, AreaRange range = AreaRange::kAll) const;
  /// AP at one IoU threshold of each class that has GT in the range (class id -> AP).
  std::map<int64_t, double> class_ap_at(double iou_threshold, bool mask, AreaRange range = AreaRange::kAll) const;
  /// Number of GT instances of each class (in the range).
  std::map<int64_t, int64_t> class_gt_counts(AreaRange range = AreaRange::kAll) const;
  int64_t images() const { return static_cast<int64_t>(images_.size()); }

 private:
  struct Image {
    std::vector<int64_t> gt_labels, labels;
    std::vector<float> scores;
    std::vector<double> gt_areas, box_areas, mask_areas;
    torch::Tensor box_iou, mask_iou;  // [D, G] float
  };
  std::vector<Image> images_;
};

/// Pairwise IoU of binary masks a [N, H, W] and b [M, H, W] -> [N, M] float.
torch::Tensor mask_iou(const torch::Tensor& a, const torch::Tensor& b);

/// n indices spread evenly over 0..total-1 (floor(j * total / n)); all of them when n <= 0 or
/// n >= total. Lists are ordered by room, so the first n views would be a few rooms only.
std::vector<size_t> evenly_spaced(size_t total, int64_t n);

/// Runs the model on the samples of `dataset` (max_images of them spread evenly over the list,
/// see evenly_spaced; <= 0: all) and returns
/// {depth_abs_rel, depth_rmse, depth_delta1, depth_abs_rel_median_scaled, depth_scale_ratio:
/// {p10, p50, p90} (of DepthMetrics::scale_ratios), box_ap, box_ap50, mask_ap, mask_ap50, num_images,
/// per_class: {class id: {name, gt, box_ap50, mask_ap50}}, by_size: {small|medium|large: {gt,
/// box_ap, box_ap50, mask_ap, mask_ap50}}, depth_by_surface: {things|wall|floor|ceiling: {pixels,
/// abs_rel, signed_rel, delta1}} (the GT pixels of each kind, by the GT semantic map resampled to
/// the depth map as the depth is), depth_by_distance: {bin_edges_m: [0, 1, .., 7], bins: [{pixels,
/// abs_rel, signed_rel, delta1}] by GT depth, the last bin taking all beyond 6 m}}; AP values are
/// null when the data has no GT instances (per_class lists the classes that have GT), depth
/// values when no pixel counts. Predicted masks binarised at 0.5.
nlohmann::json evaluate_model_2d(model2d::Model2dImpl& model, const data::Dataset& dataset, int64_t max_images = 0,
                                 bool progress = true);

}  // namespace p3d::eval
