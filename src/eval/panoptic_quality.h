// SPDX-License-Identifier: MIT
#pragma once

#include <torch/arg.h>
#include <torch/types.h>

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "core/labels.h"
#include "core/surface_kinds.h"

namespace p3d::eval {

/// Options of the panoptic reconstruction quality (PRQ / RSQ / RRQ, paper section "Panoptic
/// Reconstruction Metric").
struct PanopticQualityOptions {
  /// {0, 12} for "front3d", {0} for "matterport" (throws InputError otherwise).
  static PanopticQualityOptions for_dataset(const std::string& dataset);
  bool ignored(int32_t c) const;

  /// A voxel is surface when |distance| < surface_threshold (voxel units).
  TORCH_ARG(double, surface_threshold) = 1.0;
  /// Segments are dilated by this many voxels along every axis ((2r+1)^3 box).
  TORCH_ARG(int64_t, dilation) = 1;
  /// The reference evaluation script dilates with the offsets nonzero(ones(3,3,3)) = {0,1,2}^3,
  /// a 3x3x3 box shifted by +1 voxel per axis (probably unintended; the paper says a one-voxel
  /// dilation). Off (the default): the symmetric box {-1,0,1}^3 of the paper and the issue.
  /// Both shift ground truth and prediction alike, so they differ only where the shifted box
  /// leaves the grid or the frustum mask.
  TORCH_ARG(bool, reference_dilation) = false;
  /// A pair matches when its voxel IoU is strictly greater than this (reference: > 0.25).
  TORCH_ARG(double, iou_threshold) = 0.25;
  /// Classes that form no segment and are left out of every average. 3D-Front: free space (0)
  /// and ceiling (12); Matterport: free space only.
  TORCH_ARG(std::vector<int32_t>, ignored_classes) = std::vector<int32_t>{kFreeSpace, kCeiling};

};

/// A panoptic volume to be evaluated: tensors on the CPU, all of shape [D0, D1, D2] in the
/// frustum-grid convention. `distance`: float32 (unsigned or signed, voxel units); `semantic`:
/// uint8 or int32 class per voxel; `instance`: uint8 or int32 id per voxel (0 = none).
struct PanopticVolume {
  torch::Tensor distance, semantic, instance;
};

/// One segment: a thing instance (id != 0) or a stuff class (id 0), as its dilated voxels.
struct Segment {
  int32_t id = 0;        // instance id (0 for stuff)
  int32_t semantic = 0;  // class
  int64_t surface_voxels = 0;  // before dilation
  /// Flat indices (x * D1 + y) * D2 + z of its voxels after dilation, inside the frustum mask;
  /// each once, ascending.
  std::vector<int32_t> voxels;
  std::array<int32_t, 6> box{};  // inclusive min x, y, z, max x, y, z of `voxels`
};

/// The segments of a panoptic volume (PRQ definition):
/// - surface voxels are those with |distance| < surface_threshold;
/// - stuff precedence: every surface voxel with a stuff label (10..12) belongs to the one segment
///   of its class, never to an instance (as the reference script, which overwrites wall/floor);
/// - a thing segment is the other surface voxels with one instance id; its class is the majority
///   thing label (1..9) of those voxels (ties: the smaller class); an instance without any thing
///   label forms no segment;
/// - each segment is dilated by `dilation` voxels and intersected with `frustum_mask`
///   ([D0, D1, D2] bool); segments left empty are dropped; ignored classes form no segment.
/// Thing segments come first, in ascending instance id, then stuff in ascending class.
/// Throws InputError naming `what` when a surface voxel's class is outside 0..12.
std::vector<Segment> extract_segments(const PanopticVolume& volume, const torch::Tensor& frustum_mask,
                                      const PanopticQualityOptions& options, const std::string& what = "volume");

/// Matching statistics of one class.
struct ClassStats {
  int64_t tp = 0, fp = 0, fn = 0;
  int64_t num_gt = 0;  // ground-truth segments
  double iou_sum = 0;  // over true positives

  /// ΣIoU / (TP + ½FP + ½FN); 0 when TP + FP + FN = 0.
  double prq() const;
  /// ΣIoU / TP; 0 when TP = 0 (as the reference).
  double rsq() const;
  /// TP / (TP + ½FP + ½FN); 0 when TP + FP + FN = 0.
  double rrq() const;
  ClassStats& operator+=(const ClassStats& o);
};

/// One matched pair: indices into the ground-truth and predicted segment lists.
struct SegmentMatch {
  int32_t gt = 0, pred = 0;
  double iou = 0;
};

/// Per-class statistics (index = class id) and the matched pairs of one image or a dataset.
struct PanopticStats {
  std::array<ClassStats, kNumClasses> per_class{};
  PanopticStats& operator+=(const PanopticStats& o);
};

/// Averages in [0, 1] over the classes with at least one ground-truth segment (not ignored):
/// all of them, things (1..9) and stuff (10..12).
struct PanopticSummary {
  double prq = 0, rsq = 0, rrq = 0;
  double prq_things = 0, rsq_things = 0, rrq_things = 0;
  double prq_stuff = 0, rsq_stuff = 0, rrq_stuff = 0;
  int num_classes = 0, num_thing_classes = 0, num_stuff_classes = 0;
};
PanopticSummary summarize(const PanopticStats& stats, const PanopticQualityOptions& options);

/// Matches ground-truth and predicted segments: all same-class pairs with voxel IoU > threshold,
/// taken greedily by decreasing IoU (ties: lower gt index, then lower pred index), each segment
/// matched at most once (the paper's "greedy search for the maximum IoU overlap"). Adds TP (with
/// their IoU), FN (unmatched ground truth) and FP (unmatched predictions) per class to `stats`,
/// and returns the matches.
std::vector<SegmentMatch> match_segments(const std::vector<Segment>& gt, const std::vector<Segment>& pred,
                                         const std::array<int64_t, 3>& dims, const PanopticQualityOptions& options,
                                         PanopticStats& stats);

/// Voxel IoU of two segments of a grid of `dims`.
double segment_iou(const Segment& a, const Segment& b, const std::array<int64_t, 3>& dims);

/// Class-agnostic geometry (not part of the paper's metric; it tells the geometry apart from the
/// labels): the surface voxels of each side (|distance| < surface_threshold, inside the frustum
/// mask, not labelled with an ignored class other than free space: unlabelled surface counts,
/// 3D-Front's ceiling does not) and how many lie within `dilation` voxels (the (2r+1)^3 box of the
/// PRQ's dilation) of a surface voxel of the other side. With the region the camera observed
/// (eval::observed_region of the ground-truth depth: the visible surface and the free space in
/// front of it), the same counts of the voxels inside it; the occluded rest is what a method had
/// to complete.
struct SurfaceCounts {
  int64_t gt = 0, pred = 0;  ///< surface voxels of each side
  int64_t gt_covered = 0;    ///< ground-truth surface voxels near a predicted one
  int64_t pred_correct = 0;  ///< predicted surface voxels near a ground-truth one
  /// pred_correct / pred, gt_covered / gt (0 for an empty side), their harmonic mean.
  double precision() const;
  double recall() const;
  double f1() const;
  SurfaceCounts& operator+=(const SurfaceCounts& o);
  SurfaceCounts operator-(const SurfaceCounts& o) const;
};
/// The visible ground-truth surface by camera depth: its surface voxels inside the observed
/// region, per group (things = classes 1-9, then wall, floor, ceiling) in 1 m bins of the depth
/// of their centre (bin b: [b, b + 1) m; the last bin also takes all beyond), and how many of
/// them lie within the dilation of a predicted surface voxel: how completeness falls off with
/// distance, per kind of surface.
struct VisibleByDepth {
  static constexpr int kGroups = kSurfaceKinds, kBins = 8;  // groups: kSurfaceKindNames
  std::array<std::array<int64_t, kBins>, kGroups> gt{}, covered{};
  VisibleByDepth& operator+=(const VisibleByDepth& o);
};
struct GeometryCounts : SurfaceCounts {
  int64_t images = 0;      ///< images summed
  bool split = false;      ///< observed is filled (every image of a sum had its depth)
  SurfaceCounts observed;  ///< the part in the observed region; the occluded part is occluded()
  SurfaceCounts occluded() const { return *this - observed; }
  bool by_depth = false;   ///< visible is filled (every image of a sum had its depth and slice depths)
  VisibleByDepth visible;
  GeometryCounts& operator+=(const GeometryCounts& o);
};

/// The geometry counts of one image (`pred` null: an empty prediction; `observed`: the observed
/// region, [D0, D1, D2] bool, or undefined: no split; `slice_depth`: the camera depth in metres
/// of the voxel centres of each z slice (grid axis 2, the camera's depth axis), or empty: no
/// VisibleByDepth, which also needs `observed`).
GeometryCounts geometry_counts(const PanopticVolume& gt, const PanopticVolume* pred, const torch::Tensor& frustum_mask,
                               const PanopticQualityOptions& options, const torch::Tensor& observed = {},
                               const std::vector<double>& slice_depth = {});

/// Everything for one image: segments of both sides, matches and statistics.
struct ImageResult {
  std::string name;
  bool missing_prediction = false;  // evaluated as an empty prediction
  int64_t num_gt_segments = 0, num_pred_segments = 0;
  std::vector<SegmentMatch> matches;
  PanopticStats stats;
  GeometryCounts geometry;
};

/// Evaluates one image. `pred` may be null: an empty prediction (every GT segment is a FN).
/// `observed` (optional): the region the camera observed, for the geometry's split.
/// `slice_depth` (optional): as in geometry_counts.
ImageResult evaluate_image(const PanopticVolume& gt, const PanopticVolume* pred, const torch::Tensor& frustum_mask,
                           const PanopticQualityOptions& options, const std::string& name = "",
                           const torch::Tensor& observed = {}, const std::vector<double>& slice_depth = {});

/// Statistics summed per class over a whole dataset (as the paper), with the per-image results.
class PanopticAccumulator {
 public:
  explicit PanopticAccumulator(PanopticQualityOptions options) : options_(std::move(options)) {}
  void add(ImageResult result);
  const PanopticStats& totals() const { return totals_; }
  const GeometryCounts& geometry_totals() const { return geometry_; }
  const std::vector<ImageResult>& images() const { return images_; }
  PanopticSummary summary() const { return summarize(totals_, options_); }
  const PanopticQualityOptions& options() const { return options_; }

 private:
  PanopticQualityOptions options_;
  PanopticStats totals_;
  GeometryCounts geometry_;
  std::vector<ImageResult> images_;
};

}  // namespace p3d::eval
