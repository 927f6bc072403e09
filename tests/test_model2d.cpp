// SPDX-License-Identifier: MIT
// The 2D stage: detection ops against hand-computed values, losses on hand-made inputs, the model's
// shapes/determinism/checkpoints, one optimisation step, metrics and the trainer on a tiny model.
#include <ATen/autocast_mode.h>
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>

#include "core/config.h"
#include "core/error.h"
#include "core/labels.h"
#include "core/module_state.h"
#include "data/dataset.h"
#include "data/tensor_convert.h"
#include "eval/metrics_2d.h"
#include "io/exr.h"
#include "io/image.h"
#include "io/npy.h"
#include "model2d/autocast.h"
#include "model2d/conv2d.h"
#include "model2d/detection_ops.h"
#include "model2d/group_norm.h"
#include "model2d/model2d.h"
#include "sparse/ops.h"
#include "test_models.h"
#include "test_util.h"
#include "train/trainer2d.h"

using namespace p3d;
using namespace p3d::model2d;
namespace fs = std::filesystem;

namespace {

class Model2dTest : public ::testing::Test {
 protected:
  void SetUp() override { torch::manual_seed(0); }
};

/// A tiny model (64x48 input, 32x24 depth) so that every test runs in well under a second.
nlohmann::json tiny_config() { return test::tiny_model2d_config(); }

Model2dOptions tiny_options() { return Model2dOptions::from_config(Config::from_json(tiny_config(), "tiny")); }

/// A fixed batch at 128x96: two images with one box instance each and a smooth depth map.
Batch2d tiny_batch() {
  torch::manual_seed(1);
  Batch2d b;
  b.images = torch::randn({2, 3, 96, 128});
  b.depth = 1.0 + torch::rand({2, 24, 32});
  for (int i = 0; i < 2; ++i) {
    InstanceTargets t;
    const float x1 = 20.0f + 30 * i, y1 = 16, x2 = x1 + 48, y2 = 70;
    t.boxes = torch::tensor({x1, y1, x2, y2}).view({1, 4});
    t.labels = torch::tensor({int64_t{3 + i}});
    t.masks = torch::zeros({1, 96, 128});
    t.masks.index_put_({0, torch::indexing::Slice(16, 70), torch::indexing::Slice(int64_t(x1), int64_t(x2))}, 1.0f);
    b.instances.push_back(t);
  }
  return b;
}

/// paste_masks as it was first written (a grid_sample over the whole image, zero outside the
/// box): the reference the direct kernel must match.
torch::Tensor paste_masks_by_grid_sample(const torch::Tensor& mask_probs, const torch::Tensor& boxes, int64_t out_h,
                                         int64_t out_w, double scale) {
  namespace F = torch::nn::functional;
  const int64_t D = mask_probs.size(0);
  const torch::Tensor b = boxes.to(torch::kFloat) * scale;
  const torch::Tensor xs = torch::arange(out_w, torch::kFloat) + 0.5, ys = torch::arange(out_h, torch::kFloat) + 0.5;
  const torch::Tensor w = (b.select(1, 2) - b.select(1, 0)).clamp_min(1e-6).unsqueeze(1);
  const torch::Tensor h = (b.select(1, 3) - b.select(1, 1)).clamp_min(1e-6).unsqueeze(1);
  const torch::Tensor u = (xs.unsqueeze(0) - b.select(1, 0).unsqueeze(1)) / w * 2 - 1;
  const torch::Tensor v = (ys.unsqueeze(0) - b.select(1, 1).unsqueeze(1)) / h * 2 - 1;
  const torch::Tensor grid =
      torch::stack({u.unsqueeze(1).expand({D, out_h, out_w}), v.unsqueeze(2).expand({D, out_h, out_w})}, 3);
  const torch::Tensor out = F::grid_sample(mask_probs.unsqueeze(1), grid,
                                           F::GridSampleFuncOptions().mode(torch::kBilinear).padding_mode(torch::kBorder).align_corners(false))
                                .squeeze(1);
  return out * ((u.abs() <= 1).unsqueeze(1) & (v.abs() <= 1).unsqueeze(2));
}

/// Gradients of sum(f(inputs) * probe) w.r.t. each input (a fixed random linear functional).
std::vector<torch::Tensor> gradients(const std::function<torch::Tensor(const std::vector<torch::Tensor>&)>& f,
                                     const std::vector<torch::Tensor>& inputs, const torch::Tensor& probe) {
  std::vector<torch::Tensor> leaves;
  for (const auto& x : inputs) leaves.push_back(x.detach().clone().requires_grad_(true));
  (f(leaves) * probe).sum().backward();
  std::vector<torch::Tensor> g;
  for (const auto& l : leaves) g.push_back(l.grad());
  return g;
}

/// Central difference (f(x + h e_i) - f(x - h e_i)) / 2h of a scalar f in element i of x (x is
/// changed in place and restored).
double central_difference(const std::function<torch::Tensor(const torch::Tensor&)>& f, const torch::Tensor& x, int64_t i,
                          double h) {
  auto flat = x.view({-1});
  const double v = flat[i].item<double>();
  flat[i] = v + h;
  const double up = f(x).item<double>();
  flat[i] = v - h;
  const double down = f(x).item<double>();
  flat[i] = v;
  return (up - down) / (2 * h);
}

std::string temp_dir(const std::string& name) {
  const fs::path p = fs::temp_directory_path() / ("p3d_model2d_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(p);
  fs::create_directories(p);
  return p.string();
}

}  // namespace

// ---------------- ops ----------------

TEST_F(Model2dTest, BoxIouHandValues) {
  const auto a = torch::tensor({0.f, 0.f, 10.f, 10.f}).view({1, 4});
  const auto b = torch::tensor({1.f, 1.f, 11.f, 11.f, 20.f, 20.f, 30.f, 30.f, 0.f, 0.f, 10.f, 5.f}).view({3, 4});
  const auto iou = box_iou(a, b);
  EXPECT_NEAR(iou[0][0].item<float>(), 81.0 / 119.0, 1e-6);
  EXPECT_EQ(iou[0][1].item<float>(), 0.0f);
  EXPECT_NEAR(iou[0][2].item<float>(), 0.5, 1e-6);
}

TEST_F(Model2dTest, NmsHandValues) {
  const auto boxes = torch::tensor({0.f, 0.f, 10.f, 10.f, 1.f, 1.f, 11.f, 11.f, 20.f, 20.f, 30.f, 30.f, 0.f, 0.f, 10.f, 10.5f})
                         .view({4, 4});
  const auto scores = torch::tensor({0.9f, 0.8f, 0.7f, 0.95f});
  // IoU(3, 0) = 100 / 105 = 0.952, IoU(3, 1) = 85.5 / 119.5 = 0.715, IoU(0, 1) = 0.681.
  auto keep = nms(boxes, scores, 0.5);
  EXPECT_TRUE(torch::equal(keep, torch::tensor({int64_t{3}, int64_t{2}})));
  keep = nms(boxes, scores, 0.96);
  EXPECT_TRUE(torch::equal(keep, torch::tensor({int64_t{3}, int64_t{0}, int64_t{1}, int64_t{2}})));
  keep = nms(boxes, scores, 0.7);  // 0 is removed by 3 (0.952); 1 by 3 (0.715 > 0.7)
  EXPECT_TRUE(torch::equal(keep, torch::tensor({int64_t{3}, int64_t{2}})));
  keep = nms(boxes, scores, 0.72);  // 1 survives 3 (0.715) and 0 is gone, so 1 stays
  EXPECT_TRUE(torch::equal(keep, torch::tensor({int64_t{3}, int64_t{1}, int64_t{2}})));
  // Different labels never suppress each other.
  const auto labels = torch::tensor({int64_t{1}, int64_t{1}, int64_t{1}, int64_t{2}});
  keep = batched_nms(boxes, scores, labels, 0.5);
  EXPECT_TRUE(torch::equal(keep, torch::tensor({int64_t{3}, int64_t{0}, int64_t{2}})));
  EXPECT_EQ(nms(torch::zeros({0, 4}), torch::zeros({0}), 0.5).numel(), 0);
}

TEST_F(Model2dTest, RoiAlignIsExactOnLinearFunctions) {
  // Bilinear interpolation reproduces a linear function, so each bin's average is the function
  // at the bin centre; with aligned=True the RoI is shifted by -0.5 pixel.
  const int64_t H = 10, W = 12;
  const auto ys = torch::arange(H, torch::kDouble).view({H, 1}), xs = torch::arange(W, torch::kDouble).view({1, W});
  const auto f0 = 2 * xs + 3 * ys + 1, f1 = -xs + 0.5 * ys;
  const auto input = torch::stack({f0.expand({H, W}), f1.expand({H, W})}).unsqueeze(0);  // [1, 2, H, W]
  for (const double scale : {1.0, 0.5}) {
    const double x1 = 2 / scale, y1 = 3 / scale, x2 = 8 / scale, y2 = 9 / scale;
    const auto rois = torch::tensor({0.0, x1, y1, x2, y2}).view({1, 5});
    const auto out = roi_align(input, rois, 3, scale, 2);
    ASSERT_EQ(out.sizes(), (std::vector<int64_t>{1, 2, 3, 3}));
    for (int ph = 0; ph < 3; ++ph)
      for (int pw = 0; pw < 3; ++pw) {
        const double cx = x1 * scale - 0.5 + (pw + 0.5) * 2, cy = y1 * scale - 0.5 + (ph + 0.5) * 2;
        EXPECT_NEAR(out[0][0][ph][pw].item<double>(), 2 * cx + 3 * cy + 1, 1e-12);
        EXPECT_NEAR(out[0][1][ph][pw].item<double>(), -cx + 0.5 * cy, 1e-12);
      }
  }
}

TEST_F(Model2dTest, RoiAlignBorderRules) {
  // One row [5, 1, 2, 3]; one sample per bin at the RoI centre - 0.5.
  const auto input = torch::tensor({5.0, 1.0, 2.0, 3.0}).view({1, 1, 1, 4});
  auto sample_at = [&](double x1) {
    return roi_align(input, torch::tensor({0.0, x1, 0.0, x1 + 1, 1.0}).view({1, 5}), 1, 1.0, 1).item<double>();
  };
  EXPECT_DOUBLE_EQ(sample_at(1.75), 1.75);  // x = 1.75: 0.25 * 1 + 0.75 * 2
  EXPECT_DOUBLE_EQ(sample_at(3.0), 3.0);    // x = 3 = W - 1
  EXPECT_DOUBLE_EQ(sample_at(3.5), 3.0);    // x = 3.5 in (W - 1, W]: clamped to the last column
  EXPECT_DOUBLE_EQ(sample_at(4.6), 0.0);    // x = 4.6 > W: outside, contributes 0
  EXPECT_DOUBLE_EQ(sample_at(-1.0), 5.0);   // x = -1: not outside, clamped to column 0
  EXPECT_DOUBLE_EQ(sample_at(-1.2), 0.0);   // x = -1.2 < -1: outside
  EXPECT_DOUBLE_EQ(sample_at(-0.2), 5.0);   // x = -0.2 in [-1, 0): clamped to column 0
  const auto two = torch::tensor({0.0, 1.0, 2.0, 3.0, 10.0, 11.0, 12.0, 13.0}).view({2, 1, 1, 4});
  EXPECT_DOUBLE_EQ(roi_align(two, torch::tensor({1.0, 1.75, 0.0, 2.75, 1.0}).view({1, 5}), 1, 1.0, 1).item<double>(), 11.75);
}

TEST_F(Model2dTest, RoiAlignBackwardMatchesFiniteDifferences) {
  const auto input = torch::randn({2, 3, 6, 7}, torch::kDouble).requires_grad_(true);
  const auto rois = torch::tensor({0.0, 0.3, 1.1, 5.2, 4.9, 1.0, -0.7, 0.2, 6.9, 5.5, 0.0, 2.0, 2.0, 3.0, 3.5}).view({3, 5});
  const auto weights = torch::randn({3, 3, 4, 4}, torch::kDouble);
  auto f = [&](const torch::Tensor& x) { return (roi_align(x, rois, 4, 1.0, 2) * weights).sum(); };
  f(input).backward();
  const auto analytic = input.grad().clone();
  // roi_align is linear in its input: central differences are exact up to rounding.
  torch::NoGradGuard no_grad;
  const auto x = input.detach().clone();
  for (int64_t i = 0; i < x.numel(); i += 5)
    EXPECT_NEAR(analytic.view({-1})[i].item<double>(), central_difference(f, x, i, 1e-3), 1e-8) << "element " << i;
}

TEST_F(Model2dTest, BoxCoderHandValuesAndRoundTrip) {
  BoxCoder coder;
  coder.weights = {10, 10, 5, 5};
  const auto ref = torch::tensor({0.f, 0.f, 10.f, 10.f}).view({1, 4});
  const auto target = torch::tensor({5.f, 0.f, 15.f, 20.f}).view({1, 4});
  const auto d = coder.encode(target, ref);
  EXPECT_NEAR(d[0][0].item<float>(), 5.0, 1e-6);  // 10 * (10 - 5) / 10
  EXPECT_NEAR(d[0][1].item<float>(), 5.0, 1e-6);  // 10 * (10 - 5) / 10
  EXPECT_NEAR(d[0][2].item<float>(), 0.0, 1e-6);
  EXPECT_NEAR(d[0][3].item<float>(), 5 * std::log(2.0), 1e-6);
  EXPECT_TRUE(torch::allclose(coder.decode(d, ref), target, 1e-5, 1e-5));
}

TEST_F(Model2dTest, AnchorsLayout) {
  const auto a = make_anchors(2, 3, 16, {32, 64}, {0.5, 1.0, 2.0});
  ASSERT_EQ(a.sizes(), (std::vector<int64_t>{2 * 3 * 6, 4}));
  // First location (y = 0, x = 0): centre (8, 8); anchor 1 = size 32, ratio 1.
  EXPECT_TRUE(torch::allclose(a[1], torch::tensor({-8.f, -8.f, 24.f, 24.f})));
  // Location (y = 1, x = 2) is row 5; anchor 5 = size 64, ratio 2 (h / w = 2, area 64^2).
  const auto b = a[5 * 6 + 5];
  const float w = (b[2] - b[0]).item<float>(), h = (b[3] - b[1]).item<float>();
  EXPECT_NEAR(h / w, 2.0, 1e-5);
  EXPECT_NEAR(w * h, 64.0 * 64.0, 1e-2);
  EXPECT_NEAR((b[0] + b[2]).item<float>() / 2, 40.0, 1e-5);
  EXPECT_NEAR((b[1] + b[3]).item<float>() / 2, 24.0, 1e-5);
}

TEST_F(Model2dTest, MatchBoxesThresholdsAndLowQuality) {
  const auto iou = torch::tensor({0.8f, 0.5f, 0.1f, 0.0f, 0.2f, 0.6f, 0.25f, 0.0f}).view({2, 4});
  EXPECT_TRUE(torch::equal(match_boxes(iou, 4, 0.7, 0.3, false),
                           torch::tensor({int64_t{0}, int64_t{-2}, int64_t{-1}, int64_t{-1}})));
  // Row 1's best column is 1 (0.6): kept although below 0.7, matched to its argmax row 1.
  EXPECT_TRUE(torch::equal(match_boxes(iou, 4, 0.7, 0.3, true),
                           torch::tensor({int64_t{0}, int64_t{1}, int64_t{-1}, int64_t{-1}})));
  EXPECT_TRUE(torch::equal(match_boxes(torch::zeros({0, 3}), 3, 0.7, 0.3, true), torch::full({3}, -1, torch::kLong)));
}

TEST_F(Model2dTest, SampleLabelsRespectsFractions) {
  const auto labels = torch::cat({torch::ones({10}), torch::zeros({100}), torch::full({5}, -1)}).to(torch::kLong);
  const auto [pos, neg] = sample_labels(labels, 16, 0.25);
  EXPECT_EQ(pos.numel(), 4);
  EXPECT_EQ(neg.numel(), 12);
  EXPECT_TRUE((labels.index({pos}) == 1).all().item<bool>());
  EXPECT_TRUE((labels.index({neg}) == 0).all().item<bool>());
}

TEST_F(Model2dTest, PasteMasksFillsExactlyTheBox) {
  const auto probs = torch::ones({1, 4, 4});
  const auto out = paste_masks(probs, torch::tensor({2.f, 2.f, 6.f, 6.f}).view({1, 4}), 10, 10, 1.0);
  EXPECT_NEAR(out.sum().item<float>(), 16.0, 1e-5);
  EXPECT_NEAR(out.slice(1, 2, 6).slice(2, 2, 6).min().item<float>(), 1.0, 1e-6);
  // A left/right split mask at scale 2: the left half of the 8x8 pasted box is 1.
  auto split = torch::zeros({1, 4, 4});
  split.slice(2, 0, 2).fill_(1);
  const auto out2 = paste_masks(split, torch::tensor({1.f, 1.f, 5.f, 5.f}).view({1, 4}), 12, 12, 2.0);
  EXPECT_NEAR(out2[0].slice(0, 2, 10).slice(1, 2, 5).min().item<float>(), 1.0, 1e-6);
  EXPECT_NEAR(out2[0].slice(0, 2, 10).slice(1, 7, 10).max().item<float>(), 0.0, 1e-6);
}

TEST_F(Model2dTest, PasteMasksMatchesGridSampleReference) {
  // Boxes inside, crossing the border, sub-pixel and degenerate; output at 2x the box scale.
  const auto probs = torch::rand({5, 7, 7});
  const auto boxes = torch::tensor({3.2f, 4.7f, 40.1f, 30.3f, -5.f, 10.f, 20.f, 50.f, 50.5f, 2.f, 70.f, 33.f, 10.2f, 10.2f,
                                    10.6f, 10.9f, 12.f, 12.f, 12.f, 18.f})
                         .view({5, 4});
  for (const double scale : {1.0, 2.0}) {
    const auto out = paste_masks(probs, boxes, 80, 130, scale);
    const auto ref = paste_masks_by_grid_sample(probs, boxes, 80, 130, scale);
    ASSERT_EQ(out.sizes(), ref.sizes());
    EXPECT_LT((out - ref).abs().max().item<float>(), 1e-6) << "scale " << scale;
    EXPECT_TRUE(torch::equal(out != 0, ref != 0)) << "scale " << scale;  // same support
  }
  EXPECT_EQ(paste_masks(torch::zeros({0, 7, 7}), torch::zeros({0, 4}), 8, 9, 1.0).sizes(),
            (std::vector<int64_t>{0, 8, 9}));
}

TEST_F(Model2dTest, RoiAlignIsTheSameForAnyInputLayout) {
  const auto input = torch::randn({2, 5, 9, 11});
  const auto rois = torch::tensor({1.f, 0.5f, 1.f, 8.f, 7.f, 0.f, -2.f, 3.f, 12.f, 9.5f}).view({2, 5});
  const auto a = roi_align(input, rois, 3, 0.75, 2);
  const auto b = roi_align(input.contiguous(torch::MemoryFormat::ChannelsLast), rois, 3, 0.75, 2);
  EXPECT_TRUE(torch::equal(a, b));
  EXPECT_TRUE(a.is_contiguous(torch::MemoryFormat::ChannelsLast));
  // Each RoI reads its own image: RoI 0 of image 1 equals the same RoI on image 1 alone.
  const auto single = roi_align(input.slice(0, 1, 2), torch::tensor({0.f, 0.5f, 1.f, 8.f, 7.f}).view({1, 5}), 3, 0.75, 2);
  EXPECT_TRUE(torch::equal(a.slice(0, 0, 1), single));
}

// RoIAlign's float channel loop runs on the sparse kernels' SIMD target: every target this CPU
// has (e.g. avx512, avx2, sse4 on an AVX-512 x86-64 CPU; the scalar fallback everywhere) is forced in turn and
// must give the float64 result, forward and backward, for channel counts with and without a
// partial last vector. None is skipped: simd_targets() lists all the CPU runs.
TEST_F(Model2dTest, RoiAlignGivesTheFloat64ResultOnEverySimdTarget) {
  struct ResetTarget {
    ~ResetTarget() { sparse::set_simd_target(""); }
  } reset;
  const std::vector<std::string> targets = sparse::simd_targets();
  ASSERT_GE(targets.size(), 2u) << "a vector target and the scalar fallback";
  const auto rois = torch::tensor({1.f, 0.5f, 1.f, 8.f, 7.f, 0.f, -2.f, 3.f, 12.f, 9.5f, 0.f, 3.3f, 2.1f, 5.9f, 8.7f}).view({3, 5});
  for (const int64_t C : {37, 256}) {
    const auto input = torch::randn({2, C, 9, 11});
    const auto weights = torch::randn({3, C, 4, 4});
    const auto x64 = input.to(torch::kDouble).requires_grad_(true);
    const auto ref = roi_align(x64, rois, 4, 0.75, 2);
    (ref * weights.to(torch::kDouble)).sum().backward();
    for (const std::string& t : targets) {
      sparse::set_simd_target(t);
      ASSERT_EQ(sparse::simd_target(), t);
      const auto x = input.clone().requires_grad_(true);
      const auto out = roi_align(x, rois, 4, 0.75, 2);
      (out * weights).sum().backward();
      EXPECT_LT((out.to(torch::kDouble) - ref).abs().max().item<double>(), 1e-5) << t << ", C " << C;
      EXPECT_LT((x.grad().to(torch::kDouble) - x64.grad()).abs().max().item<double>(), 1e-5) << t << ", C " << C;
    }
  }
}

TEST_F(Model2dTest, GroupNormMatchesTorchGroupNorm) {
  struct Case {
    std::vector<int64_t> shape;
    int64_t groups;
  };
  // One group per channel, several channels per group, and maps larger than one 16384-element
  // statistics block (partial sums combined).
  for (const auto& c : std::vector<Case>{{{2, 8, 5, 7}, 4}, {{3, 6, 4, 4}, 6}, {{1, 16, 40, 40}, 8}, {{2, 12, 1, 3}, 1}}) {
    const int64_t C = c.shape[1];
    const auto x = torch::randn(c.shape) * 3 + 2;  // non-zero mean: the variance formula is exercised
    const auto w = torch::randn({C}), b = torch::randn({C});
    const auto ref = torch::group_norm(x, c.groups, w, b, 1e-5);
    const auto y = group_norm(x, c.groups, w, b);
    EXPECT_LT((y - ref).abs().max().item<float>(), 1e-5) << c10::str(c.shape);
    EXPECT_TRUE(y.is_contiguous(torch::MemoryFormat::ChannelsLast));
    EXPECT_TRUE(torch::equal(y, group_norm(x.contiguous(torch::MemoryFormat::ChannelsLast), c.groups, w, b)));
    // Gradients w.r.t. input, weight and bias equal torch's.
    const auto probe = torch::randn(c.shape);
    const auto mine = gradients([&](const auto& v) { return group_norm(v[0], c.groups, v[1], v[2]); }, {x, w, b}, probe);
    const auto theirs =
        gradients([&](const auto& v) { return torch::group_norm(v[0], c.groups, v[1], v[2], 1e-5); }, {x, w, b}, probe);
    for (int i = 0; i < 3; ++i)
      EXPECT_LT((mine[i] - theirs[i]).abs().max().item<float>(), 2e-4 * (1 + theirs[i].abs().max().item<float>()))
          << c10::str(c.shape) << " gradient " << i;
  }
}

TEST_F(Model2dTest, GroupNormBackwardMatchesFiniteDifferences) {
  const auto x = torch::randn({2, 6, 3, 4}, torch::kDouble) + 1;
  const auto w = torch::randn({6}, torch::kDouble), b = torch::randn({6}, torch::kDouble);
  const auto probe = torch::randn({2, 6, 3, 4}, torch::kDouble);
  auto f = [&](const std::vector<torch::Tensor>& v) { return group_norm(v[0], 3, v[1], v[2]); };
  const auto g = gradients(f, {x, w, b}, probe);
  torch::NoGradGuard no_grad;
  for (int which = 0; which < 3; ++which) {
    std::vector<torch::Tensor> v{x.clone(), w.clone(), b.clone()};
    auto flat = v[which].view({-1});
    for (int64_t i = 0; i < flat.numel(); i += 3) {
      const double old = flat[i].item<double>();
      flat[i] = old + 1e-5;
      const double up = (f(v) * probe).sum().item<double>();
      flat[i] = old - 1e-5;
      const double down = (f(v) * probe).sum().item<double>();
      flat[i] = old;
      EXPECT_NEAR(g[which].reshape({-1})[i].item<double>(), (up - down) / 2e-5, 1e-7) << "input " << which << " element " << i;
    }
  }
}

TEST_F(Model2dTest, GroupNormIsIndependentOfTheThreadCount) {
  const auto x = torch::randn({2, 16, 48, 40});  // 2 statistics blocks per sample
  const auto w = torch::randn({16}), b = torch::randn({16}), probe = torch::randn({2, 16, 48, 40});
  const int threads = at::get_num_threads();
  std::vector<std::vector<torch::Tensor>> runs;
  for (const int t : {1, 2}) {
    at::set_num_threads(t);
    auto g = gradients([&](const auto& v) { return group_norm(v[0], 4, v[1], v[2]); }, {x, w, b}, probe);
    g.push_back(group_norm(x, 4, w, b));
    runs.push_back(g);
  }
  at::set_num_threads(threads);
  for (size_t i = 0; i < runs[0].size(); ++i) EXPECT_TRUE(torch::equal(runs[0][i], runs[1][i])) << i;
}

TEST_F(Model2dTest, GroupNormModuleKeepsTorchNamesAndChecksShapes) {
  GroupNorm gn(torch::nn::GroupNormOptions(4, 8));
  const auto params = gn->named_parameters();
  ASSERT_EQ(params.size(), 2u);
  EXPECT_TRUE(params.contains("weight") && params.contains("bias"));
  torch::nn::GroupNorm theirs(torch::nn::GroupNormOptions(4, 8));
  {
    torch::NoGradGuard no_grad;
    theirs->weight.copy_(torch::randn({8}));
    theirs->bias.copy_(torch::randn({8}));
    gn->weight.copy_(theirs->weight);
    gn->bias.copy_(theirs->bias);
  }
  const auto x = torch::randn({3, 8, 5, 5});
  EXPECT_LT((gn(x) - theirs(x)).abs().max().item<float>(), 1e-5);
  EXPECT_THROW(gn(torch::randn({3, 6, 5, 5})), c10::Error);
  EXPECT_THROW(group_norm(x, 3, gn->weight, gn->bias), c10::Error);  // 8 channels, 3 groups
}

// Built for a file (SkipParameterInit) the convolution allocates its tensors without LibTorch's
// random initialisation but is otherwise the same module: options, parameter names and shapes,
// channels-last weight, outputs. Built normally it draws exactly torch::nn::Conv2d's weights.
TEST_F(Model2dTest, ChannelsLastConv2dBuiltForAFileIsTheSameModuleWithoutTheDraws) {
  for (const bool bias : {false, true})
    for (const int64_t k : {1, 3, 7}) {
      const auto opts = torch::nn::Conv2dOptions(6, 10, k).stride(2).padding(k / 2).bias(bias);
      torch::manual_seed(5);
      torch::nn::Conv2d reference(opts);
      torch::manual_seed(5);
      ChannelsLastConv2d drawn(opts);
      EXPECT_TRUE(torch::equal(drawn->weight.contiguous(), reference->weight));
      if (bias) EXPECT_TRUE(torch::equal(drawn->bias, reference->bias));
      ChannelsLastConv2d from_file = nullptr;
      {
        const p3d::SkipParameterInit skip;
        from_file = ChannelsLastConv2d(opts);
      }
      EXPECT_TRUE(from_file->weight.is_contiguous(torch::MemoryFormat::ChannelsLast));
      EXPECT_EQ(from_file->weight.sizes(), reference->weight.sizes());
      EXPECT_EQ(from_file->bias.defined(), bias);
      if (bias) EXPECT_EQ(from_file->bias.sizes(), reference->bias.sizes());
      EXPECT_EQ(*from_file->options.kernel_size(), *reference->options.kernel_size());
      EXPECT_EQ(*from_file->options.stride(), *reference->options.stride());
      std::vector<std::string> names_mine, names_theirs;
      for (const auto& p : from_file->named_parameters()) names_mine.push_back(p.key());
      for (const auto& p : reference->named_parameters()) names_theirs.push_back(p.key());
      EXPECT_EQ(names_mine, names_theirs);
      {
        torch::NoGradGuard no_grad;
        from_file->weight.copy_(reference->weight);
        if (bias) from_file->bias.copy_(reference->bias);
      }
      const auto x = torch::randn({2, 6, 9, 11});
      torch::NoGradGuard no_grad;
      EXPECT_LT((from_file(x) - reference(x)).abs().max().item<float>(), 1e-5) << "k" << k << " bias " << bias;
      EXPECT_LT((from_file(x.slice(0, 0, 1)) - reference(x.slice(0, 0, 1))).abs().max().item<float>(), 1e-5);
    }
}

TEST_F(Model2dTest, ChannelsLastConv2dMatchesTorchConv2d) {
  struct Case {
    int64_t in, out, k, stride;
    bool bias;
    std::vector<int64_t> size;
  };
  // Batch-1 small maps (oneDNN forced), larger batches, 1x1, strided, 7x7 with bias.
  for (const auto& c : std::vector<Case>{{32, 16, 3, 1, false, {1, 32, 4, 5}},
                                         {16, 8, 3, 2, false, {3, 16, 9, 8}},
                                         {12, 20, 1, 1, true, {1, 12, 6, 6}},
                                         {3, 8, 7, 2, true, {1, 3, 20, 24}}}) {
    ChannelsLastConv2d mine = make_conv(c.in, c.out, c.k, c.stride, c.bias);
    EXPECT_TRUE(mine->weight.is_contiguous(torch::MemoryFormat::ChannelsLast));
    ASSERT_NE(mine->as<torch::nn::Conv2d>(), nullptr);
    torch::nn::Conv2d theirs(torch::nn::Conv2dOptions(c.in, c.out, c.k).stride(c.stride).padding(c.k / 2).bias(c.bias));
    {
      torch::NoGradGuard no_grad;
      theirs->weight.copy_(mine->weight);
      if (c.bias) {
        theirs->bias.copy_(torch::randn({c.out}));
        mine->bias.copy_(theirs->bias);
      }
    }
    const auto x = torch::randn(c.size);
    {
      torch::NoGradGuard no_grad;
      EXPECT_LT((mine(x) - theirs(x)).abs().max().item<float>(), 1e-5) << c.in << "->" << c.out << " k" << c.k;
    }
    const auto probe = torch::randn(theirs(x).sizes());
    const auto gm = gradients([&](const auto& v) { return mine(v[0]); }, {x}, probe)[0];
    const auto gt = gradients([&](const auto& v) { return theirs(v[0]); }, {x}, probe)[0];
    EXPECT_LT((gm - gt).abs().max().item<float>(), 1e-4);
    EXPECT_LT((mine->weight.grad() - theirs->weight.grad()).abs().max().item<float>(), 1e-4);
  }
}

TEST_F(Model2dTest, Deconv2x2MatchesConvTranspose2d) {
  torch::nn::ConvTranspose2d deconv(torch::nn::ConvTranspose2dOptions(6, 4, 2).stride(2));
  const auto x = torch::randn({3, 6, 5, 7});
  const auto ref = deconv(x);
  for (const auto& in : {x, x.contiguous(torch::MemoryFormat::ChannelsLast)}) {
    const auto y = deconv_2x2(in, *deconv);
    ASSERT_EQ(y.sizes(), ref.sizes());
    EXPECT_LT((y - ref).abs().max().item<float>(), 1e-5);
  }
  // Gradients w.r.t. the input and the module's weight and bias equal those of the module.
  const auto probe = torch::randn(ref.sizes());
  const auto gx_ref = gradients([&](const auto& v) { return deconv(v[0]); }, {x}, probe)[0];
  const auto w_ref = deconv->weight.grad().clone(), b_ref = deconv->bias.grad().clone();
  deconv->zero_grad();
  const auto gx = gradients([&](const auto& v) { return deconv_2x2(v[0], *deconv); }, {x}, probe)[0];
  EXPECT_LT((gx - gx_ref).abs().max().item<float>(), 1e-4);
  EXPECT_LT((deconv->weight.grad() - w_ref).abs().max().item<float>(), 1e-4);
  EXPECT_LT((deconv->bias.grad() - b_ref).abs().max().item<float>(), 1e-4);
  torch::nn::ConvTranspose2d other(torch::nn::ConvTranspose2dOptions(6, 4, 3).stride(2));
  EXPECT_THROW(deconv_2x2(x, *other), c10::Error);
}

// ---------------- losses ----------------

TEST_F(Model2dTest, DepthLogL1HandValues) {
  const auto gt = 1.0 + torch::rand({2, 6, 8});
  EXPECT_NEAR(depth_log_l1_loss(gt, gt, 0.5).item<float>(), 0.0, 1e-7);
  EXPECT_NEAR(depth_log_l1_loss(gt + 0.3, gt, 0.5).item<float>(), std::log(0.8 / 0.5), 1e-5);
  // Invalid pixels (GT 0) do not count, whatever the prediction there.
  auto gt2 = gt.clone();
  gt2.slice(2, 0, 4).zero_();
  auto pred = gt2 + 0.3;
  pred.slice(2, 0, 4).fill_(100);
  EXPECT_NEAR(depth_log_l1_loss(pred, gt2, 0.5).item<float>(), std::log(0.8 / 0.5), 1e-5);
  // The relative form: a 10 % error everywhere is ln((0.1 + α) / α) whatever the depth; invalid
  // pixels still do not count.
  EXPECT_NEAR(depth_log_l1_relative_loss(gt * 1.1, gt, 0.5).item<float>(), std::log(0.6 / 0.5), 1e-5);
  auto rel = gt2 * 0.9;
  rel.slice(2, 0, 4).fill_(100);
  EXPECT_NEAR(depth_log_l1_relative_loss(rel, gt2, 0.5).item<float>(), std::log(0.6 / 0.5), 1e-5);
  // Hand values: errors 0.5 m at 1 m and at 4 m: ln(1.0 / 0.5) and ln(0.625 / 0.5), mean.
  const auto g = torch::tensor({1.f, 4.f}).view({1, 1, 2}), d = torch::tensor({1.5f, 4.5f}).view({1, 1, 2});
  EXPECT_NEAR(depth_log_l1_relative_loss(d, g, 0.5).item<float>(), 0.5 * (std::log(2.0) + std::log(1.25)), 1e-6);
  EXPECT_NEAR(depth_log_l1_loss(d, g, 0.5).item<float>(), std::log(2.0), 1e-6);
  // The option picks it for the depth term.
  auto relative = tiny_options();
  EXPECT_FALSE(relative.depth_relative_error);
  nlohmann::json c = tiny_config();
  c["model2d"]["depth_relative_error"] = true;
  relative = Model2dOptions::from_config(Config::from_json(c, "relative"));
  ASSERT_TRUE(relative.depth_relative_error);
  const Model2d m(relative);
  const auto depth = 1.0 + torch::rand({2, 24, 32}), target = 1.0 + torch::rand({2, 24, 32});
  EXPECT_NEAR(m->depth_loss_terms(depth, target).means().at("depth").item<float>(),
              depth_log_l1_relative_loss(depth, target, 0.5).item<float>(), 1e-6);
}

TEST_F(Model2dTest, DepthGradientAndNormalLossHandValues) {
  // GT: constant 2 with an invalid (0) border ring; prediction: a ramp a * x. On pixels whose
  // 3x3 neighbourhood is valid, Sobel x of the ramp = 8a and of the GT = 0; both y = 0.
  const double a = 0.1;
  auto gt = torch::full({1, 10, 12}, 2.0f);
  gt.select(1, 0).zero_();
  gt.select(1, 9).zero_();
  gt.select(2, 0).zero_();
  gt.select(2, 11).zero_();
  const auto pred = 2 + a * torch::arange(12, torch::kFloat).view({1, 1, 12}).expand({1, 10, 12});
  EXPECT_NEAR(depth_gradient_loss(gt, gt, 0.5).item<float>(), 0.0, 1e-7);
  EXPECT_NEAR(depth_normal_loss(gt, gt).item<float>(), 0.0, 1e-7);
  EXPECT_NEAR(depth_gradient_loss(pred, gt, 0.5).item<float>(), std::log(1 + 8 * a / 0.5), 1e-5);
  EXPECT_NEAR(depth_normal_loss(pred, gt).item<float>(), 1 - 1 / std::sqrt(64 * a * a + 1), 1e-6);
  // A constant offset changes neither.
  EXPECT_NEAR(depth_gradient_loss(gt + 1.5, gt, 0.5).item<float>(), 0.0, 1e-6);
  const auto [sx, sy] = sobel(pred);
  EXPECT_NEAR(sx[0][5][5].item<float>(), 8 * a, 1e-6);
  EXPECT_NEAR(sy[0][5][5].item<float>(), 0.0, 1e-6);
}

TEST_F(Model2dTest, DetectionLossesHandValues) {
  EXPECT_NEAR(rpn_loss_objectness(torch::zeros({2}), torch::tensor({1.f, 0.f})).item<float>(), std::log(2.0), 1e-6);
  EXPECT_NEAR(rpn_loss_objectness(torch::tensor({30.f, -30.f}), torch::tensor({1.f, 0.f})).item<float>(), 0.0, 1e-6);
  // smooth-l1 with beta 1/9: |0.5| > beta -> 0.5 - beta / 2; |0.05| < beta -> 0.5 * 0.05^2 / beta.
  const auto deltas = torch::tensor({0.5f, 0.05f, 0.f, 0.f}).view({1, 4});
  const double beta = 1.0 / 9;
  EXPECT_NEAR(box_regression_loss(deltas, torch::zeros({1, 4}), 2, beta).item<float>(),
              (0.5 - beta / 2 + 0.5 * 0.05 * 0.05 / beta) / 2, 1e-6);
  EXPECT_NEAR(box_regression_loss(deltas, deltas, 2, beta).item<float>(), 0.0, 1e-7);
  EXPECT_NEAR(roi_classification_loss(torch::zeros({3, 4}), torch::tensor({int64_t{0}, int64_t{2}, int64_t{3}})).item<float>(),
              std::log(4.0), 1e-6);
  // Mask loss reads only the GT class channel.
  auto logits = torch::zeros({1, 3, 2, 2});
  logits[0][2] = torch::tensor({20.f, -20.f, 20.f, -20.f}).view({2, 2});
  logits[0][1].fill_(-50);  // a wrong class channel, ignored
  const auto target = torch::tensor({1.f, 0.f, 1.f, 0.f}).view({1, 2, 2});
  EXPECT_NEAR(mask_loss(logits, torch::tensor({int64_t{2}}), target).item<float>(), 0.0, 1e-6);
  EXPECT_NEAR(mask_loss(torch::zeros({1, 3, 2, 2}), torch::tensor({int64_t{1}}), target).item<float>(), std::log(2.0), 1e-6);
  // Empty inputs give a zero that keeps the graph.
  const auto empty = torch::zeros({0, 3, 2, 2}, torch::requires_grad());
  const auto z = mask_loss(empty, torch::zeros({0}, torch::kLong), torch::zeros({0, 2, 2}));
  EXPECT_EQ(z.item<float>(), 0.0f);
  EXPECT_TRUE(z.requires_grad());
}

// ---------------- model ----------------

TEST_F(Model2dTest, ResNetHasTorchvisionNames) {
  ResNet18 net;
  const auto params = net->named_parameters();
  for (const char* name : {"conv1.weight", "bn1.weight", "bn1.bias", "layer1.0.conv1.weight", "layer1.1.bn2.bias",
                           "layer2.0.downsample.0.weight", "layer2.0.downsample.1.weight", "layer4.1.conv2.weight"})
    EXPECT_TRUE(params.contains(name)) << name;
  EXPECT_EQ(params["layer3.0.conv1.weight"].sizes(), (std::vector<int64_t>{256, 128, 3, 3}));
  int convs = 0;
  for (const auto& p : params.pairs())
    if (p.second.dim() == 4) ++convs;
  EXPECT_EQ(convs, 20);  // 1 stem + 16 block convs + 3 downsample convs
  const auto f = net->forward(torch::randn({1, 3, 240, 320}));
  EXPECT_EQ(f.layer3.sizes(), (std::vector<int64_t>{1, 256, 15, 20}));
  EXPECT_EQ(f.layer4.sizes(), (std::vector<int64_t>{1, 512, 8, 10}));
}

TEST_F(Model2dTest, ShapesAndDeterminism) {
  torch::manual_seed(0);
  Model2d a(tiny_options());
  torch::manual_seed(0);
  Model2d b(tiny_options());
  const auto images = torch::randn({2, 3, 48, 64});
  const auto oa = a->forward(images), ob = b->forward(images), oa2 = a->forward(images);
  EXPECT_EQ(oa.depth.sizes(), (std::vector<int64_t>{2, 24, 32}));
  EXPECT_EQ(oa.theta.sizes(), (std::vector<int64_t>{2, 24, 24, 32}));
  EXPECT_EQ(oa.c4.sizes(), (std::vector<int64_t>{2, 32, 3, 4}));
  EXPECT_TRUE(torch::equal(oa.depth, ob.depth));
  EXPECT_TRUE(torch::equal(oa.theta, ob.theta));
  EXPECT_TRUE(torch::equal(oa.depth, oa2.depth));
  // The paper's MFF (convolutions after resizing to the output size) gives the same shapes.
  auto full = tiny_options();
  full.mff_at_block_resolution = false;
  full.refine_kernel = 5;
  const auto of = Model2d(full)->forward(images);
  EXPECT_EQ(of.theta.sizes(), oa.theta.sizes());
  EXPECT_FALSE(torch::equal(of.depth, oa.depth));
  // The cpu config's lighter decoder (3x3 up-projections, narrower refinement): same θ.
  auto light = tiny_options();
  light.up_kernel = 3;
  light.refine_channels = 8;
  Model2d lm(light);
  const auto ol = lm->forward(images);
  EXPECT_EQ(ol.theta.sizes(), oa.theta.sizes());
  EXPECT_EQ(ol.depth.sizes(), oa.depth.sizes());
  const auto lp = lm->named_parameters();
  EXPECT_EQ(lp["depth.d_up.0.conv1.weight"].sizes(), (std::vector<int64_t>{16, 16, 3, 3}));
  EXPECT_EQ(lp["depth.r_conv1.weight"].sizes(), (std::vector<int64_t>{8, 24, 3, 3}));
  EXPECT_EQ(lp["depth.r_out.weight"].sizes(), (std::vector<int64_t>{1, 8, 3, 3}));
  // Larger images are resized to the model input: same output sizes.
  EXPECT_EQ(a->forward(torch::randn({1, 3, 96, 128})).depth.sizes(), (std::vector<int64_t>{1, 24, 32}));
  const auto preds = a->predict(torch::randn({2, 3, 96, 128}));
  ASSERT_EQ(preds.size(), 2u);
  for (const auto& p : preds) {
    const int64_t D = p.detections.boxes.size(0);
    EXPECT_LE(D, 7);
    EXPECT_EQ(p.masks.sizes(), (std::vector<int64_t>{D, 96, 128}));
    EXPECT_EQ(p.detections.mask_probs.sizes(), (std::vector<int64_t>{D, 8, 8}));
    if (D > 0) {
      EXPECT_GE(p.detections.boxes.min().item<float>(), 0.0f);
      EXPECT_LE(p.detections.boxes.max().item<float>(), 128.0f);
      EXPECT_TRUE((p.detections.scores.slice(0, 0, D - 1) >= p.detections.scores.slice(0, 1, D)).all().item<bool>());
    }
  }
}

// The mask head's fine features (model2d.detection.mask_fine_layers): encoder layers 1 and 2
// come out of forward() at strides 4 and 8; their 1x1 convolutions start at zero, so the model
// predicts exactly what the same weights predict without them (losses too); with weights the head
// equals the dense reference (each map convolved whole, RoIAligned at its own stride, added to
// C4's); its gradient w.r.t. a fine map matches finite differences; reading a file without them
// is refused unless they are allowed to be absent; the config takes only increasing layers 1, 2.
TEST_F(Model2dTest, FineMaskFeaturesStartAtZeroAndMatchTheDenseReference) {
  namespace F = torch::nn::functional;
  auto fine_options = tiny_options();
  fine_options.mask_fine_layers = {1, 2};
  torch::manual_seed(4);
  Model2d plain(tiny_options());
  Model2d fine(fine_options);
  EXPECT_EQ(fine->zero_started_modules(),
            (std::vector<std::string>{"detection.mask_lateral_layer1", "detection.mask_lateral_layer2"}));
  EXPECT_TRUE(plain->zero_started_modules().empty());
  auto params = fine->named_parameters();
  EXPECT_EQ(params.size(), plain->named_parameters().size() + 2);
  EXPECT_EQ(params["detection.mask_lateral_layer1.weight"].sizes(), (std::vector<int64_t>{32, 8, 1, 1}));
  EXPECT_EQ(params["detection.mask_lateral_layer2.weight"].sizes(), (std::vector<int64_t>{32, 16, 1, 1}));
  EXPECT_EQ(params["detection.mask_lateral_layer1.weight"].abs().max().item<float>(), 0.0f);
  EXPECT_EQ(params["detection.mask_lateral_layer2.weight"].abs().max().item<float>(), 0.0f);
  copy_module_state(*plain, *fine);  // every weight of `plain`; the fine ones stay zero

  const auto images = torch::randn({2, 3, 48, 64});
  const auto out = fine->forward(images);
  ASSERT_EQ(out.mask_fine.size(), 2u);
  EXPECT_EQ(out.mask_fine[0].sizes(), (std::vector<int64_t>{2, 8, 12, 16}));
  EXPECT_EQ(out.mask_fine[1].sizes(), (std::vector<int64_t>{2, 16, 6, 8}));
  EXPECT_TRUE(plain->forward(images).mask_fine.empty());
  const auto pa = plain->predict(images), pb = fine->predict(images);
  int64_t detections = 0;
  for (size_t b = 0; b < pa.size(); ++b) {
    EXPECT_TRUE(torch::equal(pa[b].detections.boxes, pb[b].detections.boxes));
    EXPECT_TRUE(torch::equal(pa[b].detections.mask_probs, pb[b].detections.mask_probs));
    EXPECT_TRUE(torch::equal(pa[b].masks, pb[b].masks));
    detections += pa[b].detections.boxes.size(0);
  }
  EXPECT_GT(detections, 0);
  torch::manual_seed(9);
  const auto la = plain->losses(tiny_batch());
  torch::manual_seed(9);
  const auto lb = fine->losses(tiny_batch());
  EXPECT_EQ(la.at("mask").item<double>(), lb.at("mask").item<double>());
  EXPECT_EQ(la.at("total").item<double>(), lb.at("total").item<double>());

  // With weights: the dense reference, at strides 4 and 8 (layer1, layer2) and 16 (C4).
  auto& det = fine->detection;
  {
    torch::NoGradGuard no_grad;
    for (auto& l : det->mask_laterals) l->weight.normal_(0, 0.2);
  }
  const auto rois = torch::tensor({0.0, 3.0, 5.0, 40.0, 30.0, 1.0, 10.5, 2.25, 60.0, 47.0}).view({2, 5});
  torch::Tensor head, ref, zero_start;
  {
    torch::NoGradGuard no_grad;
    head = det->mask_head(out.c4, rois, false, out.mask_fine);
    const torch::Tensor pooled = roi_align(out.c4, rois, 8, 1.0 / 16, 2) +
                                 roi_align(F::conv2d(out.mask_fine[0], det->mask_laterals[0]->weight), rois, 8, 1.0 / 4, 2) +
                                 roi_align(F::conv2d(out.mask_fine[1], det->mask_laterals[1]->weight), rois, 8, 1.0 / 8, 2);
    ref = det->mask_logits(deconv_2x2(det->mask_stage->forward(pooled), *det->mask_deconv).relu_());
    zero_start = plain->detection->mask_head(out.c4, rois);
  }
  ASSERT_EQ(head.sizes(), (std::vector<int64_t>{2, 10, 8, 8}));
  EXPECT_LT((head - ref).abs().max().item<float>(), 1e-4);
  EXPECT_GT((head - zero_start).abs().max().item<float>(), 1e-3);  // the fine maps do count
  EXPECT_THROW(det->mask_head(out.c4, rois, false, {out.mask_fine[0]}), c10::Error);

  // d(sum(logits * probe)) / d(layer1 map) against central differences, the model in float64
  // (the head hands its logits back as float32, so the steps are large enough for its rounding).
  fine->to(torch::kDouble);
  const auto c4 = out.c4.detach().to(torch::kDouble), f1 = out.mask_fine[0].detach().to(torch::kDouble).contiguous(),
             f2 = out.mask_fine[1].detach().to(torch::kDouble), rois64 = rois.to(torch::kDouble);
  const auto probe = torch::randn({2, 10, 8, 8}, torch::kDouble);
  auto f = [&](const torch::Tensor& x) { return (det->mask_head(c4, rois64, false, {x, f2}) * probe).sum(); };
  const auto grad = gradients([&](const auto& v) { return det->mask_head(c4, rois64, false, {v[0], f2}); }, {f1}, probe)[0];
  torch::NoGradGuard no_grad;
  const auto x = f1.clone();
  int64_t nonzero = 0;
  for (int64_t i = 0; i < x.numel(); i += 37) {
    const double g = grad.reshape({-1})[i].item<double>();
    EXPECT_NEAR(g, central_difference(f, x, i, 1e-2), 2e-3 + 2e-2 * std::abs(g)) << "element " << i;
    nonzero += std::abs(g) > 1e-6;
  }
  EXPECT_GT(nonzero, 3);

  // A file without the fine convolutions: refused, naming the first, unless they may be absent.
  const std::string dir = temp_dir("fine_masks"), file = dir + "/plain.pt";
  save_model2d(plain, tiny_config(), file);
  Model2d other(fine_options);
  auto archive = open_model_archive(file);
  const std::string e = test::input_error_of([&] { read_model_state(other, archive, file); });
  EXPECT_NE(e.find("detection.mask_lateral_layer1"), std::string::npos) << e;
  auto again = open_model_archive(file);
  EXPECT_EQ(read_model_state(other, again, file, other->zero_started_modules()), other->zero_started_modules());
  EXPECT_TRUE(torch::equal(other->named_parameters()["detection.mask_logits.weight"],
                           plain->named_parameters()["detection.mask_logits.weight"]));
  fs::remove_all(dir);

  // The config: optional (none), increasing layers among 1 and 2.
  EXPECT_TRUE(tiny_options().mask_fine_layers.empty());
  for (const auto& bad : {nlohmann::json::array({3}), nlohmann::json::array({0}), nlohmann::json::array({2, 1}), nlohmann::json::array({1, 1})}) {
    nlohmann::json c = tiny_config();
    c["model2d"]["detection"]["mask_fine_layers"] = bad;
    const std::string m = test::input_error_of([&] { Model2dOptions::from_config(Config::from_json(c, "bad")); });
    EXPECT_NE(m.find("mask_fine_layers"), std::string::npos) << bad.dump() << ": " << m;
  }
  nlohmann::json one = tiny_config();
  one["model2d"]["detection"]["mask_fine_layers"] = nlohmann::json::array({2});
  EXPECT_EQ(Model2d(Model2dOptions::from_config(Config::from_json(one, "one")))->zero_started_modules(),
            (std::vector<std::string>{"detection.mask_lateral_layer2"}));
}

// Per-class NMS (Mask R-CNN's) keeps one object found as two classes twice; across classes it
// keeps the best of them: no two kept boxes overlap above the threshold, and every detection
// of the per-class result is kept or was suppressed by a kept detection scoring at least as high.
TEST_F(Model2dTest, ClassAgnosticNmsKeepsOneDetectionPerObject) {
  torch::manual_seed(3);
  Model2d m(tiny_options());
  m->eval();
  auto& o = m->detection->options;
  o.score_threshold = 0.0;
  o.max_detections = 1000;
  o.detection_nms = 0.5;
  const auto image = torch::randn({1, 3, 48, 64});
  const Detections per_class = m->predict(image)[0].detections;
  o.class_agnostic_nms = true;
  const Detections agnostic = m->predict(image)[0].detections;
  const int64_t P = per_class.boxes.size(0), A = agnostic.boxes.size(0);
  ASSERT_GT(A, 0);
  ASSERT_LT(A, P);
  const auto cross = box_iou(per_class.boxes, per_class.boxes);
  const auto same_label = per_class.labels.unsqueeze(1) == per_class.labels.unsqueeze(0);
  EXPECT_TRUE(((cross > 0.5) & ~same_label).any().item<bool>()) << "no cross-class duplicate to remove";
  const auto kept = box_iou(agnostic.boxes, agnostic.boxes) - torch::eye(A);
  EXPECT_FALSE((kept > 0.5).any().item<bool>());
  EXPECT_TRUE(torch::equal(agnostic.boxes[0], per_class.boxes[0]));
  const auto to_kept = box_iou(per_class.boxes, agnostic.boxes);  // [P, A]
  for (int64_t i = 0; i < P; ++i) {
    const float score = per_class.scores[i].item<float>();
    const auto same = (agnostic.boxes == per_class.boxes[i]).all(1) & (agnostic.labels == per_class.labels[i]);
    const auto suppressed_by = (to_kept[i] > 0.5) & (agnostic.scores >= score);
    EXPECT_TRUE(same.any().item<bool>() || suppressed_by.any().item<bool>()) << "detection " << i;
  }
}

TEST_F(Model2dTest, ConfigChecksThetaChannels) {
  auto c = tiny_config();
  c["model2d"]["theta_channels"] = 80;
  const std::string msg = test::input_error_of([&] { Model2dOptions::from_config(Config::from_json(c, "bad.json")); });
  EXPECT_NE(msg.find("bad.json"), std::string::npos) << msg;
  EXPECT_NE(msg.find("theta_channels"), std::string::npos) << msg;
  for (const char* key : {"up_kernel", "refine_kernel"}) {
    auto even = tiny_config();
    even["model2d"]["decoder"][key] = 4;
    const std::string m = test::input_error_of([&] { Model2dOptions::from_config(Config::from_json(even, "even.json")); });
    EXPECT_NE(m.find(key), std::string::npos) << m;
  }
  EXPECT_NO_THROW(Model2dOptions::from_config(Config::load("paper")));
  EXPECT_NO_THROW(Model2dOptions::from_config(Config::load("cpu")));
}

TEST_F(Model2dTest, TrainingStepsReduceLossOnAFixedBatch) {
  Model2d model(tiny_options());
  const Batch2d batch = tiny_batch();
  auto total_at = [&] {
    torch::manual_seed(5);  // the same anchor / RoI samples every time
    return model->losses(batch);
  };
  const auto first = total_at();
  for (const char* k : {"depth", "depth_gradient", "depth_normal", "rpn_objectness", "rpn_box", "roi_class", "roi_box", "mask"})
    EXPECT_TRUE(std::isfinite(first.at(k).item<double>())) << k;
  EXPECT_GT(first.at("mask").item<double>(), 0.0);  // the GT boxes are RoIs, so masks are trained
  const double before = first.at("total").item<double>();
  torch::optim::Adam opt(model->parameters(), torch::optim::AdamOptions(1e-3));
  for (int i = 0; i < 3; ++i) {
    opt.zero_grad();
    total_at()["total"].backward();
    opt.step();
  }
  const double after = total_at()["total"].item<double>();
  EXPECT_LT(after, before * 0.95) << before << " -> " << after;
}

TEST_F(Model2dTest, CheckpointRoundTripGivesIdenticalOutputs) {
  const std::string dir = temp_dir("ckpt");
  Model2d model(tiny_options());
  {  // perturb the weights so that zero-initialised parameters are not all that is checked
    torch::NoGradGuard no_grad;
    for (auto& p : model->parameters()) p.add_(0.01 * torch::randn_like(p));
  }
  const std::string path = dir + "/m.pt";
  save_model2d(model, tiny_config(), path);
  nlohmann::json cfg;
  Model2d loaded = load_model2d(path, &cfg);
  EXPECT_EQ(cfg["model2d"]["theta_channels"], 24);
  const auto images = torch::randn({1, 3, 48, 64});
  const auto a = model->forward(images), b = loaded->forward(images);
  EXPECT_TRUE(torch::equal(a.depth, b.depth));
  EXPECT_TRUE(torch::equal(a.theta, b.theta));
  const auto pa = model->predict(images), pb = loaded->predict(images);
  EXPECT_TRUE(torch::equal(pa[0].detections.scores, pb[0].detections.scores));
  EXPECT_TRUE(torch::equal(pa[0].masks, pb[0].masks));
  // float16 file: half the size, outputs within float16 rounding of the float32 weights.
  save_model2d(model, tiny_config(), dir + "/half.pt", torch::kHalf);
  EXPECT_LT(fs::file_size(dir + "/half.pt"), 0.6 * fs::file_size(path));
  Model2d half = load_model2d(dir + "/half.pt");
  for (const auto& p : half->parameters()) EXPECT_EQ(p.scalar_type(), torch::kFloat);
  const auto h = half->forward(images);
  EXPECT_FALSE(torch::equal(h.depth, a.depth));
  const auto relative = [](const torch::Tensor& x, const torch::Tensor& ref) {
    return ((x - ref).norm() / ref.norm()).item<double>();
  };
  // float16 keeps ~5e-4 of each weight; through this random (untrained) net that grows to ~6e-3.
  EXPECT_LT(relative(h.depth, a.depth), 2e-2);
  EXPECT_LT(relative(h.theta, a.theta), 2e-2);
  // A file of another architecture names the first tensor that does not fit.
  {
    nlohmann::json other = tiny_config();
    Model2d small(Model2dOptions::from_config(Config::from_json(other, "tiny")));
    torch::serialize::OutputArchive archive;
    small->save(archive);
    other["model2d"]["resnet_base_width"] = other["model2d"]["resnet_base_width"].get<int>() * 2;
    archive.write("config_json", c10::IValue(other.dump()));
    archive.save_to(dir + "/other.pt");
    const std::string e = test::input_error_of([&] { load_model2d(dir + "/other.pt"); });
    EXPECT_NE(e.find("other.pt: tensor encoder.conv1.weight has shape"), std::string::npos) << e;
  }
  std::ofstream(dir + "/junk.pt") << "not an archive";
  EXPECT_NE(test::input_error_of([&] { load_model2d(dir + "/junk.pt"); }).find("junk.pt"), std::string::npos);
  EXPECT_NE(test::input_error_of([&] { load_model2d(dir + "/missing.pt"); }).find("missing.pt"), std::string::npos);
  fs::remove_all(dir);
}

// ---------------- metrics ----------------

TEST_F(Model2dTest, DepthMetricsHandValues) {
  eval::DepthMetrics m;
  const auto gt = torch::tensor({1.f, 2.f, 0.f, 4.f}).view({2, 2});
  m.add(torch::tensor({1.f, 3.f, 9.f, 4.f}).view({2, 2}), gt);  // errors 0, 1, (invalid), 0
  EXPECT_EQ(m.pixels(), 3);
  EXPECT_NEAR(m.abs_rel(), 0.5 / 3, 1e-9);
  EXPECT_NEAR(m.rmse(), std::sqrt(1.0 / 3), 1e-9);
  EXPECT_NEAR(m.delta1(), 2.0 / 3, 1e-9);  // 3 / 2 = 1.5 >= 1.25
  EXPECT_NEAR(m.signed_rel(), 0.5 / 3, 1e-9);
  m.add(torch::tensor({1.f}).view({1, 1}), torch::tensor({2.f}).view({1, 1}));  // half as far: -0.5
  EXPECT_NEAR(m.signed_rel(), 0.0, 1e-9);
  EXPECT_NEAR(m.abs_rel(), 1.0 / 4, 1e-9);
}

TEST_F(Model2dTest, DetectionApHandValues) {
  eval::DetectionAp ap;
  const auto gt = torch::tensor({0.f, 0.f, 10.f, 10.f, 20.f, 0.f, 30.f, 10.f}).view({2, 4});
  const auto gl = torch::tensor({int64_t{1}, int64_t{1}});
  // Perfect (0.9), false positive (0.8), IoU 0.6 with the second GT (0.7): 6 x 10 inside 10 x 10.
  const auto boxes = torch::tensor({0.f, 0.f, 10.f, 10.f, 50.f, 50.f, 60.f, 60.f, 20.f, 0.f, 30.f, 6.f}).view({3, 4});
  const auto scores = torch::tensor({0.9f, 0.8f, 0.7f});
  const auto labels = torch::tensor({int64_t{1}, int64_t{1}, int64_t{1}});
  auto gm = torch::zeros({2, 12, 32}, torch::kBool);
  gm[0].slice(0, 0, 10).slice(1, 0, 10).fill_(true);
  gm[1].slice(0, 0, 10).slice(1, 20, 30).fill_(true);
  auto pm = torch::zeros({3, 12, 32}, torch::kBool);
  pm[0] = gm[0];
  pm[2].slice(0, 0, 6).slice(1, 20, 30).fill_(true);
  ap.add(gt, gl, gm, boxes, scores, labels, pm);
  // IoU 0.5: precision (1, .5, .667) at recall (.5, .5, 1): 51 points at 1, 50 at 2/3.
  EXPECT_NEAR(ap.ap_at(0.5, false), (51 + 50 * 2.0 / 3) / 101, 1e-9);
  EXPECT_NEAR(ap.ap_at(0.5, true), (51 + 50 * 2.0 / 3) / 101, 1e-9);
  EXPECT_NEAR(ap.ap_at(0.75, false), 51.0 / 101, 1e-9);  // the IoU-0.6 detection no longer matches
  // Thresholds 0.50, 0.55, 0.60 reach 0.835, the seven above 0.6 give 0.505.
  EXPECT_NEAR(ap.ap(false), (3 * (51 + 50 * 2.0 / 3) / 101 + 7 * 51.0 / 101) / 10, 1e-6);
  // Per class: a chair found exactly, a sofa whose only detection is elsewhere; the mean of
  // the classes with GT is the AP.
  eval::DetectionAp two;
  two.add(gt, torch::tensor({int64_t{3}, int64_t{4}}), gm, boxes.slice(0, 0, 2), scores.slice(0, 0, 2),
          torch::tensor({int64_t{3}, int64_t{4}}), pm.slice(0, 0, 2));
  const auto per_class = two.class_ap_at(0.5, true);
  ASSERT_EQ(per_class.size(), 2u);
  EXPECT_DOUBLE_EQ(per_class.at(3), 1.0);
  EXPECT_DOUBLE_EQ(per_class.at(4), 0.0);
  EXPECT_DOUBLE_EQ(two.ap_at(0.5, true), 0.5);
  EXPECT_EQ(two.class_gt_counts(), (std::map<int64_t, int64_t>{{3, 1}, {4, 1}}));
  eval::DetectionAp none;
  none.add(torch::zeros({0, 4}), torch::zeros({0}, torch::kLong), torch::Tensor(), boxes, scores, labels, torch::Tensor());
  EXPECT_TRUE(std::isnan(none.ap_at(0.5, false)));
}

// COCO's area ranges (pycocotools): GT outside the range is ignored, a detection matched to it
// counts neither way, unmatched detections outside the range are ignored.
TEST_F(Model2dTest, DetectionApAreaRanges) {
  using eval::AreaRange;
  // Masks: a small GT (10 x 10 = 100 px) and a large one (100 x 100), class 1. Detections: an
  // unmatched 5 x 5 box (0.95), the large GT exactly (0.9), the small GT exactly (0.8).
  eval::DetectionAp ap;
  const auto gt = torch::tensor({0.f, 0.f, 10.f, 10.f, 0.f, 0.f, 100.f, 100.f}).view({2, 4});
  auto gm = torch::zeros({2, 100, 100}, torch::kBool);
  gm[0].slice(0, 0, 10).slice(1, 0, 10).fill_(true);
  gm[1].fill_(true);
  const auto boxes = torch::tensor({90.f, 0.f, 95.f, 5.f, 0.f, 0.f, 100.f, 100.f, 0.f, 0.f, 10.f, 10.f}).view({3, 4});
  auto pm = torch::zeros({3, 100, 100}, torch::kBool);
  pm[0].slice(0, 0, 5).slice(1, 90, 95).fill_(true);
  pm[1] = gm[1];
  pm[2] = gm[0];
  const auto ones = torch::ones({3}, torch::kLong);
  ap.add(gt, ones.slice(0, 0, 2), gm, boxes, torch::tensor({0.95f, 0.9f, 0.8f}), ones, pm);
  for (const bool mask : {false, true}) {
    // All: FP, TP, TP -> precision 2/3 at every recall.
    EXPECT_NEAR(ap.ap_at(0.5, mask), 2.0 / 3, 1e-9) << mask;
    // Small: the FP (25 px) counts, the large match is ignored: precision 1/2 at recall 1.
    EXPECT_NEAR(ap.ap_at(0.5, mask, AreaRange::kSmall), 0.5, 1e-9) << mask;
    // Large: the small FP and the small match are ignored.
    EXPECT_NEAR(ap.ap_at(0.5, mask, AreaRange::kLarge), 1.0, 1e-9) << mask;
    EXPECT_TRUE(std::isnan(ap.ap_at(0.5, mask, AreaRange::kMedium))) << mask;
  }
  // An image without detections (masks [0, H, W]) and one without GT change nothing.
  ap.add(gt, ones.slice(0, 0, 2), gm, torch::zeros({0, 4}), torch::zeros({0}), torch::zeros({0}, torch::kLong),
         torch::zeros({0, 100, 100}, torch::kBool));
  ap.add(torch::zeros({0, 4}), torch::zeros({0}, torch::kLong), torch::zeros({0, 100, 100}, torch::kBool),
         torch::zeros({0, 4}), torch::zeros({0}), torch::zeros({0}, torch::kLong), torch::zeros({0, 100, 100}, torch::kBool));
  // Its two GT are missed: recall reaches 1/2, precision 2/3 up to it.
  EXPECT_NEAR(ap.ap_at(0.5, true), 51 * (2.0 / 3) / 101, 1e-9);
  EXPECT_EQ(ap.class_gt_counts(AreaRange::kSmall), (std::map<int64_t, int64_t>{{1, 2}}));
  EXPECT_TRUE(ap.class_gt_counts(AreaRange::kMedium).empty());

  // A GT inside the range is preferred over a better-overlapping one outside it. Boxes only (GT
  // area = box area): a medium GT (40 x 40) around a small one (30 x 30); the detection
  // (36 x 36) has IoU 0.81 with the medium and 0.69 with the small one.
  eval::DetectionAp nested;
  nested.add(torch::tensor({0.f, 0.f, 40.f, 40.f, 0.f, 0.f, 30.f, 30.f}).view({2, 4}), ones.slice(0, 0, 2),
             torch::Tensor(), torch::tensor({0.f, 0.f, 36.f, 36.f}).view({1, 4}), torch::tensor({0.9f}), ones.slice(0, 0, 1),
             torch::Tensor());
  EXPECT_NEAR(nested.ap_at(0.5, false, AreaRange::kSmall), 1.0, 1e-9);
  EXPECT_NEAR(nested.ap_at(0.5, false, AreaRange::kMedium), 1.0, 1e-9);
  EXPECT_NEAR(nested.ap_at(0.5, false), 51.0 / 101, 1e-9);  // matched the medium GT; recall 1/2
}

TEST_F(Model2dTest, EvaluationSubsetIsSpreadOverTheList) {
  EXPECT_EQ(eval::evenly_spaced(10, 3), (std::vector<size_t>{0, 3, 6}));
  EXPECT_EQ(eval::evenly_spaced(2182, 4), (std::vector<size_t>{0, 545, 1091, 1636}));
  EXPECT_EQ(eval::evenly_spaced(4, 0), (std::vector<size_t>{0, 1, 2, 3}));
  EXPECT_EQ(eval::evenly_spaced(4, 9), (std::vector<size_t>{0, 1, 2, 3}));
  EXPECT_TRUE(eval::evenly_spaced(0, 5).empty());
}

// ---------------- trainer ----------------

TEST_F(Model2dTest, FlipKeepsImageDepthAndInstancesConsistent) {
  data::Sample s;
  const auto mean = torch::tensor({0.485f, 0.456f, 0.406f}).view({3, 1, 1});
  const auto std = torch::tensor({0.229f, 0.224f, 0.225f}).view({3, 1, 1});
  s.color = (torch::rand({3, 6, 10}) - mean) / std;  // a normalised image with values in [0, 1]
  s.depth = torch::rand({3, 5});
  data::Instance2d inst;
  inst.semantic = 4;
  inst.box = {1, 2, 3, 4};  // inclusive pixels: x 1..3
  s.instances2d.push_back(inst);
  s.instance_masks2d = torch::zeros({1, 6, 10}, torch::kBool);
  s.instance_masks2d[0].slice(0, 2, 5).slice(1, 1, 4).fill_(true);
  const auto b = train::make_batch({&s}, {true});
  EXPECT_TRUE(torch::equal(b.images[0], s.color.flip({2})));
  EXPECT_TRUE(torch::equal(b.depth[0], s.depth.flip({1})));
  EXPECT_TRUE(torch::allclose(b.instances[0].boxes, torch::tensor({6.f, 2.f, 9.f, 5.f}).view({1, 4})));
  // The flipped mask lies exactly in the flipped box (columns 6..8).
  const auto cols = b.instances[0].masks[0].sum(0).nonzero().view({-1});
  EXPECT_EQ(cols.min().item<int64_t>(), 6);
  EXPECT_EQ(cols.max().item<int64_t>(), 8);
  EXPECT_EQ(b.instances[0].labels[0].item<int64_t>(), 4);
  const auto nb = train::make_batch({&s});
  EXPECT_TRUE(torch::allclose(nb.instances[0].boxes, torch::tensor({1.f, 2.f, 4.f, 5.f}).view({1, 4})));
  std::mt19937 rng(0);
  EXPECT_TRUE(torch::allclose(train::color_jitter(s.color, 0, 0, 0, rng), s.color, 1e-5, 1e-5));
}

TEST_F(Model2dTest, BlurAndNoiseChangeOnlyTheColoursAsSpecified) {
  const torch::Tensor mean = torch::tensor({0.485f, 0.456f, 0.406f}).view({3, 1, 1});
  const torch::Tensor stdv = torch::tensor({0.229f, 0.224f, 0.225f}).view({3, 1, 1});
  // A grey image with one bright pixel: blurred, it becomes the sampled Gaussian (sum kept,
  // the profile exp(-d^2 / 2 s^2) normalised), computed here by hand.
  torch::Tensor x = torch::full({3, 21, 21}, 0.2f);
  x.index_put_({torch::indexing::Slice(), 10, 10}, 0.9f);
  const torch::Tensor normalised = (x - mean) / stdv;
  std::mt19937 rng(3);
  // Probability 1, max sigma 2: the drawn sigma is 2 U(0, 1) for this rng's second draw.
  std::mt19937 probe(3);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  unit(probe);
  const double sigma = 2.0 * unit(probe);
  ASSERT_GT(sigma, 0.3);
  const torch::Tensor out = train::blur_and_noise(normalised, 1.0, 2.0, 0.0, rng) * stdv + mean;
  double total = 0;
  for (int i = -10; i <= 10; ++i) total += std::exp(-0.5 * i * i / (sigma * sigma));
  for (int dy : {0, 1, 3})
    for (int dx : {0, 2}) {
      const double g = std::exp(-0.5 * (dx * dx + dy * dy) / (sigma * sigma)) / (total * total);
      EXPECT_NEAR(out[0][10 + dy][10 + dx].item<float>(), 0.2 + 0.7 * g, 2e-5) << dx << "," << dy;
    }
  EXPECT_NEAR(out.sum().item<double>(), x.sum().item<double>(), 1e-3);
  // Noise: zero mean, the drawn standard deviation, clamped to [0, 1]; same rng, same image.
  torch::Tensor flat = (torch::full({3, 120, 160}, 0.5f) - mean) / stdv;
  std::mt19937 r1(5), r2(5), p2(5);
  unit(p2);
  unit(p2);
  const double s = 0.1 * unit(p2);
  const torch::Tensor n1 = train::blur_and_noise(flat, 0.0, 2.0, 0.1, r1) * stdv + mean;
  const torch::Tensor n2 = train::blur_and_noise(flat, 0.0, 2.0, 0.1, r2) * stdv + mean;
  EXPECT_TRUE(torch::equal(n1, n2));
  EXPECT_NEAR((n1 - 0.5).mean().item<double>(), 0.0, 0.003);
  EXPECT_NEAR((n1 - 0.5).std().item<double>(), s, 0.05 * s);
  // Nothing to do: the image comes back unchanged.
  std::mt19937 r3(1);
  EXPECT_TRUE(torch::equal(train::blur_and_noise(flat, 0.0, 2.0, 0.0, r3), flat));
  // The config's optional keys: absent = off; out of range refused with the key named.
  auto c = tiny_config();
  EXPECT_EQ(train::Train2dOptions::from_config(Config::from_json(c, "tiny")).max_noise_sigma, 0.0);
  EXPECT_EQ(train::Train2dOptions::from_config(Config::from_json(c, "tiny")).weight_decay, 0.0);
  c["train2d"]["augment"]["blur_probability"] = 1.5;
  EXPECT_NE(test::input_error_of([&] { train::Train2dOptions::from_config(Config::from_json(c, "tiny")); })
                .find("blur_probability must be in [0, 1]"),
            std::string::npos);
  c["train2d"]["augment"]["blur_probability"] = 0.5;
  c["train2d"]["weight_decay"] = -1e-4;
  EXPECT_NE(test::input_error_of([&] { train::Train2dOptions::from_config(Config::from_json(c, "tiny")); })
                .find("train2d.weight_decay must be >= 0"),
            std::string::npos);
  c["train2d"]["weight_decay"] = 1e-4;
  EXPECT_EQ(train::Train2dOptions::from_config(Config::from_json(c, "tiny")).weight_decay, 1e-4);
}

TEST_F(Model2dTest, TrainerWritesCheckpointsAndResumes) {
  const std::string dir = temp_dir("train");
  const Config config = Config::from_json(tiny_config(), "tiny");
  const std::string root = std::string(P3D_SAMPLES_DIR) + "/front3d-boxroom";
  const auto r = train::train_2d(config, root, dir, false, 2);
  EXPECT_EQ(r.iterations_done, 2);
  ASSERT_EQ(r.logged_totals.size(), 2u);
  ASSERT_TRUE(fs::exists(dir + "/checkpoint.pt"));
  const auto r2 = train::train_2d(config, root, dir, true, 3);
  EXPECT_EQ(r2.iterations_done, 3);
  ASSERT_EQ(r2.logged_totals.size(), 1u);
  std::ifstream csv(dir + "/losses.csv");
  std::string line;
  int rows = 0;
  while (std::getline(csv, line)) ++rows;
  EXPECT_EQ(rows, 4);  // header + iterations 1, 2, 3
  // Validated at the end of each run (iterations 2 and 3).
  std::ifstream val(dir + "/validation.jsonl");
  std::vector<std::string> val_lines;
  while (std::getline(val, line)) val_lines.push_back(line);
  ASSERT_EQ(val_lines.size(), 2u);
  const auto m = nlohmann::json::parse(val_lines.back());
  for (const char* k : {"depth_abs_rel", "depth_rmse", "depth_delta1", "box_ap", "box_ap50", "mask_ap", "mask_ap50"})
    EXPECT_TRUE(m.contains(k)) << k;
  EXPECT_EQ(m["iteration"], 3);
  EXPECT_EQ(m["num_images"], 1);
  // The checkpoint is a self-describing model file.
  Model2d model = load_model2d(dir + "/checkpoint.pt");
  EXPECT_EQ(model->options.theta_channels, 24);
  // Resuming with another architecture is refused, naming what differs.
  nlohmann::json other = tiny_config();
  other["model2d"]["decoder"]["refine_channels"] = 16;
  const std::string e = test::input_error_of(
      [&] { train::train_2d(Config::from_json(other, "other"), root, dir, true, 4); });
  EXPECT_NE(e.find("trained with another model2d config (differs in: decoder)"), std::string::npos) << e;
  // A model file (weights, no optimizer state) is not a checkpoint to resume from.
  const std::string exported = temp_dir("train_exported");
  save_model2d(model, tiny_config(), exported + "/checkpoint.pt", torch::kHalf);
  const std::string e2 = test::input_error_of([&] { train::train_2d(config, root, exported, true, 4); });
  EXPECT_NE(e2.find("not a training checkpoint"), std::string::npos) << e2;
  // A damaged checkpoint is named as such.
  std::ofstream(exported + "/checkpoint.pt", std::ios::trunc) << "PK\x03\x04 truncated";
  const std::string e3 = test::input_error_of([&] { train::train_2d(config, root, exported, true, 4); });
  EXPECT_NE(e3.find("checkpoint.pt: not a LibTorch archive"), std::string::npos) << e3;
  fs::remove_all(exported);
  fs::remove_all(dir);
}

// --init: a run starts from a model file's weights (float16 here), also at another input size and
// anchors (no weight depends on them); a file whose weights do not fit is refused, named.
TEST_F(Model2dTest, TrainerStartsFromAModelFile) {
  const std::string root = std::string(P3D_SAMPLES_DIR) + "/front3d-boxroom";
  const std::string source = temp_dir("init_source"), tuned = temp_dir("init_tuned"), fresh = temp_dir("init_fresh"),
                    refused = temp_dir("init_refused"), fine_dir = temp_dir("init_fine");
  nlohmann::json source_config = tiny_config();
  source_config["train2d"]["seed"] = 5;  // other initial weights than the runs below
  train::train_2d(Config::from_json(source_config, "tiny"), root, source, false, 2);
  Model2d trained = load_model2d(source + "/checkpoint.pt");
  const std::string file = source + "/model.pt";
  save_model2d(trained, tiny_config(), file, torch::kHalf);
  Model2d stored = load_model2d(file);  // the float16 values, as float32
  // One step at a learning rate so small that Adam's update (~lr per weight) is below float32's
  // resolution of these weights: the run's weights are the file's.
  nlohmann::json finetune = tiny_config();
  finetune["model2d"]["input_size"] = {96, 72};
  finetune["model2d"]["detection"]["anchor_sizes"] = {24, 48};
  finetune["train2d"]["learning_rate"] = 1e-12;
  const Config config = Config::from_json(finetune, "finetune");
  const auto r = train::train_2d(config, root, tuned, false, 1, {}, file);
  EXPECT_EQ(r.iterations_done, 1);
  Model2d a = load_model2d(tuned + "/checkpoint.pt");
  EXPECT_EQ(a->options.input_width, 96);
  // Without --init the same run starts from its own random weights.
  train::train_2d(config, root, fresh, false, 1);
  Model2d b = load_model2d(fresh + "/checkpoint.pt");
  double from_file = 0, from_scratch = 0;
  for (const auto& p : stored->named_parameters()) {
    from_file = std::max(from_file, (a->named_parameters()[p.key()] - p.value()).abs().max().item<double>());
    from_scratch = std::max(from_scratch, (b->named_parameters()[p.key()] - p.value()).abs().max().item<double>());
  }
  EXPECT_LT(from_file, 1e-7);
  EXPECT_GT(from_scratch, 1e-2);
  // A config that adds the mask head's fine features: those start at zero, the rest from the file.
  nlohmann::json with_fine = finetune;
  with_fine["model2d"]["detection"]["mask_fine_layers"] = {1, 2};
  train::train_2d(Config::from_json(with_fine, "fine"), root, fine_dir, false, 1, {}, file);
  Model2d f = load_model2d(fine_dir + "/checkpoint.pt");
  auto fp = f->named_parameters();
  EXPECT_LT(fp["detection.mask_lateral_layer1.weight"].abs().max().item<double>(), 1e-9);
  EXPECT_LT(fp["detection.mask_lateral_layer2.weight"].abs().max().item<double>(), 1e-9);
  double fine_from_file = 0;
  for (const auto& p : stored->named_parameters())
    fine_from_file = std::max(fine_from_file, (fp[p.key()] - p.value()).abs().max().item<double>());
  EXPECT_LT(fine_from_file, 1e-7);
  // The run resumes as any other (its checkpoint holds the optimizer state).
  EXPECT_EQ(train::train_2d(config, root, tuned, true, 2).iterations_done, 2);
  // Weights of another shape: refused, naming the file.
  nlohmann::json other = tiny_config();
  other["model2d"]["decoder"]["refine_channels"] = 16;
  const std::string e = test::input_error_of(
      [&] { train::train_2d(Config::from_json(other, "other"), root, refused, false, 1, {}, file); });
  EXPECT_NE(e.find(file), std::string::npos) << e;
  EXPECT_NE(e.find("shape"), std::string::npos) << e;
  for (const auto& d : {source, tuned, fresh, refused, fine_dir}) fs::remove_all(d);
}

// SIGTERM (as from `kill`) stops training after the current iteration with a checkpoint of that
// iteration, exit code 143; --resume continues from it.
TEST_F(Model2dTest, CliTrainStopsOnSignalWithACheckpoint) {
  const std::string dir = temp_dir("cli2d_signal");
  const std::string root = std::string(P3D_SAMPLES_DIR) + "/front3d-boxroom";
  nlohmann::json c = tiny_config();
  c["train2d"]["checkpoint_every"] = 100000;  // only the stop writes one
  c["train2d"]["validate_every"] = 100000;
  std::ofstream(dir + "/tiny.json") << c.dump();
  const std::string train = std::string(P3D_CLI_PATH) + " train --stage 2d --config " + dir + "/tiny.json --data-root " +
                            root + " --out " + dir + "/run";
  // Started in the background; killed once three iterations are logged (header + 3 rows).
  const std::string script = train + " --iterations 100000 > " + dir + "/log.txt 2>&1 & pid=$!; " +
                             "for i in $(seq 600); do [ \"$(wc -l < " + dir + "/run/losses.csv 2>/dev/null)\" -ge 4 ] && break; " +
                             "sleep 0.1; done; kill -TERM $pid; wait $pid; echo rc=$?";
  FILE* pipe = ::popen(("sh -c '" + script + "'").c_str(), "r");
  ASSERT_NE(pipe, nullptr);
  std::string out;
  char buf[256];
  while (std::fgets(buf, sizeof buf, pipe)) out += buf;
  ::pclose(pipe);
  EXPECT_NE(out.find("rc=143"), std::string::npos) << out;
  std::ifstream log(dir + "/log.txt");
  const std::string log_text((std::istreambuf_iterator<char>(log)), std::istreambuf_iterator<char>());
  EXPECT_NE(log_text.find("stopped by signal 15"), std::string::npos) << log_text;
  ASSERT_TRUE(fs::exists(dir + "/run/checkpoint.pt"));
  torch::serialize::InputArchive archive;
  archive.load_from(dir + "/run/checkpoint.pt");
  torch::Tensor it;
  archive.read("iteration", it);
  const int64_t stopped = it.item<int64_t>();
  EXPECT_GE(stopped, 3);
  EXPECT_LT(stopped, 100000);
  const auto r = test::run_cli("train --stage 2d --config " + dir + "/tiny.json --data-root " + root + " --out " + dir +
                               "/run --resume --iterations " + std::to_string(stopped + 1));
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("at iteration " + std::to_string(stopped)), std::string::npos) << r.output;
  fs::remove_all(dir);
}

// The CLI path a user takes: train a few iterations, export float16 weights, evaluate both files;
// bad model files give a one-line error and a non-zero exit.
TEST_F(Model2dTest, CliTrainExportEvaluate) {
  const std::string dir = temp_dir("cli2d");
  const std::string root = std::string(P3D_SAMPLES_DIR) + "/front3d-boxroom";
  std::ofstream(dir + "/tiny.json") << tiny_config().dump();
  auto r = test::run_cli("train --stage 2d --config " + dir + "/tiny.json --data-root " + root + " --out " + dir +
                         "/run --iterations 2");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = test::run_cli("export-2d --checkpoint " + dir + "/run/checkpoint.pt --out " + dir + "/m16.pt");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("(float16)"), std::string::npos) << r.output;
  EXPECT_LT(fs::file_size(dir + "/m16.pt"), fs::file_size(dir + "/run/checkpoint.pt"));
  for (const std::string model : {"/run/checkpoint.pt", "/m16.pt"}) {
    r = test::run_cli("evaluate-2d --model " + dir + model + " --data-root " + root + " --list train_list_3d.txt --json " +
                      dir + "/m.json");
    ASSERT_EQ(r.exit_code, 0) << r.output;
    std::ifstream in(dir + "/m.json");
    const nlohmann::json m = nlohmann::json::parse(in);
    for (const char* key : {"depth_abs_rel", "depth_rmse", "depth_delta1", "box_ap", "box_ap50", "mask_ap", "mask_ap50"})
      EXPECT_TRUE(m.contains(key)) << key;
    EXPECT_EQ(m["num_images"], 1);
    EXPECT_GT(m["depth_abs_rel"].get<double>(), 0.0);
    EXPECT_GE(m["depth_abs_rel_median_scaled"].get<double>(), 0.0);
    // One view: its scale ratio is every percentile.
    const nlohmann::json& ratio = m["depth_scale_ratio"];
    EXPECT_GT(ratio["p50"].get<double>(), 0.0);
    EXPECT_EQ(ratio["p10"], ratio["p50"]);
    EXPECT_EQ(ratio["p90"], ratio["p50"]);
    // By GT depth and by kind of surface: the bins hold every valid pixel once, so their
    // pixel-weighted abs-rel is the whole image's; the kinds hold the labelled pixels.
    const nlohmann::json& bins = m["depth_by_distance"]["bins"];
    ASSERT_EQ(bins.size(), 7u);
    EXPECT_EQ(m["depth_by_distance"]["bin_edges_m"], nlohmann::json({0, 1, 2, 3, 4, 5, 6, 7}));
    int64_t binned = 0;
    double weighted = 0;
    for (const auto& b : bins) {
      binned += b["pixels"].get<int64_t>();
      if (b["pixels"].get<int64_t>() > 0) weighted += b["pixels"].get<int64_t>() * b["abs_rel"].get<double>();
    }
    EXPECT_GT(binned, 0);
    EXPECT_NEAR(weighted / static_cast<double>(binned), m["depth_abs_rel"].get<double>(), 1e-9);
    int64_t labelled = 0;
    for (const char* kind : {"things", "wall", "floor", "ceiling"}) {
      ASSERT_TRUE(m["depth_by_surface"].contains(kind)) << kind;
      labelled += m["depth_by_surface"][kind]["pixels"].get<int64_t>();
    }
    EXPECT_GT(m["depth_by_surface"]["wall"]["pixels"].get<int64_t>(), 0);
    EXPECT_LE(labelled, binned);
    EXPECT_EQ(m["score_threshold"], 0.0);  // tiny_config's
    EXPECT_EQ(m["max_detections"], 7);
    // Per class: the classes with GT, named.
    ASSERT_TRUE(m["per_class"].is_object());
    EXPECT_EQ(m["per_class"].empty(), m["box_ap"].is_null());
    for (const auto& [id, c] : m["per_class"].items()) {
      EXPECT_EQ(c["name"], class_name(std::stoi(id))) << id;
      EXPECT_GT(c["gt"].get<int64_t>(), 0) << id;
      EXPECT_TRUE(c.contains("box_ap50") && c.contains("mask_ap50")) << id;
    }
  }
  r = test::run_cli("evaluate-2d --model " + dir + "/m16.pt --data-root " + root + " --list train_list_3d.txt --json " +
                    dir + "/m.json --score-threshold 0.05 --max-detections 3");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  {
    std::ifstream in(dir + "/m.json");
    const nlohmann::json m = nlohmann::json::parse(in);
    EXPECT_EQ(m["score_threshold"], 0.05);
    EXPECT_EQ(m["max_detections"], 3);
  }
  std::ofstream(dir + "/junk.pt") << "not an archive";
  r = test::run_cli("evaluate-2d --model " + dir + "/junk.pt --data-root " + root + " --list train_list_3d.txt --json " +
                    dir + "/j.json");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("junk.pt: not a LibTorch archive"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(dir + "/j.json"));
  fs::remove_all(dir);
}

// predict-2d writes what the model predicts: depth (EXR) equal to the in-process prediction,
// an instance map consistent with instances.json and semantics.png, θ of the model's shape;
// another photo size is resized, another aspect centre-cropped; a missing or corrupt photo is a
// one-line error.
TEST_F(Model2dTest, CliPredict2dWritesTheModelsPrediction) {
  const std::string dir = temp_dir("predict2d");
  torch::manual_seed(3);
  Model2d model(tiny_options());
  save_model2d(model, tiny_config(), dir + "/m.pt");
  const std::string photo = std::string(P3D_SAMPLES_DIR) + "/front3d-boxroom/boxroom-1/rgb_0001.png";
  auto r = test::run_cli("predict-2d " + photo + " --model " + dir + "/m.pt --out " + dir + "/p --theta");
  ASSERT_EQ(r.exit_code, 0) << r.output;

  model->eval();
  const io::Image8 img = io::read_image_rgb8(photo);
  const torch::Tensor rgb = torch::from_blob(const_cast<uint8_t*>(img.data.data()), {img.height, img.width, 3}, torch::kUInt8);
  const Prediction2d p = model->predict(data::normalize_rgb(rgb).unsqueeze(0)).at(0);
  const io::ImageF depth = io::read_exr_depth(dir + "/p/depth.exr");
  ASSERT_EQ(depth.width, 32);
  ASSERT_EQ(depth.height, 24);
  const torch::Tensor d = torch::from_blob(const_cast<float*>(depth.data.data()), {24, 32}, torch::kFloat);
  EXPECT_TRUE(torch::allclose(d, p.depth, 1e-5, 1e-5));
  const io::NdArray theta = io::read_npy(dir + "/p/theta.npy");
  EXPECT_EQ(theta.shape, (std::vector<int64_t>{24, 24, 32}));

  std::ifstream in(dir + "/p/instances.json");
  const nlohmann::json j = nlohmann::json::parse(in);
  const int64_t D = p.detections.scores.size(0);
  ASSERT_GT(D, 0);  // score threshold 0: the untrained model detects something
  ASSERT_EQ(static_cast<int64_t>(j["instances"].size()), D);
  EXPECT_EQ(j["width"], 320);
  EXPECT_EQ(j["resized"], false);
  const io::Image16 ids = io::read_png_u16(dir + "/p/instances.png");
  const io::Image8 classes = io::read_image_rgb8(dir + "/p/semantics.png");
  ASSERT_EQ(ids.width, 320);
  ASSERT_EQ(ids.height, 240);
  std::vector<int64_t> pixels(static_cast<size_t>(D) + 1, 0);
  for (int y = 0; y < ids.height; ++y)
    for (int x = 0; x < ids.width; ++x) {
      const uint16_t id = ids.at(y, x);
      ASSERT_LE(id, D);
      ++pixels[id];
      const int64_t cls = id == 0 ? 0 : j["instances"][id - 1]["class"].get<int64_t>();
      ASSERT_EQ(classes.at(y, x, 0), cls) << x << "," << y;
    }
  for (int64_t k = 0; k < D; ++k) {
    const auto& inst = j["instances"][static_cast<size_t>(k)];
    EXPECT_EQ(inst["id"], k + 1);
    EXPECT_EQ(inst["pixels"], pixels[static_cast<size_t>(k) + 1]);
    EXPECT_NEAR(inst["score"].get<double>(), p.detections.scores[k].item<double>(), 1e-6);
    EXPECT_EQ(inst["name"], class_name(inst["class"].get<int32_t>()));
    // A pixel belongs to the best-scoring detection whose mask covers it.
    if (k == 0) {
      const int64_t covered = (p.masks[0] >= 0.5).sum().item<int64_t>();
      EXPECT_EQ(inst["pixels"], covered);
    }
  }

  // Twice the size: resized to the model's 320x240 image.
  io::Image8 big(640, 480, 3);
  for (int y = 0; y < 480; ++y)
    for (int x = 0; x < 640; ++x)
      for (int c = 0; c < 3; ++c) big.at(y, x, c) = img.at(y / 2, x / 2, c);
  io::write_png(dir + "/big.png", big);
  r = test::run_cli("predict-2d " + dir + "/big.png --model " + dir + "/m.pt --out " + dir + "/q");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::ifstream in2(dir + "/q/instances.json");
  const nlohmann::json j2 = nlohmann::json::parse(in2);
  EXPECT_EQ(j2["resized"], true);
  EXPECT_EQ(j2["width"], 320);
  EXPECT_EQ(io::read_png_u16(dir + "/q/instances.png").width, 320);
  EXPECT_FALSE(fs::exists(dir + "/q/theta.npy"));

  // Another aspect: the centred part of the model's aspect, not a stretched photo. The photo
  // between two 160-pixel bands of noise at 640x240 predicts exactly the photo's depth.
  io::Image8 wide(640, 240, 3);
  for (int y = 0; y < 240; ++y)
    for (int x = 0; x < 640; ++x)
      for (int c = 0; c < 3; ++c)
        wide.at(y, x, c) = x >= 160 && x < 480 ? img.at(y, x - 160, c) : static_cast<uint8_t>((x * 37 + y * 11 + c * 5) % 251);
  io::write_png(dir + "/wide.png", wide);
  r = test::run_cli("predict-2d " + dir + "/wide.png --model " + dir + "/m.pt --out " + dir + "/w");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("centred 320x240 part"), std::string::npos) << r.output;
  const io::ImageF wide_depth = io::read_exr_depth(dir + "/w/depth.exr");
  ASSERT_EQ(wide_depth.width, 32);
  EXPECT_EQ(wide_depth.data, depth.data);

  // Bad input: one line naming the file, non-zero exit, nothing written.
  r = test::run_cli("predict-2d " + dir + "/none.png --model " + dir + "/m.pt --out " + dir + "/x");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("none.png"), std::string::npos) << r.output;
  std::ofstream(dir + "/bad.png") << "\x89PNG\r\n\x1a\n garbage";
  r = test::run_cli("predict-2d " + dir + "/bad.png --model " + dir + "/m.pt --out " + dir + "/x");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("bad.png"), std::string::npos) << r.output;
  EXPECT_EQ(std::count(r.output.begin(), r.output.end(), '\n'), 1) << r.output;
  EXPECT_FALSE(fs::exists(dir + "/x"));
  fs::remove_all(dir);
}

// Resume proven by equality: 2 iterations, stop, resume for 2 more give the weights of 4 straight.
// train2d.bfloat16_autocast: the encoder and depth decoder under bfloat16 autocast give float32
// outputs close to float32's, gradients for the same parameters pointing the same way, and leave
// the thread's autocast state as it was.
// On a CPU whose oneDNN has no bfloat16 convolutions (AVX2) both the model and the trainer
// refuse with one line instead (what the test then checks; it says which case it ran).
TEST_F(Model2dTest, Bfloat16AutocastIsCloseToFloat32AndLeavesNoStateBehind) {
  torch::manual_seed(0);
  Model2d model(tiny_options());
  const Batch2d batch = tiny_batch();
  if (!model2d::bfloat16_convolutions_available()) {
    std::cout << "[ NOTE     ] no bfloat16 convolutions on this CPU: checking the refusals\n";
    EXPECT_THROW(model->forward(batch.images, true), c10::Error);
    EXPECT_FALSE(at::autocast::is_cpu_enabled());
    auto json = tiny_config();
    json["train2d"]["bfloat16_autocast"] = true;
    const std::string dir = temp_dir("bf16_refused");
    const std::string m = test::input_error_of([&] {
      train::train_2d(Config::from_json(json, "tiny.json"), std::string(P3D_SAMPLES_DIR) + "/front3d-boxroom", dir, false, 1);
    });
    EXPECT_NE(m.find("train2d.bfloat16_autocast needs bfloat16 convolutions"), std::string::npos) << m;
    EXPECT_FALSE(fs::exists(dir + "/losses.csv"));
    fs::remove_all(dir);
    return;
  }
  std::cout << "[ NOTE     ] bfloat16 convolutions available: comparing with float32\n";
  const Model2dOutput f32 = model->forward(batch.images);
  const Model2dOutput bf16 = model->forward(batch.images, /*bfloat16_autocast=*/true);
  EXPECT_FALSE(at::autocast::is_cpu_enabled());
  auto relative = [](const torch::Tensor& a, const torch::Tensor& b) {
    return ((a - b).norm() / b.norm()).item<double>();
  };
  for (const auto& [name, a, b] : {std::tuple{"depth", bf16.depth, f32.depth}, std::tuple{"theta", bf16.theta, f32.theta},
                                   std::tuple{"c4", bf16.c4, f32.c4}}) {
    EXPECT_EQ(a.scalar_type(), torch::kFloat) << name;
    EXPECT_EQ(a.sizes(), b.sizes()) << name;
    const double r = relative(a, b);
    EXPECT_LT(r, 0.05) << name;
    EXPECT_GT(r, 0.0) << name << ": bfloat16 changed nothing, so autocast did not run";
  }
  // The depth loss: the detection terms' RoI samples follow the proposals, which bfloat16 moves.
  auto gradient = [&](bool autocast, const std::string& term) {
    model->zero_grad();
    torch::manual_seed(5);
    model->losses(batch, autocast)[term].backward();
    std::vector<torch::Tensor> g;
    for (const auto& p : model->parameters())
      g.push_back(p.grad().defined() ? p.grad().flatten() : torch::zeros({p.numel()}));
    return g;
  };
  const std::vector<torch::Tensor> t32 = gradient(false, "total"), t16 = gradient(true, "total");
  for (size_t i = 0; i < t32.size(); ++i) {
    EXPECT_TRUE(torch::isfinite(t16[i]).all().item<bool>()) << "parameter " << i;
    EXPECT_EQ(t32[i].abs().max().item<double>() > 0, t16[i].abs().max().item<double>() > 0) << "parameter " << i;
  }
  const torch::Tensor g32 = torch::cat(gradient(false, "depth")), g16 = torch::cat(gradient(true, "depth"));
  ASSERT_GT(g32.norm().item<double>(), 0.0);
  const double cosine = (g32 * g16).sum().item<double>() / (g32.norm() * g16.norm()).item<double>();
  EXPECT_GT(cosine, 0.99);
  EXPECT_FALSE(at::autocast::is_cpu_enabled());
  auto both = tiny_config();
  both["train2d"]["bfloat16_autocast"] = true;
  both["train2d"]["float64"] = true;
  const std::string m = test::input_error_of([&] { train::Train2dOptions::from_config(Config::from_json(both, "both.json")); });
  EXPECT_NE(m.find("exclude each other"), std::string::npos) << m;
}

// N + M iterations straight = N, stop, resume for M (same weights to float tolerance); returns
// the straight run's weights.
torch::Tensor expect_resumed_training_equals_straight_training(bool bfloat16_autocast) {
  nlohmann::json json = tiny_config();
  json["train2d"]["bfloat16_autocast"] = bfloat16_autocast;
  const Config config = Config::from_json(json, "tiny");
  const std::string root = std::string(P3D_SAMPLES_DIR) + "/front3d-boxroom";
  const std::string straight = temp_dir("train_straight"), resumed = temp_dir("train_resumed");
  train::train_2d(config, root, straight, false, 4);
  train::train_2d(config, root, resumed, false, 2);
  Model2d mid = load_model2d(resumed + "/checkpoint.pt");
  const auto r = train::train_2d(config, root, resumed, true, 4);
  EXPECT_EQ(r.iterations_done, 4);
  Model2d a = load_model2d(straight + "/checkpoint.pt"), b = load_model2d(resumed + "/checkpoint.pt");
  const auto pa = a->named_parameters(), pb = b->named_parameters();
  EXPECT_EQ(pa.size(), pb.size());
  if (pa.size() != pb.size()) return {};
  double max_diff = 0;
  for (const auto& p : pa) max_diff = std::max(max_diff, (p.value() - pb[p.key()]).abs().max().item<double>());
  EXPECT_LT(max_diff, 1e-6);
  // The resumed iterations did change the weights (so the equality is not that of untouched ones).
  double moved = 0;
  for (const auto& p : pa) moved = std::max(moved, (p.value() - mid->named_parameters()[p.key()]).abs().max().item<double>());
  EXPECT_GT(moved, 1e-5);
  std::vector<torch::Tensor> weights;
  for (const auto& p : a->parameters()) weights.push_back(p.detach().flatten());
  fs::remove_all(straight);
  fs::remove_all(resumed);
  return torch::cat(weights);
}

TEST_F(Model2dTest, ResumedTrainingEqualsStraightTraining) {
  std::vector<torch::Tensor> weights;
  // Without bfloat16 convolutions the trainer refuses bfloat16_autocast (checked by
  // Bfloat16AutocastIsCloseToFloat32AndLeavesNoStateBehind): float32 alone then.
  const bool bf16_here = model2d::bfloat16_convolutions_available();
  std::cout << "[ NOTE     ] resume checked in float32" << (bf16_here ? " and bfloat16 autocast\n" : " only (no bfloat16 convolutions here)\n");
  for (const bool bf16 : {false, true}) {
    if (bf16 && !bf16_here) return;
    SCOPED_TRACE(bf16 ? "bfloat16 autocast" : "float32");
    weights.push_back(expect_resumed_training_equals_straight_training(bf16));
  }
  // train2d.bfloat16_autocast reaches the training step: its run is not float32's.
  ASSERT_TRUE(weights[0].defined() && weights[1].defined());
  EXPECT_GT((weights[0] - weights[1]).abs().max().item<double>(), 1e-6);
}
