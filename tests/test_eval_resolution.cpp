// SPDX-License-Identifier: MIT
// The evaluation resolution (6 cm protocol): block downsampling of a hand-made volume and of a
// frustum mask against hand-computed values, and the choice of the factor.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>

#include "core/labels.h"
#include "eval/resolution.h"
#include "test_grids.h"
#include "test_util.h"

using namespace p3d;
using namespace p3d::eval;

namespace {

class EvalResolution : public ::testing::Test {
 protected:
  void SetUp() override { torch::manual_seed(0); }
};

// A 4x4x4 volume whose 2x2x2 blocks hold chosen distances and labels.
PanopticVolume hand_made_volume() {
  PanopticVolume v{torch::full({4, 4, 4}, 3.0f), torch::zeros({4, 4, 4}, torch::kInt32),
                   torch::zeros({4, 4, 4}, torch::kInt32)};
  auto set = [&](int x, int y, int z, float d, int32_t sem, int32_t ins) {
    v.distance[x][y][z] = d;
    v.semantic[x][y][z] = sem;
    v.instance[x][y][z] = ins;
  };
  // Block (0,0,0): |0.8| twice; (0,1,0) comes before (1,0,1) in block order.
  set(0, 1, 0, 0.8f, kWall, 0);
  set(1, 0, 1, -0.8f, kSofa, 4);
  // Block (1,0,0): all 2.0; the labelled voxel is no surface voxel, so no labels.
  for (int x = 2; x < 4; ++x)
    for (int y = 0; y < 2; ++y)
      for (int z = 0; z < 2; ++z) set(x, y, z, 2.0f, 0, 0);
  set(2, 0, 0, 2.0f, kChair, 9);
  // Block (0,1,0): the smallest magnitude is 0.5 (table 2), not the chair at 1.9.
  set(0, 2, 0, 1.9f, kChair, 1);
  set(1, 3, 1, -1.2f, kTable, 2);
  set(1, 2, 1, 0.5f, kTable, 2);
  // Block (1,1,0): nearest at 1.2: a coarse surface voxel (0.6) without labels.
  set(3, 3, 0, 1.2f, kLamp, 3);
  set(2, 2, 1, 1.6f, kLamp, 3);
  // Block (1,1,1): a voxel on the surface.
  set(3, 2, 3, 0.0f, kFloor, 0);
  // Block (0,0,1): -0.3 and 0.3 tie; (0,0,2) comes first, the sign is kept.
  set(0, 0, 2, -0.3f, kBed, 7);
  set(1, 1, 3, 0.3f, kCabinet, 8);
  // Blocks (1,0,1) and (0,1,1) stay at 3.0.
  return v;
}

struct Expected {
  int x, y, z;
  float distance;
  int32_t semantic, instance;
};

const Expected kExpected[] = {
    {0, 0, 0, 0.4f, kWall, 0},   {1, 0, 0, 1.0f, 0, 0},       {0, 1, 0, 0.25f, kTable, 2},
    {1, 1, 0, 0.6f, 0, 0},       {1, 1, 1, 0.0f, kFloor, 0},  {0, 0, 1, -0.15f, kBed, 7},
    {1, 0, 1, 1.5f, 0, 0},       {0, 1, 1, 1.5f, 0, 0},
};

void expect_hand_computed(const PanopticVolume& c) {
  ASSERT_EQ(c.distance.sizes(), (std::vector<int64_t>{2, 2, 2}));
  ASSERT_EQ(c.semantic.scalar_type(), torch::kInt32);
  ASSERT_EQ(c.instance.scalar_type(), torch::kInt32);
  for (const Expected& e : kExpected) {
    EXPECT_FLOAT_EQ(c.distance[e.x][e.y][e.z].item<float>(), e.distance) << e.x << e.y << e.z;
    EXPECT_EQ(c.semantic[e.x][e.y][e.z].item<int32_t>(), e.semantic) << e.x << e.y << e.z;
    EXPECT_EQ(c.instance[e.x][e.y][e.z].item<int32_t>(), e.instance) << e.x << e.y << e.z;
  }
}

}  // namespace

TEST_F(EvalResolution, DownsamplesAHandMadeVolume) {
  const PanopticVolume v = hand_made_volume();
  expect_hand_computed(downsample_volume(v, 2));
  // uint8 labels (as the dataset reader gives them) downsample alike.
  expect_hand_computed(downsample_volume({v.distance, v.semantic.to(torch::kUInt8), v.instance.to(torch::kUInt8)}, 2));
  // Factor 1 is the identity.
  const PanopticVolume same = downsample_volume(v, 1);
  EXPECT_TRUE(torch::equal(same.distance, v.distance));
  EXPECT_TRUE(torch::equal(same.semantic, v.semantic));
}

TEST_F(EvalResolution, FactorFourTakesWholeBlocks) {
  // One 4x4x4 block: the smallest magnitude over all 64 voxels, divided by 4.
  const PanopticVolume c = downsample_volume(hand_made_volume(), 4);
  ASSERT_EQ(c.distance.sizes(), (std::vector<int64_t>{1, 1, 1}));
  EXPECT_FLOAT_EQ(c.distance.item<float>(), 0.0f);
  EXPECT_EQ(c.semantic.item<int32_t>(), kFloor);
}

TEST_F(EvalResolution, DownsamplesTheFrustumMask) {
  torch::Tensor mask = torch::zeros({4, 4, 4}, torch::kBool);
  mask[3][0][2] = true;  // one voxel of block (1, 0, 1)
  mask.index_put_({torch::indexing::Slice(0, 2), torch::indexing::Slice(0, 2), torch::indexing::Slice(0, 2)}, true);
  const torch::Tensor c = downsample_mask(mask, 2);
  ASSERT_EQ(c.sizes(), (std::vector<int64_t>{2, 2, 2}));
  ASSERT_EQ(c.scalar_type(), torch::kBool);
  for (int x = 0; x < 2; ++x)
    for (int y = 0; y < 2; ++y)
      for (int z = 0; z < 2; ++z) {
        const bool inside = (x == 0 && y == 0 && z == 0) || (x == 1 && y == 0 && z == 1);
        EXPECT_EQ(c[x][y][z].item<bool>(), inside) << x << y << z;
      }
}

TEST_F(EvalResolution, FactorOfAVoxelSize) {
  EXPECT_EQ(evaluation_factor(0.03, 0.03, {256, 256, 256}), 1);
  EXPECT_EQ(evaluation_factor(0.06, 0.03, {256, 256, 256}), 2);
  EXPECT_DOUBLE_EQ(default_evaluation_voxel_size("front3d"), 0.03);
  EXPECT_DOUBLE_EQ(default_evaluation_voxel_size("matterport"), 0.06);
  EXPECT_NE(test::input_error_of([] { evaluation_factor(0.045, 0.03, {256, 256, 256}); }).find("whole multiple"),
            std::string::npos);
  EXPECT_NE(test::input_error_of([] { evaluation_factor(0.02, 0.03, {256, 256, 256}); }).find("whole multiple"),
            std::string::npos);
  EXPECT_NE(test::input_error_of([] { evaluation_factor(0.06, 0.03, {256, 255, 256}); }).find("255"),
            std::string::npos);
  const PanopticVolume odd{torch::zeros({5, 4, 4}), torch::zeros({5, 4, 4}, torch::kInt32),
                           torch::zeros({5, 4, 4}, torch::kInt32)};
  EXPECT_NE(test::input_error_of([&] { downsample_volume(odd, 2); }).find("dim 5"), std::string::npos);
}

// The observed region on test::small_grid (4 x 4 pixels, fx = fy = 4, 0.25 m voxels; voxel z
// index k has its centre at (k + 2) / 4 m): with every pixel
// at 1.6 m, the voxels projecting into the image with k <= 5 (centre 1.75 m, at most one voxel
// behind 1.6 m) are observed, k = 6 (2.0 m) and beyond are not, nor voxels projecting outside the
// image; a pixel without depth observes nothing; a depth map of another size is an input error.
TEST(ObservedRegion, IsTheFreeSpaceAndSurfaceInFrontOfTheDepth) {
  const geometry::FrustumGrid grid = test::small_grid();
  torch::Tensor depth = torch::full({4, 4}, 1.6f);
  // The pixel a voxel's centre projects to, from the pinhole model (centre x = (i - 3) / 4 m,
  // y = (j - 3) / 4 m: min corner -3, no padding on x and y for this frustum).
  auto pixel = [](int i, int k) { return static_cast<int>(std::floor(4.0 * ((i - 3) / 4.0) / ((k + 2) / 4.0) + 1.5 + 0.5)); };
  auto expect_region = [&](const torch::Tensor& r, int blind_u, int blind_v) {
    for (int x = 0; x < 8; ++x)
      for (int y = 0; y < 8; ++y)
        for (int z = 0; z < 8; ++z) {
          const int u = pixel(x, z), v = pixel(y, z);
          const bool seen = u >= 0 && u < 4 && v >= 0 && v < 4 && !(u == blind_u && v == blind_v) && z <= 5;
          EXPECT_EQ(r[x][y][z].item<bool>(), seen) << x << " " << y << " " << z;
        }
  };
  const torch::Tensor r = eval::observed_region(grid, depth);
  expect_region(r, -1, -1);
  EXPECT_TRUE(r[1][1][4].item<bool>());   // the surface voxel of pixel (0, 0)
  EXPECT_TRUE(r[1][1][5].item<bool>());   // one voxel behind it
  EXPECT_FALSE(r[1][1][6].item<bool>());  // two
  EXPECT_FALSE(r[7][7][0].item<bool>());  // outside the image at 0.5 m
  depth[0][0] = 0.0f;
  expect_region(eval::observed_region(grid, depth), 0, 0);
  EXPECT_NE(test::input_error_of([&] { eval::observed_region(grid, torch::full({3, 4}, 1.6f)); })
                .find("observed region: depth must be float32 [4, 4]"),
            std::string::npos);
}
