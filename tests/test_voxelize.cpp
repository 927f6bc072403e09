// SPDX-License-Identifier: MIT
// Mesh voxelization for the mesh protocol of the evaluation: exact distances against dense
// sampling, a plane, and a marching-cubes mesh that voxelizes back to its own segments.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <random>

#include "core/labels.h"
#include "eval/panoptic_quality.h"
#include "geometry/panoptic_mesh.h"
#include "geometry/voxelize.h"

using namespace p3d;
using namespace p3d::geometry;

namespace {

class Voxelize : public ::testing::Test {
 protected:
  void SetUp() override {
    torch::manual_seed(0);
    FrustumGridOptions go;
    go.intrinsics = Intrinsics::front3d().rescaled(160, 120);
    go.grid_dims = {40, 40, 40};
    go.voxel_size = 0.2;
    go.depth_max = 4.0;
    grid_ = std::make_unique<FrustumGrid>(go);
  }
  std::array<float, 3> cam(double x, double y, double z) const {
    const Vec3 p = grid_->grid_to_camera({x, y, z});
    return {static_cast<float>(p[0]), static_cast<float>(p[1]), static_cast<float>(p[2])};
  }
  std::unique_ptr<FrustumGrid> grid_;
};

}  // namespace

TEST_F(Voxelize, DistancesOfAPlaneAndLabels) {
  io::Mesh m;
  m.positions = {cam(-5, -5, 10.3), cam(60, -5, 10.3), cam(-5, 60, 10.3)};
  m.semantic = {kFloor, kFloor, kWall};
  m.instance = {0, 0, 0};
  m.faces = {{0, 1, 2}};
  const VoxelizedMesh v = voxelize_mesh(m, *grid_);
  auto at = [&](int64_t x, int64_t y, int64_t z) { return static_cast<size_t>((x * 40 + y) * 40 + z); };
  EXPECT_NEAR(v.distance[at(5, 5, 10)], 0.3, 1e-4);
  EXPECT_NEAR(v.distance[at(5, 5, 11)], 0.7, 1e-4);
  EXPECT_NEAR(v.distance[at(5, 5, 9)], 1.3, 1e-4);
  EXPECT_FLOAT_EQ(v.distance[at(5, 5, 12)], 1.5f);  // beyond the band
  EXPECT_EQ(v.semantic[at(5, 5, 10)], kFloor);      // nearest vertex by barycentric weight
  EXPECT_EQ(v.semantic[at(2, 35, 10)], kWall);
  EXPECT_EQ(v.semantic[at(5, 5, 12)], 0);
}

TEST_F(Voxelize, ExactDistanceAgainstDenseSampling) {
  std::mt19937 rng(0);
  std::uniform_real_distribution<double> u(12.0, 20.0);
  for (int t = 0; t < 5; ++t) {
    io::Mesh m;
    std::array<Vec3, 3> g;
    for (auto& p : g) p = {u(rng), u(rng), u(rng)};
    for (const auto& p : g) m.positions.push_back(cam(p[0], p[1], p[2]));
    m.faces = {{0, 1, 2}};
    const VoxelizedMesh v = voxelize_mesh(m, *grid_, 2.0);
    int checked = 0;
    for (int64_t x = 8; x < 24; ++x)
      for (int64_t y = 8; y < 24; ++y)
        for (int64_t z = 8; z < 24; ++z) {
          double best = 1e30;
          const int n = 120;
          for (int i = 0; i <= n; ++i)
            for (int j = 0; i + j <= n; ++j) {
              const double a = static_cast<double>(i) / n, b = static_cast<double>(j) / n, c = 1 - a - b;
              const double dx = a * g[0][0] + b * g[1][0] + c * g[2][0] - x;
              const double dy = a * g[0][1] + b * g[1][1] + c * g[2][1] - y;
              const double dz = a * g[0][2] + b * g[1][2] + c * g[2][2] - z;
              best = std::min(best, dx * dx + dy * dy + dz * dz);
            }
          best = std::sqrt(best);
          const float got = v.distance[static_cast<size_t>((x * 40 + y) * 40 + z)];
          if (best < 1.9) {
            ASSERT_LE(got, best + 1e-4) << t;
            ASSERT_GE(got, best - 0.06) << t;  // sampling step of the reference
            ++checked;
          } else if (best > 2.1) {
            ASSERT_FLOAT_EQ(got, 2.0f);
          }
        }
    EXPECT_GT(checked, 20);
  }
}

TEST_F(Voxelize, MarchingCubesMeshVoxelizesBackToItsSegments) {
  // A signed distance field (a single-layer surface, as the meshes of mesh-only methods): a sofa
  // (instance 3) above a floor slab, both boxes; labels on the |d| < 1 shell.
  const int64_t n = 40;
  torch::Tensor dist = torch::zeros({n, n, n});
  torch::Tensor sem = torch::zeros({n, n, n}, torch::kInt32);
  torch::Tensor ins = torch::zeros({n, n, n}, torch::kInt32);
  auto box_sdf = [](const Vec3& p, const Vec3& c, const Vec3& h) {
    double outside = 0, inside = -1e9;
    for (int a = 0; a < 3; ++a) {
      const double q = std::abs(p[a] - c[a]) - h[a];
      outside += std::max(q, 0.0) * std::max(q, 0.0);
      inside = std::max(inside, q);
    }
    return std::sqrt(outside) + std::min(inside, 0.0);
  };
  for (int64_t x = 0; x < n; ++x)
    for (int64_t y = 0; y < n; ++y)
      for (int64_t z = 0; z < n; ++z) {
        const Vec3 p{static_cast<double>(x), static_cast<double>(y), static_cast<double>(z)};
        const double sofa = box_sdf(p, {15.2, 11.6, 17.3}, {5.1, 3.2, 5.4});
        const double floor = box_sdf(p, {20.1, 18.4, 20.2}, {16.3, 1.6, 16.2});
        const double d = std::min(sofa, floor);
        dist[x][y][z] = static_cast<float>(d);
        if (std::abs(d) < 1) {
          sem[x][y][z] = sofa < floor ? kSofa : kFloor;
          ins[x][y][z] = sofa < floor ? 3 : 0;
        }
      }
  const io::Mesh mesh = extract_panoptic_mesh(dist.data_ptr<float>(), sem.data_ptr<int32_t>(), ins.data_ptr<int32_t>(),
                                              *grid_, {0.0, 3});
  VoxelizedMesh v = voxelize_mesh(mesh, *grid_);
  eval::PanopticVolume pred{torch::from_blob(v.distance.data(), {n, n, n}, torch::kFloat32),
                            torch::from_blob(v.semantic.data(), {n, n, n}, torch::kInt32),
                            torch::from_blob(v.instance.data(), {n, n, n}, torch::kInt32)};
  const eval::PanopticVolume gt{dist, sem, ins};
  const auto options = eval::PanopticQualityOptions();
  const eval::ImageResult r = eval::evaluate_image(gt, &pred, torch::ones({n, n, n}, torch::kBool), options);
  EXPECT_EQ(r.stats.per_class[kSofa].tp, 1);
  EXPECT_EQ(r.stats.per_class[kFloor].tp, 1);
  EXPECT_EQ(r.stats.per_class[kSofa].fp + r.stats.per_class[kFloor].fp, 0);
  EXPECT_GT(eval::summarize(r.stats, options).prq, 0.9);
}

TEST_F(Voxelize, ThreadSlabsGiveTheSequentialResult) {
  // Random triangles of all sizes (up to the whole grid) with labels: one thread and two give the
  // same distances and labels, ties included.
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> u(-4.0, 44.0);
  io::Mesh m;
  for (int t = 0; t < 60; ++t) {
    const double scale = t % 3 == 0 ? 1.0 : 0.1;
    const Vec3 c{u(rng), u(rng), u(rng)};
    for (int k = 0; k < 3; ++k) {
      m.positions.push_back(cam(c[0] + scale * (u(rng) - 20), c[1] + scale * (u(rng) - 20), c[2] + scale * (u(rng) - 20)));
      m.semantic.push_back(1 + t % 12);
      m.instance.push_back(t);
    }
    m.faces.push_back({3 * t, 3 * t + 1, 3 * t + 2});
  }
  const int threads = at::get_num_threads();
  at::set_num_threads(1);
  const VoxelizedMesh one = voxelize_mesh(m, *grid_, 2.0);
  at::set_num_threads(2);
  const VoxelizedMesh two = voxelize_mesh(m, *grid_, 2.0);
  at::set_num_threads(threads);
  EXPECT_EQ(one.distance, two.distance);
  EXPECT_EQ(one.semantic, two.semantic);
  EXPECT_EQ(one.instance, two.instance);
  EXPECT_GT(std::count_if(one.distance.begin(), one.distance.end(), [](float d) { return d < 1; }), 1000);
}
