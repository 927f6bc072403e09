// SPDX-License-Identifier: MIT
// Panoptic fusion and instance clustering on hand-made volumes.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <array>
#include <vector>

#include "core/labels.h"
#include "panoptic/clustering.h"
#include "panoptic/fusion.h"

using namespace p3d;
using namespace p3d::panoptic;
using torch::indexing::Slice;

namespace {

class PanopticFusion : public ::testing::Test {
 protected:
  void SetUp() override { torch::manual_seed(0); }
};

constexpr int64_t D = 16;

// Volumes of D^3 voxels: distance 3 (free), free space, no instance.
struct Volumes {
  torch::Tensor dist = torch::full({D, D, D}, 3.0f);
  torch::Tensor sem = torch::zeros({D, D, D}, torch::kInt32);
  torch::Tensor ins = torch::zeros({D, D, D}, torch::kInt32);
  /// A surface box (distance 0.5) of class `cls` and instance `id` over [a, b)^3.
  void object(int64_t a, int64_t b, int32_t cls, int32_t id) { object({a, b}, {a, b}, {a, b}, cls, id); }
  void object(std::array<int64_t, 2> x, std::array<int64_t, 2> y, std::array<int64_t, 2> z, int32_t cls, int32_t id) {
    const std::vector<torch::indexing::TensorIndex> box{Slice(x[0], x[1]), Slice(y[0], y[1]), Slice(z[0], z[1])};
    dist.index_put_(box, 0.5f);
    sem.index_put_(box, cls);
    ins.index_put_(box, id);
  }
};

}  // namespace

TEST_F(PanopticFusion, StuffPrecedenceInstanceClassesAndNearestFill) {
  Volumes v;
  torch::Tensor &dist = v.dist, &sem = v.sem, &ins = v.ins;
  // An object of 4x4x4 voxels, instance 2: mostly "chair", a few "table", one "wall" voxel.
  v.object(2, 6, kChair, 2);
  sem.index_put_({2, 2, Slice(2, 6)}, kTable);
  sem[5][5][5] = kWall;        // stuff wins over the instance
  sem[3][3][3] = kFreeSpace;   // free label inside the instance: takes the instance's class
  ins[4][4][4] = 0;            // chair label without instance: filled from the nearest voxel
  // A floor slab without instances, and an instance that has no thing label at all.
  dist.index_put_({Slice(), 12, Slice()}, -0.2f);
  sem.index_put_({Slice(), 12, Slice()}, kFloor);
  dist.index_put_({10, 2, 2}, 0.0f);
  ins.index_put_({10, 2, 2}, 7);
  // Far from the surface: never labelled.
  sem[8][8][8] = kBed;
  ins[8][8][8] = 2;

  const FusionResult r = panoptic_fusion(dist, sem, ins);
  ASSERT_EQ(r.instance_classes.size(), 1u);
  EXPECT_EQ(r.instance_classes.at(2), kChair);
  EXPECT_EQ(r.semantic[2][2][3].item<int32_t>(), kChair);  // table voxels follow the instance
  EXPECT_EQ(r.instance[2][2][3].item<int32_t>(), 2);
  EXPECT_EQ(r.semantic[5][5][5].item<int32_t>(), kWall);
  EXPECT_EQ(r.instance[5][5][5].item<int32_t>(), 0);
  EXPECT_EQ(r.semantic[3][3][3].item<int32_t>(), kChair);
  EXPECT_EQ(r.semantic[4][4][4].item<int32_t>(), kChair);
  EXPECT_EQ(r.instance[4][4][4].item<int32_t>(), 2);
  EXPECT_EQ(r.semantic[7][12][0].item<int32_t>(), kFloor);
  EXPECT_EQ(r.semantic[8][8][8].item<int32_t>(), 0);
  EXPECT_EQ(r.instance[8][8][8].item<int32_t>(), 0);
  // Instance 7 (no thing label) is dropped; its voxel is unlabelled and 3+ voxels from any label.
  EXPECT_EQ(r.semantic[10][2][2].item<int32_t>(), 0);
  EXPECT_EQ(r.instance[10][2][2].item<int32_t>(), 0);
  // With a larger fill radius it takes the nearest labelled voxel: (5, 2, 2), the chair.
  const FusionResult wide = panoptic_fusion(dist, sem, ins, {}, {}, FusionOptions().fill_radius(6));
  EXPECT_EQ(wide.semantic[10][2][2].item<int32_t>(), kChair);
  EXPECT_EQ(wide.instance[10][2][2].item<int32_t>(), 2);
  // Instances without a 2D detection are dropped: the object's voxels are then unlabelled (or
  // filled from stuff nearby).
  const FusionResult kept = panoptic_fusion(dist, sem, ins, {5});
  EXPECT_TRUE(kept.instance_classes.empty());
  EXPECT_EQ(kept.instance.max().item<int32_t>(), 0);
  EXPECT_EQ(kept.semantic[4][4][5].item<int32_t>(), kWall);  // nearest labelled voxel: (5, 5, 5)
  // The frustum mask removes everything outside.
  torch::Tensor mask = torch::ones({D, D, D}, torch::kBool);
  mask.index_put_({Slice(0, 8)}, false);
  const FusionResult masked = panoptic_fusion(dist, sem, ins, {}, mask);
  EXPECT_EQ(masked.semantic.index({Slice(0, 8)}).abs().sum().item<int64_t>(), 0);
  EXPECT_EQ(masked.semantic[9][12][0].item<int32_t>(), kFloor);
}

TEST_F(PanopticFusion, ClusteringSplitsBySeparationAndLabel) {
  torch::Tensor dist = torch::full({D, D, D}, 3.0f);
  torch::Tensor sem = torch::zeros({D, D, D}, torch::kInt32);
  // Two chairs: one cube, one pair of voxel rows touching diagonally (26-connected), a lamp next to
  // the first chair (other label: other cluster), a wall (stuff: no instance).
  dist.index_put_({Slice(1, 4), Slice(1, 4), Slice(1, 4)}, 0.0f);
  sem.index_put_({Slice(1, 4), Slice(1, 4), Slice(1, 4)}, kChair);
  for (int k = 0; k < 5; ++k) {
    dist[8 + k][8 + k][8] = 0.0f;  // a diagonal line: voxels touch only at edges
    sem[8 + k][8 + k][8] = kChair;
  }
  dist.index_put_({4, Slice(1, 4), Slice(1, 4)}, 0.0f);
  sem.index_put_({4, Slice(1, 4), Slice(1, 4)}, kLamp);
  dist.index_put_({Slice(), Slice(), 14}, 0.0f);
  sem.index_put_({Slice(), Slice(), 14}, kWall);
  torch::Tensor prob = torch::full({D, D, D}, 0.5f);
  prob.index_put_({Slice(1, 4), Slice(1, 4), Slice(1, 4)}, 0.9f);

  const ClusteringResult r = cluster_instances(dist, sem, prob);
  ASSERT_EQ(r.clusters.size(), 3u);
  EXPECT_EQ(r.clusters[0].semantic, kChair);
  EXPECT_EQ(r.clusters[0].voxels, 27);
  EXPECT_NEAR(r.clusters[0].confidence, 0.9, 1e-6);
  EXPECT_EQ(r.clusters[1].semantic, kLamp);
  EXPECT_EQ(r.clusters[1].voxels, 9);
  EXPECT_EQ(r.clusters[2].semantic, kChair);
  EXPECT_EQ(r.clusters[2].voxels, 5);
  EXPECT_NEAR(r.clusters[2].confidence, 0.5, 1e-6);
  EXPECT_EQ(r.instance[2][2][2].item<int32_t>(), 1);
  EXPECT_EQ(r.instance[4][2][2].item<int32_t>(), 2);
  EXPECT_EQ(r.instance[12][12][8].item<int32_t>(), 3);
  EXPECT_EQ(r.instance[0][0][14].item<int32_t>(), 0);  // stuff
  // With face-only connectivity (radius 1) the diagonal line falls apart into 5 clusters.
  const ClusteringResult faces = cluster_instances(dist, sem, prob, ClusteringOptions().radius(1.0));
  EXPECT_EQ(faces.clusters.size(), 7u);
  // Small clusters can be dropped.
  const ClusteringResult big = cluster_instances(dist, sem, {}, ClusteringOptions().min_voxels(10));
  ASSERT_EQ(big.clusters.size(), 1u);
  EXPECT_EQ(big.clusters[0].confidence, 1.0);
  EXPECT_EQ(big.instance.gt(0).sum().item<int64_t>(), 27);
}

// Given classes (the lifted detections' classes): they replace the majority vote, keep an
// instance that has no thing label at all, and leave stuff precedence and other instances alone.
TEST_F(PanopticFusion, GivenClassesReplaceTheMajority) {
  Volumes v;
  const torch::Tensor &dist = v.dist, &sem = v.sem, &ins = v.ins;
  // Instance 1: voted "cabinet" by the semantic head, detected as a sofa; one wall voxel.
  v.object(2, 5, kCabinet, 1);
  v.sem[4][4][4] = kWall;
  // Instance 2: free-space labels only (no thing vote), detected as a lamp.
  v.object(8, 10, kFreeSpace, 2);
  // Instance 3: voted "chair", no class given: the majority as before.
  v.object({12, 14}, {2, 4}, {2, 4}, kChair, 3);
  const FusionResult without = panoptic_fusion(dist, sem, ins, {0, 1, 2, 3});
  EXPECT_EQ(without.instance_classes, (std::map<int32_t, int32_t>{{1, kCabinet}, {3, kChair}}));
  const FusionResult r = panoptic_fusion(dist, sem, ins, {0, 1, 2, 3}, {}, FusionOptions(), {{1, kSofa}, {2, kLamp}});
  EXPECT_EQ(r.instance_classes, (std::map<int32_t, int32_t>{{1, kSofa}, {2, kLamp}, {3, kChair}}));
  EXPECT_EQ((r.instance == 1).sum().item<int64_t>(), 26);  // 27 voxels, the wall one is stuff
  EXPECT_EQ(r.semantic[4][4][4].item<int32_t>(), kWall);
  EXPECT_EQ(r.semantic[3][3][3].item<int32_t>(), kSofa);
  EXPECT_EQ((r.instance == 2).sum().item<int64_t>(), 8);
  EXPECT_EQ(r.semantic[9][9][9].item<int32_t>(), kLamp);
  EXPECT_EQ((r.semantic == kChair).sum().item<int64_t>(), 8);
  // A given class of an instance that is not kept changes nothing.
  const FusionResult dropped = panoptic_fusion(dist, sem, ins, {0, 3}, {}, FusionOptions(), {{1, kSofa}});
  EXPECT_EQ(dropped.instance_classes, (std::map<int32_t, int32_t>{{3, kChair}}));
}
