// SPDX-License-Identifier: MIT
// PRQ / RSQ / RRQ on hand-made volumes whose every IoU is known in closed form: a solid box of
// a x b x c surface voxels dilated by one voxel covers (a+2)(b+2)(c+2) voxels.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <unistd.h>

#include <filesystem>
#include <random>

#include "core/error.h"
#include "eval/metrics_2d.h"
#include "eval/panoptic_quality.h"
#include "eval/prediction.h"
#include "eval/report.h"
#include "test_util.h"

using namespace p3d;
using namespace p3d::eval;

namespace {

constexpr int64_t D = 32;

struct Vol {
  torch::Tensor distance = torch::full({D, D, D}, 3.0f);
  torch::Tensor semantic = torch::zeros({D, D, D}, torch::kInt32);
  torch::Tensor instance = torch::zeros({D, D, D}, torch::kInt32);
  PanopticVolume view() const { return {distance, semantic, instance}; }
  Vol clone() const {
    Vol v;
    v.distance = distance.clone();
    v.semantic = semantic.clone();
    v.instance = instance.clone();
    return v;
  }
  // Solid box [x0, x0 + sx) x ... of surface voxels with a class and an instance id.
  void box(int64_t x0, int64_t y0, int64_t z0, int64_t sx, int64_t sy, int64_t sz, int32_t c, int32_t id) {
    using torch::indexing::Slice;
    const std::vector<torch::indexing::TensorIndex> idx{Slice(x0, x0 + sx), Slice(y0, y0 + sy), Slice(z0, z0 + sz)};
    distance.index_put_(idx, 0.0f);
    semantic.index_put_(idx, c);
    instance.index_put_(idx, id);
  }
};

torch::Tensor full_mask() { return torch::ones({D, D, D}, torch::kBool); }

ImageResult run(const Vol& gt, const Vol& pred, PanopticQualityOptions o = PanopticQualityOptions()) {
  const PanopticVolume p = pred.view();
  return evaluate_image(gt.view(), &p, full_mask(), o, "test");
}

class PanopticQuality : public ::testing::Test {
 protected:
  void SetUp() override { torch::manual_seed(0); }
};

}  // namespace

TEST_F(PanopticQuality, SegmentsFollowTheDefinition) {
  Vol v;
  v.box(2, 2, 2, 4, 4, 4, kChair, 7);
  v.semantic[2][2][2] = kTable;           // minority label inside the chair: class stays chair
  v.box(10, 10, 10, 3, 1, 1, kWall, 3);   // wall voxels with two instance ids: one wall segment
  v.box(10, 20, 10, 3, 1, 1, kWall, 4);
  v.box(20, 20, 20, 2, 2, 2, kCeiling, 0);  // ignored on 3D-Front
  v.distance[2][2][3] = 1.0f;             // |d| = 1 is not surface
  v.box(25, 2, 2, 2, 2, 2, 0, 9);         // an instance with no thing label: no segment
  const auto segs = extract_segments(v.view(), full_mask(), PanopticQualityOptions::for_dataset("front3d"));
  ASSERT_EQ(segs.size(), 2u);
  EXPECT_EQ(segs[0].id, 7);
  EXPECT_EQ(segs[0].semantic, kChair);
  EXPECT_EQ(segs[0].surface_voxels, 63);
  EXPECT_EQ(segs[0].voxels.size(), 216u);  // 6^3
  EXPECT_EQ(segs[0].box, (std::array<int32_t, 6>{1, 1, 1, 6, 6, 6}));
  EXPECT_EQ(segs[1].semantic, kWall);
  EXPECT_EQ(segs[1].id, 0);
  EXPECT_EQ(segs[1].voxels.size(), 2u * 5 * 3 * 3);
  // Matterport counts the ceiling.
  const auto mp = extract_segments(v.view(), full_mask(), PanopticQualityOptions::for_dataset("matterport"));
  ASSERT_EQ(mp.size(), 3u);
  EXPECT_EQ(mp[2].semantic, kCeiling);
  EXPECT_EQ(mp[2].voxels.size(), 64u);
  // The frustum mask cuts the dilated segment; a segment outside it disappears.
  torch::Tensor mask = full_mask();
  mask.index_put_({torch::indexing::Slice(0, 4)}, false);
  const auto cut = extract_segments(v.view(), mask, PanopticQualityOptions());
  EXPECT_EQ(cut[0].voxels.size(), 3u * 6 * 6);
  mask.index_put_({torch::indexing::Slice(0, 8)}, false);
  EXPECT_EQ(extract_segments(v.view(), mask, PanopticQualityOptions())[0].semantic, kWall);
}

TEST_F(PanopticQuality, ReferenceDilationIsShiftedByOneVoxel) {
  Vol v;
  v.box(0, 5, 5, 2, 2, 2, kBed, 1);  // touches the grid border at x = 0
  const auto sym = extract_segments(v.view(), full_mask(), PanopticQualityOptions());
  const auto ref = extract_segments(v.view(), full_mask(), PanopticQualityOptions().reference_dilation(true));
  EXPECT_EQ(sym[0].box, (std::array<int32_t, 6>{0, 4, 4, 2, 7, 7}));
  EXPECT_EQ(ref[0].box, (std::array<int32_t, 6>{0, 5, 5, 3, 8, 8}));
  EXPECT_EQ(sym[0].voxels.size(), 3u * 4 * 4);  // x = -1 falls off the grid
  EXPECT_EQ(ref[0].voxels.size(), 4u * 4 * 4);
}

TEST_F(PanopticQuality, PerfectPredictionScoresOne) {
  Vol gt;
  gt.box(2, 2, 2, 4, 4, 4, kChair, 1);
  gt.box(10, 2, 2, 5, 3, 4, kTable, 2);
  gt.box(0, 20, 0, D, 2, D, kFloor, 0);
  const ImageResult r = run(gt, gt);
  const PanopticSummary s = summarize(r.stats, PanopticQualityOptions());
  EXPECT_DOUBLE_EQ(s.prq, 1.0);
  EXPECT_DOUBLE_EQ(s.rsq, 1.0);
  EXPECT_DOUBLE_EQ(s.rrq, 1.0);
  EXPECT_EQ(s.num_classes, 3);
  EXPECT_EQ(s.num_thing_classes, 2);
  EXPECT_EQ(s.num_stuff_classes, 1);
  EXPECT_EQ(r.stats.per_class[kChair].tp, 1);
}

TEST_F(PanopticQuality, ShiftedObjectHasTheClosedFormIoU) {
  Vol gt, pred;
  gt.box(5, 5, 5, 4, 4, 4, kSofa, 1);
  pred.box(6, 5, 5, 4, 4, 4, kSofa, 1);  // shifted by one voxel: IoU = (a+1)/(a+3) = 5/7
  const ImageResult r = run(gt, pred);
  EXPECT_NEAR(r.stats.per_class[kSofa].iou_sum, 5.0 / 7.0, 1e-12);
  const PanopticSummary s = summarize(r.stats, PanopticQualityOptions());
  EXPECT_NEAR(s.prq, 5.0 / 7.0, 1e-12);
  EXPECT_NEAR(s.rsq, 5.0 / 7.0, 1e-12);
  EXPECT_DOUBLE_EQ(s.rrq, 1.0);
  // Shifted by 4: IoU = 2/10 < 0.25: a FN and a FP.
  Vol far;
  far.box(9, 5, 5, 4, 4, 4, kSofa, 1);
  const ImageResult f = run(gt, far);
  EXPECT_EQ(f.stats.per_class[kSofa].tp, 0);
  EXPECT_EQ(f.stats.per_class[kSofa].fp, 1);
  EXPECT_EQ(f.stats.per_class[kSofa].fn, 1);
  EXPECT_DOUBLE_EQ(summarize(f.stats, PanopticQualityOptions()).prq, 0.0);
}

TEST_F(PanopticQuality, IoUOfExactlyAQuarterDoesNotMatch) {
  Vol gt, pred;
  gt.box(5, 5, 5, 3, 3, 3, kBed, 1);
  pred.box(8, 5, 5, 3, 3, 3, kBed, 1);  // (a+2-s)/(a+2+s) = 2/8
  const auto g = extract_segments(gt.view(), full_mask(), PanopticQualityOptions());
  const auto p = extract_segments(pred.view(), full_mask(), PanopticQualityOptions());
  EXPECT_DOUBLE_EQ(segment_iou(g[0], p[0], {D, D, D}), 0.25);
  EXPECT_EQ(run(gt, pred).stats.per_class[kBed].tp, 0);
  EXPECT_EQ(run(gt, pred, PanopticQualityOptions().iou_threshold(0.2)).stats.per_class[kBed].tp, 1);
}

TEST_F(PanopticQuality, MissedObjectAndFalsePositive) {
  Vol gt, pred;
  gt.box(2, 2, 2, 4, 4, 4, kChair, 1);
  gt.box(12, 2, 2, 4, 4, 4, kChair, 2);
  pred.box(2, 2, 2, 4, 4, 4, kChair, 5);  // the second chair is missed
  const ClassStats missed = run(gt, pred).stats.per_class[kChair];
  EXPECT_EQ(missed.tp, 1);
  EXPECT_EQ(missed.fn, 1);
  EXPECT_NEAR(missed.prq(), 1.0 / 1.5, 1e-12);
  EXPECT_DOUBLE_EQ(missed.rsq(), 1.0);
  EXPECT_NEAR(missed.rrq(), 1.0 / 1.5, 1e-12);
  // The reverse: one chair too many.
  const ClassStats extra = run(pred, gt).stats.per_class[kChair];
  EXPECT_EQ(extra.tp, 1);
  EXPECT_EQ(extra.fp, 1);
  EXPECT_NEAR(extra.prq(), 1.0 / 1.5, 1e-12);
  // A false positive of a class absent from the ground truth counts for that class only, and
  // that class is not part of the average.
  Vol lamp = gt.clone();
  lamp.box(20, 20, 20, 3, 3, 3, kLamp, 9);
  const ImageResult r = run(gt, lamp);
  EXPECT_EQ(r.stats.per_class[kLamp].fp, 1);
  EXPECT_DOUBLE_EQ(summarize(r.stats, PanopticQualityOptions()).prq, 1.0);
}

TEST_F(PanopticQuality, WrongClassIsAFalseNegativeAndAFalsePositive) {
  Vol gt, pred;
  gt.box(2, 2, 2, 4, 4, 4, kTable, 1);
  gt.box(0, 20, 0, D, 2, D, kFloor, 0);
  pred = gt.clone();
  pred.semantic.index_put_({pred.instance == 1}, kDesk);
  const ImageResult r = run(gt, pred);
  EXPECT_EQ(r.stats.per_class[kTable].fn, 1);
  EXPECT_EQ(r.stats.per_class[kDesk].fp, 1);
  const PanopticSummary s = summarize(r.stats, PanopticQualityOptions());
  EXPECT_DOUBLE_EQ(s.prq_things, 0.0);
  EXPECT_DOUBLE_EQ(s.prq_stuff, 1.0);
  EXPECT_DOUBLE_EQ(s.prq, 0.5);  // mean over table and floor
}

TEST_F(PanopticQuality, MergedAndSplitInstances) {
  // Two adjacent 4^3 chairs; their union dilated is 10 x 6 x 6 = 360, each one 216: IoU 0.6.
  Vol two, one;
  two.box(2, 2, 2, 4, 4, 4, kChair, 1);
  two.box(6, 2, 2, 4, 4, 4, kChair, 2);
  one.box(2, 2, 2, 8, 4, 4, kChair, 1);
  const ClassStats merged = run(two, one).stats.per_class[kChair];
  EXPECT_EQ(merged.tp, 1);
  EXPECT_EQ(merged.fn, 1);
  EXPECT_EQ(merged.fp, 0);
  EXPECT_NEAR(merged.prq(), 0.6 / 1.5, 1e-12);
  const ClassStats split = run(one, two).stats.per_class[kChair];
  EXPECT_EQ(split.tp, 1);
  EXPECT_EQ(split.fp, 1);
  EXPECT_NEAR(split.prq(), 0.6 / 1.5, 1e-12);
}

TEST_F(PanopticQuality, GreedyMatchingTakesTheLargestIoUFirst) {
  // Prediction 1, a one-voxel slab beside the cabinet (dilated IoU 72/252 > 0.25), comes first in
  // id order; prediction 2 is exact. The reference script takes the first pair above the
  // threshold; the paper's greedy search for the maximum IoU takes the exact one.
  Vol gt, pred;
  gt.box(5, 5, 5, 4, 4, 4, kCabinet, 1);
  pred.box(9, 5, 5, 1, 4, 4, kCabinet, 1);
  pred.box(5, 5, 5, 4, 4, 4, kCabinet, 2);
  const auto g = extract_segments(gt.view(), full_mask(), PanopticQualityOptions());
  const auto p = extract_segments(pred.view(), full_mask(), PanopticQualityOptions());
  EXPECT_DOUBLE_EQ(segment_iou(g[0], p[0], {D, D, D}), 72.0 / 252.0);
  const ImageResult r = run(gt, pred);
  ASSERT_EQ(r.matches.size(), 1u);
  EXPECT_DOUBLE_EQ(r.matches[0].iou, 1.0);
  EXPECT_EQ(r.stats.per_class[kCabinet].fp, 1);
}

TEST_F(PanopticQuality, InvariantToInstanceIdRenumbering) {
  Vol gt, pred;
  std::mt19937 rng(0);
  for (int k = 0; k < 6; ++k) {
    const int32_t c = 1 + static_cast<int32_t>(rng() % 9);
    gt.box(1 + 5 * (k % 6), 2 + (k % 2) * 12, 3, 4, 5, 4, c, k + 1);
    pred.box(1 + 5 * (k % 6) + static_cast<int64_t>(rng() % 2), 2 + (k % 2) * 12, 3, 4, 5, 4,
             k == 3 ? kLamp : c, k + 1);
  }
  const ImageResult a = run(gt, pred);
  Vol renumbered = pred.clone();
  const std::vector<int32_t> ids{0, 1000, 17, 3, 99999, 5, 2};  // id k -> ids[k]
  for (int k = 1; k <= 6; ++k) renumbered.instance.index_put_({pred.instance == k}, ids[k]);
  const ImageResult b = run(gt, renumbered);
  for (int c = 0; c < kNumClasses; ++c) {
    EXPECT_EQ(a.stats.per_class[c].tp, b.stats.per_class[c].tp) << c;
    EXPECT_EQ(a.stats.per_class[c].fp, b.stats.per_class[c].fp) << c;
    EXPECT_EQ(a.stats.per_class[c].fn, b.stats.per_class[c].fn) << c;
    EXPECT_DOUBLE_EQ(a.stats.per_class[c].iou_sum, b.stats.per_class[c].iou_sum) << c;
  }
  EXPECT_GT(a.stats.per_class[kLamp].fp + a.stats.per_class[kLamp].tp, 0);
}

TEST_F(PanopticQuality, MissingPredictionAndDatasetAccumulation) {
  Vol gt;
  gt.box(2, 2, 2, 4, 4, 4, kChair, 1);
  PanopticAccumulator acc(PanopticQualityOptions::for_dataset("front3d"));
  acc.add(run(gt, gt));
  acc.add(evaluate_image(gt.view(), nullptr, full_mask(), acc.options(), "a/0002"));
  EXPECT_TRUE(acc.images()[1].missing_prediction);
  EXPECT_EQ(acc.images()[1].stats.per_class[kChair].fn, 1);
  // Statistics are summed over images before the ratio (not a mean of per-image PRQ).
  EXPECT_NEAR(acc.summary().prq, 1.0 / 1.5, 1e-12);
  const nlohmann::json j = results_json(acc);
  EXPECT_EQ(j["num_images"], 2);
  EXPECT_NEAR(j["prq"].get<double>(), 100.0 / 1.5, 1e-9);
  EXPECT_EQ(j["per_class"]["3"]["tp"], 1);
  EXPECT_EQ(j["per_class"]["3"]["fn"], 1);
  EXPECT_EQ(j["missing_predictions"], nlohmann::json::array({"a/0002"}));
  EXPECT_DOUBLE_EQ(j["per_image"][0]["prq"].get<double>(), 100.0);
  EXPECT_DOUBLE_EQ(j["per_image"][1]["prq"].get<double>(), 0.0);
  EXPECT_NE(results_text(acc).find("66.67"), std::string::npos) << results_text(acc);
  EXPECT_NE(results_markdown(acc).find("| a/0002 | 0.00"), std::string::npos);
}

TEST_F(PanopticQuality, BadLabelsAreInputErrors) {
  Vol v;
  v.box(2, 2, 2, 1, 1, 1, 13, 0);
  const std::string msg =
      test::input_error_of([&] { extract_segments(v.view(), full_mask(), PanopticQualityOptions(), "p.npz"); });
  EXPECT_NE(msg.find("p.npz: semantic label 13"), std::string::npos) << msg;
  EXPECT_NE(msg.find("(2, 2, 2)"), std::string::npos) << msg;
  Vol u;
  u.semantic[0][0][0] = 200;  // not a surface voxel: ignored
  EXPECT_TRUE(extract_segments(u.view(), full_mask(), PanopticQualityOptions()).empty());
}

TEST_F(PanopticQuality, PredictionFilesRoundTrip) {
  const std::string dir = ::testing::TempDir() + "/p3d_pred_" + std::to_string(::getpid());
  std::filesystem::remove_all(dir);
  Vol v;
  v.box(2, 3, 4, 3, 2, 1, kDresser, 70000);
  v.distance[0][1][2] = -2.5f;
  const std::string path = prediction_path(dir, "scene_a/0042");
  EXPECT_EQ(path, dir + "/scene_a/prediction_0042.npz");
  for (bool compressed : {true, false}) {
    write_prediction(path, v.view(), compressed);
    const PanopticVolume r = read_prediction(path, {D, D, D});
    EXPECT_EQ(r.distance.scalar_type(), torch::kFloat32);
    EXPECT_EQ(r.semantic.scalar_type(), torch::kInt32);
    EXPECT_TRUE(torch::equal(r.distance, v.distance));
    EXPECT_TRUE(torch::equal(r.semantic, v.semantic));
    EXPECT_TRUE(torch::equal(r.instance, v.instance));
  }
  // uint8 labels are written as int32.
  write_prediction(path, {v.distance, v.semantic.to(torch::kUInt8), v.instance.clamp_max(255).to(torch::kUInt8)});
  EXPECT_EQ(read_prediction(path, {D, D, D}).instance[2][3][4].item<int32_t>(), 255);
  std::string msg = test::input_error_of([&] { read_prediction(path, {D, D, 16}); });
  EXPECT_NE(msg.find(path + ": key 'distance'"), std::string::npos) << msg;
  msg = test::input_error_of([&] { read_prediction(dir + "/nope.npz", {D, D, D}); });
  EXPECT_NE(msg.find("nope.npz"), std::string::npos) << msg;
  std::filesystem::remove_all(dir);
}

TEST(DepthMetrics, HandComputedValues) {
  // Valid pixels: g = 2, 4, 1 (0 and NaN ground truth skipped).
  const float gt[5] = {2.0f, 4.0f, 0.0f, 1.0f, NAN};
  const float pred[5] = {2.2f, 3.0f, 9.0f, 1.3f, 1.0f};
  const torch::Tensor p = torch::from_blob(const_cast<float*>(pred), {1, 5}, torch::kFloat32);
  const torch::Tensor g = torch::from_blob(const_cast<float*>(gt), {1, 5}, torch::kFloat32);
  DepthMetrics m;
  m.add(p, g);
  EXPECT_EQ(m.pixels(), 3);
  EXPECT_NEAR(m.abs_rel(), (0.1 + 0.25 + 0.3) / 3, 1e-6);
  EXPECT_NEAR(m.rmse(), std::sqrt((0.04 + 1.0 + 0.09) / 3), 1e-6);
  EXPECT_NEAR(m.delta1(), 1.0 / 3, 1e-12);  // 1.1 yes; 4/3 and 1.3 no
  m.add(g, g);  // a perfect map: per-pixel accumulation over both
  EXPECT_EQ(m.pixels(), 6);
  EXPECT_NEAR(m.delta1(), 4.0 / 6, 1e-12);
  EXPECT_NEAR(m.abs_rel(), (0.1 + 0.25 + 0.3) / 6, 1e-6);
  // Median scaling: s = median(2, 4, 1) / median(2.2, 3, 1.3) = 2 / 2.2 scales the first map to
  // 2, 2.727.., 1.1818..: |.| / g = 0, 0.31818.., 0.18181.. (sum 0.5); the perfect map has s = 1.
  ASSERT_EQ(m.scale_ratios().size(), 2u);
  EXPECT_NEAR(m.scale_ratios()[0], 2.0 / 2.2, 1e-6);
  EXPECT_NEAR(m.scale_ratios()[1], 1.0, 1e-12);
  EXPECT_NEAR(m.abs_rel_median_scaled(), 0.5 / 6, 1e-6);
  // Twice too far everywhere: abs-rel 1, nothing left once scaled.
  DepthMetrics twice;
  twice.add(g * 2, g);
  EXPECT_NEAR(twice.abs_rel(), 1.0, 1e-6);
  EXPECT_NEAR(twice.abs_rel_median_scaled(), 0.0, 1e-6);
  EXPECT_NEAR(twice.scale_ratios().at(0), 0.5, 1e-6);
  // An image without valid pixels adds no ratio.
  twice.add(torch::ones({1, 2}), torch::zeros({1, 2}));
  EXPECT_EQ(twice.scale_ratios().size(), 1u);
}

// The visible surface by camera depth on a hand-made case, z slice k at depth 0.3 k m: a wall
// plane at z = 3 (0.9 m, bin 0), of which x in [12, 16) lies outside the observed region; a floor
// patch at z = 12 (3.6 m, bin 3); an object at z = 20 (6.0 m, bin 6); a ceiling patch at z = 28
// (8.4 m: the last bin, 7, takes all beyond); an unlabelled surface patch (no group). The
// prediction has the wall and two of the object's four columns, whose one-voxel dilation covers
// three. Counts and recall per bin, the sum of two images, JSON and text.
TEST_F(PanopticQuality, VisibleSurfaceRecallByCameraDepth) {
  Vol gt, pred;
  gt.box(0, 0, 3, 16, D, 1, kWall, 0);
  gt.box(0, 0, 12, 8, 8, 1, kFloor, 0);
  gt.box(20, 20, 20, 4, 4, 1, 3, 1);
  gt.box(0, 0, 28, 4, 4, 1, kCeiling, 0);
  gt.box(28, 28, 8, 2, 2, 1, 0, 0);  // unlabelled surface
  pred.box(0, 0, 3, 16, D, 1, kWall, 0);
  pred.box(20, 20, 20, 2, 4, 1, 3, 1);
  torch::Tensor observed = torch::ones({D, D, D}, torch::kBool);
  observed.narrow(0, 12, 4).fill_(false);
  std::vector<double> slice_depth;
  for (int64_t k = 0; k < D; ++k) slice_depth.push_back(0.3 * static_cast<double>(k));
  const PanopticVolume pv = pred.view();
  PanopticQualityOptions o;
  o.ignored_classes({kFreeSpace});  // the ceiling counts (ignored by default, as 3D-Front's)
  const ImageResult r = evaluate_image(gt.view(), &pv, full_mask(), o, "depth", observed, slice_depth);
  ASSERT_TRUE(r.geometry.by_depth);
  const VisibleByDepth& v = r.geometry.visible;
  VisibleByDepth expected;
  expected.gt[1][0] = 12 * D;  // wall, observed part
  expected.covered[1][0] = 12 * D;
  expected.gt[2][3] = 64;  // floor
  expected.gt[0][6] = 16;  // the object
  expected.covered[0][6] = 12;
  expected.gt[3][7] = 16;  // ceiling
  EXPECT_EQ(v.gt, expected.gt);
  EXPECT_EQ(v.covered, expected.covered);
  // Without slice depths or without the observed region: no bins.
  EXPECT_FALSE(evaluate_image(gt.view(), &pv, full_mask(), o, "plain", observed).geometry.by_depth);
  EXPECT_FALSE(evaluate_image(gt.view(), &pv, full_mask(), o, "plain", {}, slice_depth).geometry.by_depth);
  // An empty prediction covers nothing; sums add per bin; one image without bins ends them.
  const ImageResult none = evaluate_image(gt.view(), nullptr, full_mask(), o, "none", observed, slice_depth);
  ASSERT_TRUE(none.geometry.by_depth);
  EXPECT_EQ(none.geometry.visible.gt, expected.gt);
  EXPECT_EQ(none.geometry.visible.covered[1][0], 0);
  PanopticAccumulator acc(o);
  acc.add(r);
  acc.add(none);
  const GeometryCounts total = acc.geometry_totals();
  ASSERT_TRUE(total.by_depth);
  EXPECT_EQ(total.visible.gt[1][0], 2 * 12 * D);
  EXPECT_EQ(total.visible.covered[1][0], 12 * D);
  const nlohmann::json j = results_json(acc)["geometry"]["visible_by_depth"];
  EXPECT_EQ(j["bin_edges_m"], nlohmann::json({0, 1, 2, 3, 4, 5, 6, 7, 8}));
  EXPECT_DOUBLE_EQ(j["wall"]["recall"][0].get<double>(), 50.0);
  EXPECT_TRUE(j["wall"]["recall"][1].is_null());
  EXPECT_DOUBLE_EQ(j["things"]["recall"][6].get<double>(), 37.5);
  EXPECT_DOUBLE_EQ(j["floor"]["recall"][3].get<double>(), 0.0);
  EXPECT_EQ(j["ceiling"]["gt_voxels"][7], 32);
  const std::string text = results_text(acc);
  EXPECT_NE(text.find("Visible surface recall by camera depth"), std::string::npos) << text;
  EXPECT_NE(text.find("wall        50.0 (   768)"), std::string::npos) << text;
  acc.add(run(gt, pred, o));
  EXPECT_FALSE(acc.geometry_totals().by_depth);
  EXPECT_FALSE(results_json(acc)["geometry"].contains("visible_by_depth"));
  EXPECT_EQ(visible_by_depth_text(acc.geometry_totals()), "");
}

// Class-agnostic geometry on a hand-made case: a ground-truth plane z = 3 of 32 x 32 voxels, the
// prediction the same plane one voxel off (z = 4, within the one-voxel box) plus a 2 x 2 patch far
// from any ground truth (z = 10). Precision 1024 / 1028, recall 1. Ground-truth ceiling voxels
// (front3d ignores the ceiling) and voxels outside the frustum mask count on neither side;
// unlabelled surface voxels count.
TEST_F(PanopticQuality, GeometryCountsSurfaceVoxelsNearTheOtherSide) {
  Vol gt, pred;
  gt.box(0, 0, 3, D, D, 1, 10, 0);
  pred.box(0, 0, 4, D, D, 1, 0, 0);  // unlabelled
  pred.box(0, 0, 10, 2, 2, 1, 3, 7);
  const PanopticQualityOptions o = PanopticQualityOptions::for_dataset("front3d");
  ImageResult r = run(gt, pred, o);
  EXPECT_EQ(r.geometry.gt, D * D);
  EXPECT_EQ(r.geometry.pred, D * D + 4);
  EXPECT_EQ(r.geometry.gt_covered, D * D);
  EXPECT_EQ(r.geometry.pred_correct, D * D);
  EXPECT_DOUBLE_EQ(r.geometry.precision(), 1024.0 / 1028.0);
  EXPECT_DOUBLE_EQ(r.geometry.recall(), 1.0);
  EXPECT_NEAR(r.geometry.f1(), 2 * (1024.0 / 1028.0) / (1 + 1024.0 / 1028.0), 1e-12);
  // Two voxels off is outside the box: nothing near on either side.
  Vol far;
  far.box(0, 0, 5, D, D, 1, 10, 0);
  EXPECT_EQ(run(gt, far, o).geometry.pred_correct, 0);
  EXPECT_EQ(run(gt, far, o).geometry.gt_covered, 0);
  // A ceiling row of the ground truth and a half outside the frustum are left out.
  Vol ceiling = gt.clone();
  ceiling.box(0, 0, 3, 1, D, 1, kCeiling, 0);
  torch::Tensor mask = full_mask();
  mask.narrow(1, 0, D / 2).fill_(false);
  const PanopticVolume pv = pred.view();
  const ImageResult half = evaluate_image(ceiling.view(), &pv, mask, o, "half");
  EXPECT_EQ(half.geometry.gt, (D - 1) * (D / 2));
  EXPECT_EQ(half.geometry.pred, D * (D / 2));  // the patch at y < 2 is outside
  // Accumulated over images as counts; an empty prediction covers nothing.
  PanopticAccumulator acc(o);
  acc.add(r);
  acc.add(evaluate_image(gt.view(), nullptr, full_mask(), o, "none"));
  EXPECT_EQ(acc.geometry_totals().gt, 2 * D * D);
  EXPECT_DOUBLE_EQ(acc.geometry_totals().recall(), 0.5);
  EXPECT_DOUBLE_EQ(acc.geometry_totals().precision(), 1024.0 / 1028.0);
  const nlohmann::json j = results_json(acc);
  EXPECT_DOUBLE_EQ(j["geometry"]["recall"].get<double>(), 50.0);
  EXPECT_EQ(j["per_image"][1]["geometry"]["pred_voxels"], 0);
  EXPECT_NE(results_text(acc).find("Geometry (class-agnostic"), std::string::npos);
  EXPECT_FALSE(j["geometry"].contains("observed"));
  // Split by the region the camera observed: here x <= 16 at z <= 4 (a region is given, not
  // computed: eval::observed_region has its own test).
  torch::Tensor observed = torch::zeros({D, D, D}, torch::kBool);
  observed.narrow(0, 0, 17).narrow(2, 0, 5).fill_(true);
  const ImageResult split = evaluate_image(gt.view(), &pv, full_mask(), o, "split", observed);
  ASSERT_TRUE(split.geometry.split);
  EXPECT_EQ(split.geometry.observed.gt, 17 * D);
  EXPECT_EQ(split.geometry.observed.pred, 17 * D);
  EXPECT_EQ(split.geometry.observed.pred_correct, 17 * D);
  EXPECT_EQ(split.geometry.observed.gt_covered, 17 * D);
  EXPECT_EQ(split.geometry.occluded().gt, D * D - 17 * D);
  EXPECT_EQ(split.geometry.occluded().pred, D * D + 4 - 17 * D);  // the far patch is occluded
  EXPECT_EQ(split.geometry.occluded().pred_correct, D * D - 17 * D);
  PanopticAccumulator both(o);
  both.add(split);
  EXPECT_TRUE(both.geometry_totals().split);
  EXPECT_NEAR(results_json(both)["geometry"]["occluded"]["precision"].get<double>(), 100.0 * 480 / 484, 1e-9);
  both.add(r);  // an image without the split: the sum has none
  EXPECT_FALSE(both.geometry_totals().split);
}
