// SPDX-License-Identifier: MIT
// Marching cubes: the generated case table, a sphere's area and volume, watertightness on closed
// surfaces (also on random fields that exercise every ambiguous case), vertex labels and PLY output.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <map>
#include <random>

#include "core/labels.h"
#include "geometry/marching_cubes.h"
#include "geometry/panoptic_mesh.h"
#include "io/ply.h"

using namespace p3d;
using namespace p3d::geometry;

namespace {

class MarchingCubes : public ::testing::Test {
 protected:
  void SetUp() override { torch::manual_seed(0); }
};

std::vector<float> sphere_field(int64_t n, const Vec3& c, double radius, bool unsigned_shell) {
  std::vector<float> v(static_cast<size_t>(n * n * n));
  for (int64_t x = 0; x < n; ++x)
    for (int64_t y = 0; y < n; ++y)
      for (int64_t z = 0; z < n; ++z) {
        const double d = std::sqrt((x - c[0]) * (x - c[0]) + (y - c[1]) * (y - c[1]) + (z - c[2]) * (z - c[2])) - radius;
        v[static_cast<size_t>((x * n + y) * n + z)] = static_cast<float>(unsigned_shell ? std::abs(d) : d);
      }
  return v;
}

double area(const io::Mesh& m) {
  double a = 0;
  for (const auto& f : m.faces) {
    const auto &p = m.positions[f[0]], &q = m.positions[f[1]], &r = m.positions[f[2]];
    const double u[3] = {q[0] - p[0], q[1] - p[1], q[2] - p[2]}, w[3] = {r[0] - p[0], r[1] - p[1], r[2] - p[2]};
    const double c[3] = {u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0]};
    a += 0.5 * std::sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
  }
  return a;
}

// Signed volume by the divergence theorem: positive when the faces are wound outwards.
double signed_volume(const io::Mesh& m) {
  double v = 0;
  for (const auto& f : m.faces) {
    const auto &p = m.positions[f[0]], &q = m.positions[f[1]], &r = m.positions[f[2]];
    v += (static_cast<double>(p[0]) * (q[1] * r[2] - q[2] * r[1]) - p[1] * (q[0] * r[2] - q[2] * r[0]) +
          p[2] * (q[0] * r[1] - q[1] * r[0])) / 6.0;
  }
  return v;
}

// Every directed edge exactly once and its reverse exactly once: closed, consistently oriented,
// every undirected edge shared by exactly two faces.
void expect_watertight(const io::Mesh& m) {
  std::map<std::pair<int32_t, int32_t>, int> directed;
  for (const auto& f : m.faces)
    for (int k = 0; k < 3; ++k) directed[{f[k], f[(k + 1) % 3]}]++;
  int64_t bad = 0;
  for (const auto& [e, count] : directed) {
    const auto it = directed.find({e.second, e.first});
    if (count != 1 || it == directed.end() || it->second != 1) ++bad;
  }
  EXPECT_EQ(bad, 0) << "of " << directed.size() << " directed edges";
  std::vector<int> used(m.positions.size(), 0);
  for (const auto& f : m.faces)
    for (int32_t i : f) used[static_cast<size_t>(i)] = 1;
  EXPECT_EQ(std::count(used.begin(), used.end(), 0), 0) << "unreferenced vertices";
}

}  // namespace

TEST_F(MarchingCubes, GeneratedTableUsesExactlyTheCrossedEdges) {
  EXPECT_TRUE(marching_cubes_case(0).empty());
  EXPECT_TRUE(marching_cubes_case(255).empty());
  auto sizes = [](int mask) {
    std::vector<size_t> s;
    for (const auto& l : marching_cubes_case(mask)) s.push_back(l.edges.size());
    return s;
  };
  EXPECT_EQ(sizes(1), std::vector<size_t>{3});         // one corner: a triangle
  EXPECT_EQ(sizes(3), std::vector<size_t>{4});         // an edge: a quad
  EXPECT_EQ(sizes(0x0f), std::vector<size_t>{4});      // a face: a quad
  EXPECT_EQ(sizes(0x81), (std::vector<size_t>{3, 3}));  // opposite corners: two triangles
  EXPECT_EQ(sizes(0x09), (std::vector<size_t>{3, 3}));  // face diagonal: separated on the face
  int centres = 0;
  for (int mask = 0; mask < 256; ++mask) {
    std::array<int, 12> uses{};
    for (const auto& l : marching_cubes_case(mask)) {
      centres += l.centre;
      for (int8_t e : l.edges) uses[static_cast<size_t>(e)]++;
    }
    for (int e = 0; e < 12; ++e) {
      const auto c = marching_cubes_edge_corners(e);
      const bool crossed = ((mask >> c[0]) & 1) != ((mask >> c[1]) & 1);
      EXPECT_EQ(uses[e], crossed ? 1 : 0) << "mask " << mask << " edge " << e;
    }
  }
  EXPECT_LT(centres, 256);
}

TEST_F(MarchingCubes, SphereAreaAndVolumeWithinTwoPercentAt64) {
  const int64_t n = 64;
  const double r = 24.0;
  const auto field = sphere_field(n, {31.7, 32.2, 31.4}, r, false);
  const io::Mesh m = marching_cubes(field.data(), {n, n, n}, 0.0f);
  const double pi = std::acos(-1.0);
  EXPECT_NEAR(area(m) / (4 * pi * r * r), 1.0, 0.02);
  EXPECT_NEAR(signed_volume(m) / (4.0 / 3.0 * pi * r * r * r), 1.0, 0.02);
  expect_watertight(m);
  // Every vertex lies on the sphere up to the linear interpolation error.
  for (const auto& p : m.positions) {
    const double d = std::sqrt((p[0] - 31.7) * (p[0] - 31.7) + (p[1] - 32.2) * (p[1] - 32.2) + (p[2] - 31.4) * (p[2] - 31.4));
    ASSERT_NEAR(d, r, 0.05);
  }
}

TEST_F(MarchingCubes, UnsignedShellAtIsoOneIsTwoClosedSurfaces) {
  const int64_t n = 48;
  const double r = 15.0;
  const auto field = sphere_field(n, {23.3, 24.1, 23.6}, r, true);
  const io::Mesh m = marching_cubes(field.data(), {n, n, n}, 1.0f);
  expect_watertight(m);
  const double pi = std::acos(-1.0);
  // Outer sphere r + 1 wound outwards, inner sphere r - 1 wound towards the centre.
  const double expected = 4.0 / 3.0 * pi * (std::pow(r + 1, 3) - std::pow(r - 1, 3));
  EXPECT_NEAR(signed_volume(m) / expected, 1.0, 0.03);
  EXPECT_NEAR(area(m) / (4 * pi * ((r + 1) * (r + 1) + (r - 1) * (r - 1))), 1.0, 0.02);
}

TEST_F(MarchingCubes, RandomFieldsAreWatertight) {
  // Noise exercises every ambiguous face and cube case; the outside border closes the surface.
  std::mt19937 rng(0);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  const int64_t n = 14;
  for (int trial = 0; trial < 5; ++trial) {
    std::vector<float> v(static_cast<size_t>(n * n * n));
    for (int64_t x = 0; x < n; ++x)
      for (int64_t y = 0; y < n; ++y)
        for (int64_t z = 0; z < n; ++z) {
          const bool border = x == 0 || y == 0 || z == 0 || x == n - 1 || y == n - 1 || z == n - 1;
          v[static_cast<size_t>((x * n + y) * n + z)] = border ? 1.0f : u(rng);
        }
    const io::Mesh m = marching_cubes(v.data(), {n, n, n}, 0.0f);
    EXPECT_GT(m.faces.size(), 100u);
    expect_watertight(m);
    EXPECT_GT(signed_volume(m), 0.0);
  }
}

TEST_F(MarchingCubes, PlaneVerticesLieOnThePlane) {
  const int64_t n = 8;
  std::vector<float> v(static_cast<size_t>(n * n * n));
  for (int64_t x = 0; x < n; ++x)
    for (int64_t i = 0; i < n * n; ++i) v[static_cast<size_t>(x * n * n + i)] = static_cast<float>(x) - 3.3f;
  const io::Mesh m = marching_cubes(v.data(), {n, n, n}, 0.0f);
  EXPECT_EQ(m.positions.size(), static_cast<size_t>(n * n));
  EXPECT_EQ(m.faces.size(), static_cast<size_t>(2 * (n - 1) * (n - 1)));
  for (const auto& p : m.positions) EXPECT_NEAR(p[0], 3.3f, 1e-5f);
  EXPECT_NEAR(area(m), (n - 1) * (n - 1), 1e-3);
}

TEST_F(MarchingCubes, NearestLabelledVoxelMatchesBruteForce) {
  const std::array<int64_t, 3> dims{12, 10, 9};
  std::vector<int32_t> labels(static_cast<size_t>(dims[0] * dims[1] * dims[2]), 0);
  std::mt19937 rng(0);
  for (int k = 0; k < 15; ++k) labels[rng() % labels.size()] = 1 + static_cast<int32_t>(rng() % 5);
  std::uniform_real_distribution<double> u(-0.5, 12.0);
  for (int t = 0; t < 300; ++t) {
    const Vec3 p{u(rng), std::fmod(u(rng), 9.4), std::fmod(u(rng), 8.4)};
    double best = 1e30;
    for (int64_t f = 0; f < static_cast<int64_t>(labels.size()); ++f) {
      if (!labels[static_cast<size_t>(f)]) continue;
      const double dx = f / 90 - p[0], dy = (f / 9) % 10 - p[1], dz = f % 9 - p[2];
      best = std::min(best, dx * dx + dy * dy + dz * dz);
    }
    const int64_t got = nearest_labelled_voxel(labels.data(), dims, p, 20);
    ASSERT_GE(got, 0);
    const double dx = got / 90 - p[0], dy = (got / 9) % 10 - p[1], dz = got % 9 - p[2];
    ASSERT_NEAR(dx * dx + dy * dy + dz * dz, best, 1e-9) << t;
  }
  EXPECT_EQ(nearest_labelled_voxel(std::vector<int32_t>(labels.size(), 0).data(), dims, {3, 3, 3}, 5), -1);
}

TEST_F(MarchingCubes, PanopticMeshLabelsAndPlyFiles) {
  FrustumGridOptions go;
  go.intrinsics = Intrinsics::front3d().rescaled(160, 120);
  go.grid_dims = {64, 64, 64};
  go.voxel_size = 0.12;
  const FrustumGrid grid(go);
  const int64_t n = 64;
  // Unsigned distance to a box of surface voxels; left half a chair (instance 4), right half wall.
  std::vector<float> dist(static_cast<size_t>(n * n * n), 3.0f);
  std::vector<int32_t> sem(dist.size(), 0), ins(dist.size(), 0);
  for (int64_t x = 20; x < 30; ++x)
    for (int64_t y = 20; y < 26; ++y)
      for (int64_t z = 20; z < 26; ++z) {
        const size_t f = static_cast<size_t>((x * n + y) * n + z);
        dist[f] = 0.0f;
        sem[f] = x < 25 ? kChair : kWall;
        ins[f] = x < 25 ? 4 : 0;
      }
  const io::Mesh m = extract_panoptic_mesh(dist.data(), sem.data(), ins.data(), grid, {});
  ASSERT_FALSE(m.faces.empty());
  expect_watertight(m);
  for (size_t i = 0; i < m.positions.size(); ++i) {
    const Vec3 g = grid.camera_to_grid({m.positions[i][0], m.positions[i][1], m.positions[i][2]});
    ASSERT_GT(g[0], 18.9);
    ASSERT_LT(g[0], 30.1);
    if (g[0] < 24.4) {
      EXPECT_EQ(m.semantic[i], kChair);
      EXPECT_EQ(m.instance[i], 4);
      EXPECT_EQ(m.colors[i], instance_color(4));
    } else if (g[0] > 24.6) {
      EXPECT_EQ(m.semantic[i], kWall);
      EXPECT_EQ(m.instance[i], 0);
      EXPECT_EQ(m.colors[i], class_color(kWall));
    }
  }
  const std::string prefix = ::testing::TempDir() + "/p3d_mesh_" + std::to_string(::getpid());
  const auto paths = write_panoptic_meshes(prefix, m);
  const io::Mesh by_class = io::read_ply(paths[0]);
  const io::Mesh by_instance = io::read_ply(paths[1]);
  EXPECT_EQ(by_class.faces, m.faces);
  EXPECT_EQ(by_class.semantic, m.semantic);
  EXPECT_EQ(by_instance.instance, m.instance);
  for (size_t i = 0; i < m.positions.size(); ++i) {
    EXPECT_EQ(by_class.colors[i], class_color(m.semantic[i]));
    EXPECT_EQ(by_instance.colors[i], instance_color(m.instance[i]));
  }
  EXPECT_EQ(io::read_ply(paths[2]).colors, m.colors);
  for (const auto& p : paths) std::filesystem::remove(p);
  // World space: a translation moves every vertex.
  io::Mesh w = m;
  transform_mesh(w, {1, 0, 0, 0.5, 0, 1, 0, -1, 0, 0, 1, 2, 0, 0, 0, 1});
  EXPECT_NEAR(w.positions[0][0], m.positions[0][0] + 0.5f, 1e-5);
  EXPECT_NEAR(w.positions[0][2], m.positions[0][2] + 2.0f, 1e-5);
}
