// SPDX-License-Identifier: MIT
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include <torch/types.h>

#include "core/error.h"
#include "geometry/camera.h"
#include "geometry/frustum_grid.h"
#include "geometry/volume_blocks.h"

using namespace p3d::geometry;

namespace {
FrustumGrid front3d_grid() {
  FrustumGridOptions o;
  o.intrinsics = Intrinsics::front3d().rescaled(160, 120);
  return FrustumGrid(o);
}
}  // namespace

TEST(Intrinsics, Front3dRescaledTo160x120) {
  const Intrinsics k = Intrinsics::front3d().rescaled(160, 120);
  EXPECT_NEAR(k.fx, 138.56407175, 1e-7);
  EXPECT_NEAR(k.fy, 138.56407175, 1e-7);
  EXPECT_DOUBLE_EQ(k.cx, 79.5);
  EXPECT_DOUBLE_EQ(k.cy, 59.5);
  EXPECT_EQ(k.width, 160);
  EXPECT_EQ(k.height, 120);
}

TEST(Intrinsics, RescaleFormulaForNonUniformSizes) {
  Intrinsics k;
  k.fx = 500;
  k.fy = 400;
  k.cx = 319.5;
  k.cy = 239.5;
  k.width = 640;
  k.height = 480;
  const Intrinsics r = k.rescaled(320, 120);
  EXPECT_DOUBLE_EQ(r.fx, 250.0);
  EXPECT_DOUBLE_EQ(r.fy, 100.0);
  EXPECT_DOUBLE_EQ(r.cx, 319.5 * 319.0 / 639.0);
  EXPECT_DOUBLE_EQ(r.cy, 239.5 * 119.0 / 479.0);
}

TEST(Intrinsics, MatrixRoundTripAndValidation) {
  const Intrinsics k = Intrinsics::front3d();
  const Intrinsics back = Intrinsics::from_matrix(k.to_matrix(), 320, 240, "k");
  EXPECT_EQ(back.fx, k.fx);
  EXPECT_EQ(back.cy, k.cy);
  Mat4 bad = k.to_matrix();
  bad[0] = -1;
  try {
    Intrinsics::from_matrix(bad, 320, 240, "scene_intrinsics_1.npy");
    FAIL() << "expected InputError";
  } catch (const p3d::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("scene_intrinsics_1.npy"), std::string::npos);
  }
  bad = k.to_matrix();
  bad[1] = 0.5;  // skew
  EXPECT_THROW(Intrinsics::from_matrix(bad, 320, 240, "k"), p3d::InputError);
}

// A 35 mm equivalent focal length gives the photo's diagonal the angle of view of a 36x24 mm
// frame: a phone's 26 mm on 4032x3024 pixels (fx 3028.7), and the full frame itself, whose
// width then sees what 36 mm of film see (both angles computed independently of the formula).
TEST(Intrinsics, From35mmEquivalentKeepsTheDiagonalAngleOfView) {
  const Intrinsics k = Intrinsics::from_35mm_equivalent(26, 4032, 3024);
  const double film_diagonal_angle = 2 * std::atan(std::sqrt(18.0 * 18.0 + 12.0 * 12.0) / 26);
  const double photo_diagonal_angle = 2 * std::atan(std::sqrt(2016.0 * 2016.0 + 1512.0 * 1512.0) / k.fx);
  EXPECT_NEAR(photo_diagonal_angle, film_diagonal_angle, 1e-12);
  EXPECT_NEAR(k.fx, 3028.67, 0.01);
  EXPECT_EQ(k.fy, k.fx);
  EXPECT_EQ(k.cx, 2015.5);
  EXPECT_EQ(k.cy, 1511.5);
  EXPECT_EQ(k.width, 4032);
  EXPECT_EQ(k.height, 3024);
  const Intrinsics full = Intrinsics::from_35mm_equivalent(50, 3600, 2400);  // 0.01 mm pixels
  EXPECT_NEAR(2 * std::atan(1800 / full.fx), 2 * std::atan(18.0 / 50), 1e-12);
  EXPECT_THROW(Intrinsics::from_35mm_equivalent(0, 640, 480), p3d::InputError);
  EXPECT_THROW(Intrinsics::from_35mm_equivalent(26, 0, 480), p3d::InputError);
}

TEST(Intrinsics, ProjectInvertsUnproject) {
  const Intrinsics k = Intrinsics::front3d();
  const Vec3 p = k.unproject(12.0, 200.0, 3.25);
  const auto uv = k.project(p);
  EXPECT_NEAR(uv[0], 12.0, 1e-12);
  EXPECT_NEAR(uv[1], 200.0, 1e-12);
  EXPECT_DOUBLE_EQ(p[2], 3.25);
}

TEST(FrustumGrid, PinsTheFront3dNumbersOfDesign) {
  const FrustumGrid g = front3d_grid();
  EXPECT_NEAR(g.min_corner()[0], -114.748, 1e-3);
  EXPECT_NEAR(g.min_corner()[1], -85.881, 1e-3);
  EXPECT_NEAR(g.min_corner()[2], 13.333, 1e-3);
  EXPECT_EQ(g.frustum_dims(), (Index3{231, 174, 187}));
  EXPECT_EQ(g.pad(), (Index3{12, 41, 34}));
}

TEST(FrustumGrid, VoxelIndexIsRoundPlusPadPlusOffset) {
  const FrustumGrid g = front3d_grid();
  const Vec3 p{0.1, -0.2, 2.0};
  const Index3 v = g.voxel_of(p);
  for (int a = 0; a < 3; ++a) {
    const int64_t expected = static_cast<int64_t>(std::round(p[a] / 0.03 - g.min_corner()[a])) + g.pad()[a] +
                             g.options().index_offset[a];
    EXPECT_EQ(v[a], expected) << "axis " << a;
  }
  EXPECT_EQ(g.options().index_offset, (std::array<int64_t, 3>{0, 1, 1}));
}

TEST(FrustumGrid, CameraGridCameraRoundTrip) {
  const FrustumGrid g = front3d_grid();
  std::mt19937 rng(0);
  std::uniform_real_distribution<double> u(-3, 3), z(0.4, 6);
  for (int i = 0; i < 1000; ++i) {
    const Vec3 p{u(rng), u(rng), z(rng)};
    const Vec3 back = g.grid_to_camera(g.camera_to_grid(p));
    for (int a = 0; a < 3; ++a) EXPECT_NEAR(back[a], p[a], 1e-12);
  }
  // A voxel centre maps back to the same voxel.
  for (int i = 0; i < 1000; ++i) {
    const Index3 v{static_cast<int64_t>(rng() % 256), static_cast<int64_t>(rng() % 256),
                   static_cast<int64_t>(rng() % 256)};
    const Vec3 c = g.grid_to_camera({static_cast<double>(v[0]), static_cast<double>(v[1]), static_cast<double>(v[2])});
    EXPECT_EQ(g.voxel_of(c), v);
  }
}

TEST(FrustumGrid, FrustumCornersLieInsideTheGrid) {
  const FrustumGrid g = front3d_grid();
  const Intrinsics& k = g.options().intrinsics;
  for (double d : {0.4, 6.0})
    for (double u : {0.0, 160.0})
      for (double v : {0.0, 120.0}) {
        const Index3 vox = g.voxel_of(k.unproject(u, v, d));
        EXPECT_TRUE(g.in_bounds(vox)) << u << "," << v << "," << d;
      }
}

TEST(FrustumGrid, MaskContainsTheFrustumAndNothingBehindTheCamera) {
  const FrustumGrid g = front3d_grid();
  const std::vector<uint8_t> mask = g.compute_frustum_mask();
  ASSERT_EQ(mask.size(), 256u * 256u * 256u);
  const Intrinsics& k = g.options().intrinsics;
  auto at = [&](const Vec3& p) { return mask[static_cast<size_t>(g.flat_index(g.voxel_of(p)))]; };
  EXPECT_EQ(at(k.unproject(80, 60, 3.0)), 1);
  EXPECT_EQ(at(k.unproject(5, 5, 1.0)), 1);
  EXPECT_EQ(at(k.unproject(80, 60, 0.2)), 0);   // before depth_min
  EXPECT_EQ(at(k.unproject(-20, 60, 3.0)), 0);  // left of the image
  EXPECT_EQ(at(k.unproject(80, 150, 3.0)), 0);  // below the image
  int64_t count = 0;
  for (uint8_t m : mask) count += m;
  // The frustum volume in voxels: a truncated pyramid (1/3 h (A1 + A2 + sqrt(A1 A2))).
  const double w6 = 160 / k.fx * 6.0 / 0.03, h6 = 120 / k.fy * 6.0 / 0.03;
  const double w0 = w6 * 0.4 / 6.0, h0 = h6 * 0.4 / 6.0;
  const double a0 = w0 * h0, a6 = w6 * h6;
  const double volume = (5.6 / 0.03) / 3.0 * (a0 + a6 + std::sqrt(a0 * a6));
  EXPECT_NEAR(static_cast<double>(count), volume, 0.01 * volume);
}

// The tabulated mask equals the definition voxel by voxel: grid_to_camera of the voxel centre,
// depth within [depth_min, depth_max], Intrinsics::project inside [0, W] x [0, H]. Also for an
// off-centre camera (Matterport-like) and a coarser grid, where the frustum reaches other faces.
TEST(FrustumGrid, MaskEqualsThePerVoxelProjectionEverywhere) {
  FrustumGridOptions offcentre;
  offcentre.intrinsics = Intrinsics{101.3, 97.9, 64.2, 55.7, 160, 120};
  offcentre.grid_dims = {128, 112, 96};
  offcentre.voxel_size = 0.08;
  for (const FrustumGrid& g : {front3d_grid(), FrustumGrid(offcentre), front3d_grid().downsampled(2)}) {
    const std::vector<uint8_t> mask = g.compute_frustum_mask();
    const auto& d = g.grid_dims();
    ASSERT_EQ(mask.size(), static_cast<size_t>(d[0] * d[1] * d[2]));
    const Intrinsics& k = g.options().intrinsics;
    int64_t inside = 0, mismatches = 0;
    for (int64_t x = 0; x < d[0]; ++x)
      for (int64_t y = 0; y < d[1]; ++y)
        for (int64_t z = 0; z < d[2]; ++z) {
          const Vec3 p = g.grid_to_camera({static_cast<double>(x), static_cast<double>(y), static_cast<double>(z)});
          bool in = !(p[2] < g.options().depth_min || p[2] > g.options().depth_max);
          if (in) {
            const auto uv = k.project(p);
            in = !(uv[0] < 0 || uv[0] > k.width || uv[1] < 0 || uv[1] > k.height);
          }
          inside += in;
          mismatches += mask[static_cast<size_t>(g.flat_index({x, y, z}))] != static_cast<uint8_t>(in);
        }
    EXPECT_GT(inside, 0);
    EXPECT_LT(inside, d[0] * d[1] * d[2]);
    EXPECT_EQ(mismatches, 0) << d[0] << "x" << d[1] << "x" << d[2];
    // Block-wise: the mask of the coarser grid equals any-in-block of the full one.
    const torch::Tensor full =
        torch::from_blob(const_cast<uint8_t*>(mask.data()), {d[0], d[1], d[2]}, torch::kUInt8).to(torch::kBool);
    for (const int64_t b : {2, 4}) {
      std::vector<uint8_t> coarse = g.compute_frustum_mask(b);
      const torch::Tensor got = torch::from_blob(coarse.data(), {d[0] / b, d[1] / b, d[2] / b}, torch::kUInt8).to(torch::kBool);
      const torch::Tensor want = any_in_blocks(full, b);
      EXPECT_TRUE(torch::equal(got, want)) << "block " << b << ": " << got.sum().item<int64_t>() << " vs "
                                           << want.sum().item<int64_t>();
      EXPECT_GT(want.sum().item<int64_t>(), 0);
    }
  }
  EXPECT_THROW(front3d_grid().compute_frustum_mask(3), p3d::InputError);  // 256 is not a multiple of 3
}

TEST(FrustumGrid, DownsampledVoxelIsTheBlockOfFineVoxels) {
  const FrustumGrid fine = front3d_grid();
  const FrustumGrid coarse = fine.downsampled(2);
  EXPECT_EQ(coarse.grid_dims(), (std::array<int64_t, 3>{128, 128, 128}));
  EXPECT_DOUBLE_EQ(coarse.voxel_size(), 0.06);
  for (const Index3 j : {Index3{0, 0, 0}, Index3{60, 70, 80}, Index3{127, 5, 90}}) {
    const Vec3 centre = coarse.grid_to_camera({double(j[0]), double(j[1]), double(j[2])});
    const Vec3 a = fine.grid_to_camera({2.0 * j[0], 2.0 * j[1], 2.0 * j[2]});
    const Vec3 b = fine.grid_to_camera({2.0 * j[0] + 1, 2.0 * j[1] + 1, 2.0 * j[2] + 1});
    for (int ax = 0; ax < 3; ++ax) EXPECT_NEAR(centre[ax], 0.5 * (a[ax] + b[ax]), 1e-12);
    // Every fine voxel of the block lies in coarse voxel j.
    for (int dx = 0; dx < 2; ++dx) {
      const Vec3 p = fine.grid_to_camera({2.0 * j[0] + dx, 2.0 * j[1] + 1 - dx, 2.0 * j[2] + dx});
      EXPECT_EQ(coarse.voxel_of(p), j);
    }
  }
}

TEST(FrustumGrid, RejectsAGridTooSmallForTheFrustum) {
  FrustumGridOptions o;
  o.intrinsics = Intrinsics::front3d().rescaled(160, 120);
  o.grid_dims = {128, 256, 256};
  try {
    FrustumGrid g(o);
    FAIL();
  } catch (const p3d::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("231"), std::string::npos) << e.what();
  }
}

TEST(Backprojection, PlaneAtConstantDepthLandsOnOneVoxelLayer) {
  const FrustumGrid g = front3d_grid();
  std::vector<float> depth(160 * 120, 2.0f);
  depth[5] = 0.0f;                                       // invalid
  depth[6] = std::numeric_limits<float>::quiet_NaN();    // invalid
  const auto pixels = backproject_depth(g, depth.data(), 160, 120);
  ASSERT_EQ(pixels.size(), 160u * 120u - 2u);
  const int64_t z = static_cast<int64_t>(std::round(2.0 / 0.03 - g.min_corner()[2])) + 34 + 1;
  for (const auto& px : pixels) {
    EXPECT_EQ(px.voxel[2], z);
    EXPECT_TRUE(g.in_bounds(px.voxel));
    EXPECT_DOUBLE_EQ(px.camera[2], 2.0);
  }
  // Pixel (0, 0) with integer indices: x = (0 - cx) * d / fx.
  EXPECT_EQ(pixels[0].u, 0);
  EXPECT_NEAR(pixels[0].camera[0], -79.5 * 2.0 / g.options().intrinsics.fx, 1e-12);
  EXPECT_THROW(backproject_depth(g, depth.data(), 320, 60), p3d::InputError);
}
