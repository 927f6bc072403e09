// SPDX-License-Identifier: MIT
// Lifting (src/lifting): voxels, projective distances and channels against values computed by
// hand on small grids, and the 2D -> 3D instance channel assignment.
#include <gtest/gtest.h>
#include <torch/types.h>

#include <map>
#include <set>
#include <tuple>

#include "geometry/frustum_grid.h"
#include "lifting/lifting.h"
#include "test_grids.h"

using namespace p3d;

namespace {

using test::small_grid;

using Voxel = std::tuple<int, int, int>;
std::map<Voxel, int64_t> rows_of(const lifting::LiftedVolume& v) {
  std::map<Voxel, int64_t> m;
  auto c = v.coords.accessor<int32_t, 2>();
  for (int64_t i = 0; i < v.coords.size(0); ++i) m[{c[i][0], c[i][1], c[i][2]}] = i;
  return m;
}

}  // namespace

TEST(Lifting, PlanarDepthLiftsToTheHandComputedBand) {
  const auto grid = small_grid(0.25, {8, 8, 8});
  ASSERT_EQ(grid.pad()[2], 2);
  // Depth 1.6 m everywhere: g_x = 1.6 (u - 1.5) + 3 -> 0.6, 2.2, 3.8, 5.4 -> voxels 1, 2, 4, 5;
  // g_z = 6.4 - 2 = 4.4 -> voxel 4; band -3..3 -> z 1..7, d = 4.4 - z.
  const torch::Tensor depth = torch::full({4, 4}, 1.6f);
  const auto v = lifting::lift(grid, depth, {}, {}, 3, /*seed=*/1);
  ASSERT_EQ(v.features.size(1), 2);
  const auto rows = rows_of(v);
  std::set<Voxel> expected;
  for (int x : {1, 2, 4, 5})
    for (int y : {1, 2, 4, 5})
      for (int z = 1; z <= 7; ++z) expected.insert({x, y, z});
  std::set<Voxel> got;
  for (const auto& [vox, row] : rows) got.insert(vox);
  EXPECT_EQ(got, expected);
  EXPECT_EQ(v.coords.size(0), 16 * 7);  // one row per voxel
  for (const auto& [vox, row] : rows) {
    const float d = 4.4f - static_cast<float>(std::get<2>(vox));
    EXPECT_NEAR(v.distance[row].item<float>(), d, 1e-4);
    EXPECT_EQ(v.features[row][0].item<float>(), d > 0 ? 1.0f : -1.0f);
    EXPECT_NEAR(v.features[row][1].item<float>(), std::abs(d), 1e-4);
    // The pixel the voxel came from: column by x, row by y.
    const int64_t pixel = v.pixels[row].item<int64_t>();
    const std::map<int, int> col{{1, 0}, {2, 1}, {4, 2}, {5, 3}};
    EXPECT_EQ(pixel % 4, col.at(std::get<0>(vox)));
    EXPECT_EQ(pixel / 4, col.at(std::get<1>(vox)));
  }
  // Sorted by flat index.
  int64_t last = -1;
  for (int64_t i = 0; i < v.coords.size(0); ++i) {
    const int64_t flat = grid.flat_index({v.coords[i][0].item<int32_t>(), v.coords[i][1].item<int32_t>(),
                                          v.coords[i][2].item<int32_t>()});
    EXPECT_GT(flat, last);
    last = flat;
  }
}

TEST(Lifting, PixelsOutsideTheGridAndWithoutDepthAreDropped) {
  const auto grid = small_grid(0.25, {8, 8, 8});
  torch::Tensor depth = torch::zeros({4, 4});
  // Pixel (u=1, v=2) at 2.1 m: g_z = 8.4 - 2 = 6.4 -> voxel 6, band 3..9 of which 8, 9 fall out;
  // g_x = 2.1 * -0.5 + 3 = 1.95 -> 2, g_y = 2.1 * 0.5 + 3 = 4.05 -> 4.
  depth[2][1] = 2.1f;
  // Pixel (u=3, v=0) at 1.0 m: g_z = 2 -> voxel 2, band -1..5, -1 falls out; g_x = 4.5 -> 5
  // (round half away from zero), g_y = -1.5 + 3 = 1.5 -> 2.
  depth[0][3] = 1.0f;
  depth[3][3] = std::numeric_limits<float>::quiet_NaN();
  depth[1][1] = -1.0f;
  const auto v = lifting::lift(grid, depth, {}, {}, 3, 7);
  std::set<Voxel> got;
  for (const auto& [vox, row] : rows_of(v)) got.insert(vox);
  std::set<Voxel> expected;
  for (int z = 3; z <= 7; ++z) expected.insert({2, 4, z});
  for (int z = 0; z <= 5; ++z) expected.insert({5, 2, z});
  EXPECT_EQ(got, expected);
  // A frustum mask removes what it excludes.
  torch::Tensor mask = torch::ones({8, 8, 8}, torch::kBool);
  mask.select(2, 7).fill_(false);
  const auto masked = lifting::lift(grid, depth, {}, {}, 3, 7, mask);
  EXPECT_EQ(masked.coords.size(0), static_cast<int64_t>(expected.size()) - 1);
}

TEST(Lifting, SeveralPixelsPerVoxelTakeOneChosenBySeed) {
  // 0.5 m voxels: min = (-1.5, -1.5, 2), extent (4, 4, 2), grid 4 x 4 x 8, pad (0, 0, 3):
  // at 1 m, g_x = 2 (u - 1.5) / 4 + 1.5 = u / 2 + 0.75 -> voxels 1, 1, 2, 2: pixel columns
  // {0, 1} share x = 1 and {2, 3} share x = 2, so every voxel has 4 candidate pixels.
  const auto grid = small_grid(0.5, {4, 4, 8});
  const torch::Tensor depth = torch::ones({4, 4});
  torch::Tensor theta = torch::arange(16, torch::kFloat).view({1, 4, 4}) * 10;  // pixel index * 10
  const auto a = lifting::lift(grid, depth, theta, {}, 1, 11);
  const auto b = lifting::lift(grid, depth, theta, {}, 1, 11);
  EXPECT_EQ(a.coords.size(0), 2 * 2 * 3);
  EXPECT_TRUE(torch::equal(a.pixels, b.pixels));  // same seed, same choice
  std::map<Voxel, std::set<int64_t>> seen;
  for (uint64_t seed = 0; seed < 40; ++seed) {
    const auto v = lifting::lift(grid, depth, theta, {}, 1, seed);
    for (const auto& [vox, row] : rows_of(v)) {
      const int64_t p = v.pixels[row].item<int64_t>();
      const int u = static_cast<int>(p % 4), vv = static_cast<int>(p / 4);
      EXPECT_EQ(u / 2 + 1, std::get<0>(vox));
      EXPECT_EQ(vv / 2 + 1, std::get<1>(vox));
      EXPECT_EQ(v.features[row][2].item<float>(), static_cast<float>(p * 10));  // θ of that pixel
      seen[vox].insert(p);
    }
  }
  for (const auto& [vox, pixels] : seen) EXPECT_GE(pixels.size(), 3u);  // every candidate can win
}

TEST(Lifting, ChannelsAreDistanceThetaInstancesAndBatchesBecomeOneSparseTensor) {
  const auto grid = small_grid(0.25, {8, 8, 8});
  const torch::Tensor depth = torch::full({4, 4}, 1.6f);
  const torch::Tensor theta = torch::randn({5, 4, 4});
  const torch::Tensor inst = torch::rand({4, 4, 4});
  const auto v = lifting::lift(grid, depth, theta, inst, 2, 3);
  ASSERT_EQ(v.features.size(1), 2 + 5 + 4);
  for (int64_t i = 0; i < v.coords.size(0); i += 7) {
    const int64_t p = v.pixels[i].item<int64_t>();
    EXPECT_TRUE(torch::allclose(v.features[i].narrow(0, 2, 5), theta.view({5, 16}).select(1, p)));
    EXPECT_TRUE(torch::allclose(v.features[i].narrow(0, 7, 4), inst.view({4, 16}).select(1, p)));
  }
  const auto s = lifting::to_sparse({v, v});
  EXPECT_EQ(s.size(), 2 * v.coords.size(0));
  EXPECT_EQ(s.coordinates().select(1, 0).sum().item<int64_t>(), v.coords.size(0));
  // Wrong depth size: one line naming both sizes.
  try {
    lifting::lift(grid, torch::ones({3, 4}), {}, {}, 3, 0);
    FAIL();
  } catch (const std::exception& e) {
    EXPECT_NE(std::string(e.what()).find("depth is 4x3"), std::string::npos) << e.what();
  }
}

TEST(Lifting, InferenceChannelsFollowDetectionOrder) {
  const torch::Tensor scores = torch::tensor({0.9f, 0.6f, 0.4f, 0.7f, 0.55f});
  EXPECT_EQ(lifting::inference_channels(scores, 0.5, 15), (std::vector<int64_t>{1, 2, -1, 3, 4}));
  EXPECT_EQ(lifting::inference_channels(scores, 0.5, 2), (std::vector<int64_t>{1, 2, -1, -1, -1}));
}

TEST(Lifting, TrainingChannelsTakeTheMatchedObjectsIdAndDropTheRest) {
  // 10 x 10 masks. GT 0 (id 7): columns 0-4; GT 1 (id 3): columns 5-9.
  torch::Tensor gt = torch::zeros({2, 10, 10}, torch::kBool);
  gt[0].narrow(1, 0, 5).fill_(true);
  gt[1].narrow(1, 5, 5).fill_(true);
  torch::Tensor pred = torch::zeros({4, 10, 10});
  pred[0].narrow(1, 5, 4).fill_(0.9f);  // IoU 40/50 = 0.8 with GT 1
  pred[1].narrow(1, 4, 6).fill_(0.8f);  // IoU 50/60 with GT 1 (taken), 10/100 with GT 0
  pred[2].narrow(1, 0, 3).fill_(0.7f);  // IoU 30/50 = 0.6 with GT 0
  pred[3].narrow(1, 0, 2).fill_(0.4f);  // below 0.5: an empty mask
  const auto ch = lifting::training_channels(pred, gt, {7, 3}, 0.5);
  EXPECT_EQ(ch, (std::vector<int64_t>{3, -1, 7, -1}));
  // Exactly 0.5 does not match (strict).
  torch::Tensor half = torch::zeros({1, 10, 10});
  half[0].narrow(1, 0, 5).narrow(0, 0, 5).fill_(1.0f);  // 25 of GT 0's 50 pixels: IoU 0.5
  EXPECT_EQ(lifting::training_channels(half, gt, {7, 3}, 0.5), (std::vector<int64_t>{-1}));
}

TEST(Lifting, InstanceMapsPutEachMaskInItsChannelAndMarkUncoveredPixels) {
  // Two detections at 8 x 8, maps at 4 x 4 (2 x 2 area averages).
  torch::Tensor masks = torch::zeros({2, 8, 8});
  masks[0].narrow(0, 0, 4).narrow(1, 0, 4).fill_(1.0f);  // top-left quarter
  masks[1].narrow(0, 4, 4).fill_(0.25f);                 // bottom half, weak
  masks[1][4][4] = 1.0f;                                 // one strong pixel: mean 0.4375 in its cell
  const torch::Tensor maps = lifting::instance_maps(masks, {3, 1}, 4, 4, 4);
  ASSERT_EQ(maps.sizes(), (std::vector<int64_t>{5, 4, 4}));
  EXPECT_TRUE(torch::allclose(maps[3], at::adaptive_avg_pool2d(masks[0].view({1, 8, 8}), {4, 4})[0]));
  EXPECT_FLOAT_EQ(maps[1][2][2].item<float>(), 0.4375f);
  EXPECT_EQ(maps[2].abs().sum().item<float>(), 0.0f);
  EXPECT_EQ(maps[4].abs().sum().item<float>(), 0.0f);
  // Channel 0: 1 where no map reaches 0.5 (only the top-left quarter is covered).
  torch::Tensor expected0 = torch::ones({4, 4});
  expected0.narrow(0, 0, 2).narrow(1, 0, 2).fill_(0.0f);
  EXPECT_TRUE(torch::equal(maps[0], expected0));
  // No detections: channel 0 everywhere.
  const torch::Tensor none = lifting::instance_maps(torch::zeros({0, 8, 8}), {}, 4, 4, 4);
  EXPECT_EQ(none[0].sum().item<float>(), 16.0f);
  EXPECT_EQ(none.sum().item<float>(), 16.0f);
}
