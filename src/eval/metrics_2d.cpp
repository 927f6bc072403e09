// SPDX-License-Identifier: MIT
#include "eval/metrics_2d.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <map>
#include <numeric>
#include <utility>

#include "core/labels.h"
#include "core/log.h"
#include "core/surface_kinds.h"
#include "data/dataset.h"
#include "model2d/detection_ops.h"
#include "model2d/model2d.h"

namespace p3d::eval {

void DepthMetrics::add(const torch::Tensor& pred_in, const torch::Tensor& gt_in) {
  TORCH_CHECK(pred_in.sizes() == gt_in.sizes(), "DepthMetrics: prediction ", pred_in.sizes(), " vs GT ", gt_in.sizes());
  const torch::Tensor valid = gt_in > 0;
  const torch::Tensor g = gt_in.index({valid}).to(torch::kDouble);
  const torch::Tensor d = pred_in.detach().index({valid}).to(torch::kDouble).clamp_min(1e-3);
  abs_rel_sum_ += ((d - g).abs() / g).sum().item<double>();
  signed_rel_sum_ += ((d - g) / g).sum().item<double>();
  sq_sum_ += (d - g).square().sum().item<double>();
  delta1_count_ += (torch::max(d / g, g / d) < 1.25).sum().item<int64_t>();
  count_ += g.numel();
  if (g.numel() > 0) {
    // torch::median takes the lower of the two middle values: the same rule for both sides.
    const double s = g.median().item<double>() / d.median().item<double>();
    scaled_abs_rel_sum_ += ((d * s - g).abs() / g).sum().item<double>();
    scale_ratios_.push_back(s);
  }
}

double DepthMetrics::abs_rel() const { return count_ ? abs_rel_sum_ / count_ : std::nan(""); }
double DepthMetrics::rmse() const { return count_ ? std::sqrt(sq_sum_ / count_) : std::nan(""); }
double DepthMetrics::signed_rel() const { return count_ ? signed_rel_sum_ / count_ : std::nan(""); }
double DepthMetrics::delta1() const { return count_ ? static_cast<double>(delta1_count_) / count_ : std::nan(""); }
double DepthMetrics::abs_rel_median_scaled() const { return count_ ? scaled_abs_rel_sum_ / count_ : std::nan(""); }

torch::Tensor mask_iou(const torch::Tensor& a, const torch::Tensor& b) {
  if (a.size(0) == 0 || b.size(0) == 0) return torch::zeros({a.size(0), b.size(0)});
  const torch::Tensor fa = a.reshape({a.size(0), -1}).to(torch::kFloat), fb = b.reshape({b.size(0), -1}).to(torch::kFloat);
  const torch::Tensor inter = torch::mm(fa, fb.t());
  const torch::Tensor uni = fa.sum(1).unsqueeze(1) + fb.sum(1).unsqueeze(0) - inter;
  return inter / uni.clamp_min(1);
}

namespace {
std::vector<int64_t> to_longs(const torch::Tensor& t) {
  const torch::Tensor c = t.to(torch::kLong).contiguous().reshape({-1});
  return {c.data_ptr<int64_t>(), c.data_ptr<int64_t>() + c.numel()};
}
}  // namespace

void DetectionAp::add(const torch::Tensor& gt_boxes, const torch::Tensor& gt_labels, const torch::Tensor& gt_masks,
                      const torch::Tensor& boxes, const torch::Tensor& scores, const torch::Tensor& labels,
                      const torch::Tensor& masks) {
  Image im;
  im.gt_labels = to_longs(gt_labels);
  im.labels = to_longs(labels);
  const torch::Tensor s = scores.to(torch::kFloat).contiguous().reshape({-1});
  im.scores.assign(s.data_ptr<float>(), s.data_ptr<float>() + s.numel());
  TORCH_CHECK(im.labels.size() == im.scores.size() && boxes.size(0) == s.numel(), "DetectionAp: ", boxes.size(0),
              " boxes, ", im.scores.size(), " scores, ", im.labels.size(), " labels");
  const auto box_areas = [](const torch::Tensor& b) {
    const torch::Tensor a = model2d::box_area(b.to(torch::kDouble).reshape({-1, 4})).contiguous();
    return std::vector<double>(a.data_ptr<double>(), a.data_ptr<double>() + a.numel());
  };
  const auto pixel_counts = [](const torch::Tensor& m) {
    const torch::Tensor a = m.flatten(1).to(torch::kDouble).sum(1).contiguous();  // [0, H, W] too
    return std::vector<double>(a.data_ptr<double>(), a.data_ptr<double>() + a.numel());
  };
  im.box_areas = box_areas(boxes);
  im.gt_areas = gt_masks.defined() && gt_masks.size(0) == gt_boxes.reshape({-1, 4}).size(0) ? pixel_counts(gt_masks)
                                                                                           : box_areas(gt_boxes);
  if (masks.defined()) im.mask_areas = pixel_counts(masks);
  im.box_iou = model2d::box_iou(boxes.to(torch::kFloat).reshape({-1, 4}), gt_boxes.to(torch::kFloat).reshape({-1, 4}));
  if (masks.defined() && gt_masks.defined()) im.mask_iou = mask_iou(masks, gt_masks);
  images_.push_back(std::move(im));
}

namespace {

bool in_range(double area, AreaRange range) {
  switch (range) {
    case AreaRange::kSmall: return area < 32.0 * 32.0;
    case AreaRange::kMedium: return area >= 32.0 * 32.0 && area < 96.0 * 96.0;
    case AreaRange::kLarge: return area >= 96.0 * 96.0;
    case AreaRange::kAll: break;
  }
  return true;
}

}  // namespace

std::map<int64_t, int64_t> DetectionAp::class_gt_counts(AreaRange range) const {
  std::map<int64_t, int64_t> num_gt;
  for (const auto& im : images_)
    for (size_t g = 0; g < im.gt_labels.size(); ++g)
      if (in_range(im.gt_areas[g], range)) ++num_gt[im.gt_labels[g]];
  return num_gt;
}

double DetectionAp::ap_at(double threshold, bool mask, AreaRange range) const {
  const std::map<int64_t, double> per_class = class_ap_at(threshold, mask, range);
  if (per_class.empty()) return std::nan("");
  double sum = 0;
  for (const auto& [cls, ap] : per_class) sum += ap;
  return sum / static_cast<double>(per_class.size());
}

std::map<int64_t, double> DetectionAp::class_ap_at(double threshold, bool mask, AreaRange range) const {
  std::map<int64_t, double> result;
  for (const auto& [cls, n_gt] : class_gt_counts(range)) {
    struct Det {
      float score;
      size_t image;
      int64_t index;
    };
    std::vector<Det> dets;
    for (size_t i = 0; i < images_.size(); ++i)
      for (size_t d = 0; d < images_[i].labels.size(); ++d)
        if (images_[i].labels[d] == cls) dets.push_back({images_[i].scores[d], i, static_cast<int64_t>(d)});
    std::stable_sort(dets.begin(), dets.end(), [](const Det& a, const Det& b) { return a.score > b.score; });
    std::vector<std::vector<char>> used(images_.size());
    for (size_t i = 0; i < images_.size(); ++i) used[i].assign(images_[i].gt_labels.size(), 0);
    std::vector<double> precision, recall;
    int64_t tp = 0, fp = 0;
    for (const Det& det : dets) {
      const Image& im = images_[det.image];
      const torch::Tensor& iou_m = mask ? im.mask_iou : im.box_iou;
      TORCH_CHECK(iou_m.defined(), "DetectionAp: mask AP requested but masks were not added");
      const auto row = iou_m[det.index].contiguous();
      const float* iou = row.data_ptr<float>();
      // Best unmatched GT of the class at IoU >= threshold, GT inside the range first: one
      // outside it is taken only when none inside qualifies.
      int64_t best = -1;
      bool best_ignored = true;
      double best_iou = threshold;
      for (size_t g = 0; g < im.gt_labels.size(); ++g) {
        if (im.gt_labels[g] != cls || used[det.image][g]) continue;
        const bool ignored = !in_range(im.gt_areas[g], range);
        if (best >= 0 && !best_ignored && ignored) continue;
        if ((best >= 0 && best_ignored && !ignored) ? iou[g] >= threshold : iou[g] >= best_iou) {
          best_iou = iou[g];
          best = static_cast<int64_t>(g);
          best_ignored = ignored;
        }
      }
      if (best >= 0) {
        used[det.image][static_cast<size_t>(best)] = 1;
        if (best_ignored) continue;  // matched GT outside the range: counts neither way
        ++tp;
      } else {
        const double area = mask ? im.mask_areas.at(static_cast<size_t>(det.index))
                                 : im.box_areas.at(static_cast<size_t>(det.index));
        if (!in_range(area, range)) continue;
        ++fp;
      }
      precision.push_back(static_cast<double>(tp) / (tp + fp));
      recall.push_back(static_cast<double>(tp) / n_gt);
    }
    for (size_t i = precision.size(); i-- > 1;) precision[i - 1] = std::max(precision[i - 1], precision[i]);
    double ap = 0;
    for (int r = 0; r <= 100; ++r) {
      const double rt = r / 100.0;
      const auto it = std::lower_bound(recall.begin(), recall.end(), rt - 1e-12);
      if (it != recall.end()) ap += precision[static_cast<size_t>(it - recall.begin())];
    }
    result[cls] = ap / 101.0;
  }
  return result;
}

double DetectionAp::ap(bool mask, AreaRange range) const {
  double s = 0;
  for (int i = 0; i < 10; ++i) s += ap_at(0.5 + 0.05 * i, mask, range);
  return s / 10;
}

namespace {
nlohmann::json number_or_null(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); }
}  // namespace

std::vector<size_t> evenly_spaced(size_t total, int64_t n) {
  const size_t k = n > 0 ? std::min(total, static_cast<size_t>(n)) : total;
  std::vector<size_t> indices(k);
  for (size_t j = 0; j < k; ++j) indices[j] = j * total / k;
  return indices;
}

nlohmann::json evaluate_model_2d(model2d::Model2dImpl& model, const data::Dataset& dataset, int64_t max_images,
                                 bool progress) {
  const bool was_training = model.is_training();
  model.eval();
  const std::vector<size_t> indices = evenly_spaced(dataset.size(), max_images);
  DepthMetrics depth;
  // The same depth errors on the GT pixels of each kind of surface and of each 1 m of GT depth:
  // where the depth map goes wrong (walls, far away) is what the 3D stage lifts from.
  constexpr int kDistanceBins = 7;
  std::array<DepthMetrics, kSurfaceKinds> by_surface;
  std::array<DepthMetrics, kDistanceBins> by_distance;
  DetectionAp ap;
  Progress bar("evaluate-2d", static_cast<int64_t>(indices.size()));
  int64_t evaluated = 0;
  for (const size_t i : indices) {
    const auto sample = dataset.try_load(i);
    if (progress) bar.advance();
    if (!sample) continue;
    const auto pred = model.predict(sample->color.unsqueeze(0)).at(0);
    torch::Tensor d = pred.depth;
    if (d.sizes() != sample->depth.sizes())  // a model whose depth size differs from the data's
      d = torch::upsample_bilinear2d(d.unsqueeze(0).unsqueeze(0), sample->depth.sizes(), false).squeeze(0).squeeze(0);
    depth.add(d, sample->depth);
    const torch::Tensor& gt_depth = sample->depth;
    for (int b = 0; b < kDistanceBins; ++b) {
      torch::Tensor in_bin = gt_depth >= b;
      if (b + 1 < kDistanceBins) in_bin = in_bin & (gt_depth < b + 1);
      by_distance[static_cast<size_t>(b)].add(d, gt_depth * in_bin);
    }
    if (sample->semantic2d.defined()) {
      const auto H = static_cast<int>(sample->semantic2d.size(0)), W = static_cast<int>(sample->semantic2d.size(1));
      const auto h = static_cast<int>(gt_depth.size(0)), w = static_cast<int>(gt_depth.size(1));
      const torch::Tensor sem = sample->semantic2d.contiguous();
      std::vector<int64_t> small = data::resize_nearest(sem.data_ptr<int64_t>(), W, H, w, h);
      for (int64_t& c : small) c = surface_kind(static_cast<int32_t>(c));
      const torch::Tensor kind = torch::from_blob(small.data(), {h, w}, torch::kInt64);
      for (int k = 0; k < kSurfaceKinds; ++k) by_surface[static_cast<size_t>(k)].add(d, gt_depth * (kind == k));
    }
    const auto K = static_cast<int64_t>(sample->instances2d.size());
    torch::Tensor gt_boxes = torch::zeros({K, 4}), gt_labels = torch::zeros({K}, torch::kLong);
    for (int64_t k = 0; k < K; ++k) {
      const auto& b = sample->instances2d[k].box;
      gt_boxes[k] = torch::tensor({b[0], b[1], b[2] + 1, b[3] + 1});
      gt_labels[k] = sample->instances2d[k].semantic;
    }
    const torch::Tensor gt_masks = K > 0 ? sample->instance_masks2d
                                         : torch::zeros({0, sample->color.size(1), sample->color.size(2)}, torch::kBool);
    ap.add(gt_boxes, gt_labels, gt_masks, pred.detections.boxes, pred.detections.scores, pred.detections.labels,
           pred.masks >= 0.5);
    ++evaluated;
  }
  if (progress) bar.finish();
  if (was_training) model.train();
  nlohmann::json per_class = nlohmann::json::object();
  const auto box50 = ap.class_ap_at(0.5, false), mask50 = ap.class_ap_at(0.5, true);
  for (const auto& [cls, n] : ap.class_gt_counts())
    per_class[std::to_string(cls)] = {{"name", class_name(static_cast<int32_t>(cls))},
                                      {"gt", n},
                                      {"box_ap50", box50.at(cls)},
                                      {"mask_ap50", mask50.at(cls)}};
  nlohmann::json by_size = nlohmann::json::object();
  for (const auto& [name, range] : {std::pair{"small", AreaRange::kSmall}, std::pair{"medium", AreaRange::kMedium},
                                    std::pair{"large", AreaRange::kLarge}}) {
    int64_t gt = 0;
    for (const auto& [cls, n] : ap.class_gt_counts(range)) gt += n;
    by_size[name] = {{"gt", gt},
                     {"box_ap", number_or_null(ap.ap(false, range))},
                     {"box_ap50", number_or_null(ap.ap_at(0.5, false, range))},
                     {"mask_ap", number_or_null(ap.ap(true, range))},
                     {"mask_ap50", number_or_null(ap.ap_at(0.5, true, range))}};
  }
  // The spread of the images' scale errors: nearest-rank percentiles (null without images).
  std::vector<double> ratios = depth.scale_ratios();
  std::sort(ratios.begin(), ratios.end());
  const auto percentile = [&](double q) -> nlohmann::json {
    if (ratios.empty()) return nullptr;
    const auto rank = static_cast<size_t>(std::ceil(q * static_cast<double>(ratios.size())));
    return ratios[std::clamp<size_t>(rank, 1, ratios.size()) - 1];
  };
  const auto depth_json = [](const DepthMetrics& m) -> nlohmann::json {
    return {{"pixels", m.pixels()},
            {"abs_rel", number_or_null(m.abs_rel())},
            {"signed_rel", number_or_null(m.signed_rel())},
            {"delta1", number_or_null(m.delta1())}};
  };
  nlohmann::json by_surface_json = nlohmann::json::object(), bins = nlohmann::json::array();
  for (int k = 0; k < kSurfaceKinds; ++k) by_surface_json[kSurfaceKindNames[k]] = depth_json(by_surface[static_cast<size_t>(k)]);
  std::vector<int> edges;
  for (int b = 0; b < kDistanceBins; ++b) {
    bins.push_back(depth_json(by_distance[static_cast<size_t>(b)]));
    edges.push_back(b);
  }
  edges.push_back(kDistanceBins);
  return {{"depth_abs_rel", number_or_null(depth.abs_rel())},
          {"depth_rmse", number_or_null(depth.rmse())},
          {"depth_delta1", number_or_null(depth.delta1())},
          {"depth_abs_rel_median_scaled", number_or_null(depth.abs_rel_median_scaled())},
          {"depth_scale_ratio", {{"p10", percentile(0.1)}, {"p50", percentile(0.5)}, {"p90", percentile(0.9)}}},
          {"box_ap", number_or_null(ap.ap(false))},
          {"box_ap50", number_or_null(ap.ap_at(0.5, false))},
          {"mask_ap", number_or_null(ap.ap(true))},
          {"mask_ap50", number_or_null(ap.ap_at(0.5, true))},
          {"num_images", evaluated},
          {"per_class", per_class},
          {"by_size", by_size},
          {"depth_by_surface", by_surface_json},
          {"depth_by_distance", {{"bin_edges_m", edges}, {"bins", bins}}}};
}

}  // namespace p3d::eval
