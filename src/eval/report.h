// SPDX-License-Identifier: MIT
#pragma once

#include <nlohmann/json.hpp>

#include <string>

#include "eval/panoptic_quality.h"

namespace p3d::eval {

/// prq, rsq, rrq, prq_things, ..., rrq_stuff (percent) and num_classes of a summary.
nlohmann::json summary_json(const PanopticSummary& summary);

/// {precision, recall, f1 (percent), gt_voxels, pred_voxels} of geometry counts, with
/// `observed` and `occluded` objects of the same keys when they are split, and when the counts
/// are by depth `visible_by_depth`: {bin_edges_m: [0..8], things|wall|floor|ceiling: {gt_voxels,
/// covered, recall (percent, null for an empty bin)}} (VisibleByDepth).
nlohmann::json geometry_json(const GeometryCounts& counts);
/// The same as one line of text (without the depth bins).
std::string geometry_text(const GeometryCounts& counts, int64_t dilation);
/// The depth bins as a small table (one row per group), or "" when the counts are not by depth.
std::string visible_by_depth_text(const GeometryCounts& counts);

/// The results of a dataset as JSON (all quality values in percent):
///   prq, rsq, rrq, prq_things, rsq_things, rrq_things, prq_stuff, rsq_stuff, rrq_stuff,
///   per_class: {"<class id>": {name, prq, rsq, rrq, tp, fp, fn, num_gt}} for every class with
///     TP + FP + FN > 0 or a GT segment (ignored classes left out),
///   num_images, missing_predictions: [names],
///   per_image: [{name, missing_prediction, num_gt_segments, num_pred_segments, prq, rsq, rrq,
///     prq_things, ..., per_class}],
///   options: {surface_threshold, dilation, reference_dilation, iou_threshold, ignored_classes},
///   geometry (GeometryCounts of the dataset, geometry_json; also per image).
nlohmann::json results_json(const PanopticAccumulator& acc);

/// The paper's table layout as plain text: one row PRQ RSQ RRQ for all | things | stuff, then the
/// per-class tables (PRQ, RSQ, RRQ rows over the classes, as in the appendix), then one line of
/// class-agnostic geometry.
std::string results_text(const PanopticAccumulator& acc);

/// The same tables in GitHub markdown, followed by a per-image table.
std::string results_markdown(const PanopticAccumulator& acc);

}  // namespace p3d::eval
