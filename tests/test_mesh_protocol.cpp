// SPDX-License-Identifier: MIT
// The mesh protocol of the evaluation on a hand-made scene (a sofa box over a floor rectangle):
// its labelled mesh, written as PLY and voxelized, scores exactly as the exact voxel volume of the
// same scene at 3 cm and at 6 cm; shifting the sofa by one voxel gives the hand-computed IoU; volume
// files at 3 or 6 cm; bad PLY files give an error naming the file.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>

#include "core/labels.h"
#include "eval/panoptic_quality.h"
#include "eval/prediction.h"
#include "eval/resolution.h"
#include "geometry/frustum_grid.h"
#include "geometry/voxelize.h"
#include "io/ply.h"
#include "test_util.h"

namespace fs = std::filesystem;
using namespace p3d;
using namespace p3d::eval;
using geometry::Vec3;

namespace {

constexpr int64_t kN = 40;
constexpr int32_t kSofaId = 5;

// The solid sofa box [lo, hi] and the floor rectangle (y = kFloorY, x and z in [kFloorLo,
// kFloorHi]), in grid coordinates. No face lies on a voxel centre and no voxel is within 1e-3 of
// distance 1, so the |d| < 1 surface does not hinge on rounding.
const Vec3 kSofaLo{10.3, 12.3, 14.3}, kSofaHi{19.6, 21.6, 23.6};
constexpr double kFloorY = 30.4, kFloorLo = 1.5, kFloorHi = 38.5;

double box_distance(const Vec3& p, const Vec3& lo, const Vec3& hi) {
  double outside = 0, inside = -1e30;
  for (int a = 0; a < 3; ++a) {
    const double q = std::max(lo[a] - p[a], p[a] - hi[a]);
    outside += std::max(q, 0.0) * std::max(q, 0.0);
    inside = std::max(inside, q);
  }
  return inside > 0 ? std::sqrt(outside) : -inside;  // unsigned distance to the box surface
}

double floor_distance(const Vec3& p) {
  const double dx = std::max({kFloorLo - p[0], 0.0, p[0] - kFloorHi});
  const double dz = std::max({kFloorLo - p[2], 0.0, p[2] - kFloorHi});
  const double dy = p[1] - kFloorY;
  return std::sqrt(dx * dx + dy * dy + dz * dz);
}

class MeshProtocol : public ::testing::Test {
 protected:
  void SetUp() override {
    torch::manual_seed(0);
    geometry::FrustumGridOptions go;
    go.intrinsics = geometry::Intrinsics::front3d().rescaled(160, 120);
    go.grid_dims = {kN, kN, kN};
    go.voxel_size = 0.03;
    go.depth_max = 1.0;  // a frustum that fits 40^3 voxels at 3 cm
    grid_ = std::make_unique<geometry::FrustumGrid>(go);
    dir_ = ::testing::TempDir() + "/p3d_mesh_protocol_" + std::to_string(::getpid());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  // The exact unsigned distance field of the scene with labels on its |d| < 1 voxels, as the
  // ground truth stores them; the sofa moved by `shift` voxels along x.
  PanopticVolume voxel_scene(double shift = 0) const {
    PanopticVolume v{torch::zeros({kN, kN, kN}), torch::zeros({kN, kN, kN}, torch::kInt32),
                     torch::zeros({kN, kN, kN}, torch::kInt32)};
    float* d = v.distance.data_ptr<float>();
    int32_t* s = v.semantic.data_ptr<int32_t>();
    int32_t* i = v.instance.data_ptr<int32_t>();
    const Vec3 lo{kSofaLo[0] + shift, kSofaLo[1], kSofaLo[2]}, hi{kSofaHi[0] + shift, kSofaHi[1], kSofaHi[2]};
    for (int64_t x = 0; x < kN; ++x)
      for (int64_t y = 0; y < kN; ++y)
        for (int64_t z = 0; z < kN; ++z) {
          const Vec3 p{static_cast<double>(x), static_cast<double>(y), static_cast<double>(z)};
          const double sofa = box_distance(p, lo, hi), floor = floor_distance(p);
          const size_t f = static_cast<size_t>((x * kN + y) * kN + z);
          d[f] = static_cast<float>(std::min(sofa, floor));
          if (d[f] < 1) {
            s[f] = sofa < floor ? kSofa : kFloor;
            i[f] = sofa < floor ? kSofaId : 0;
          }
        }
    return v;
  }

  // The same scene as a labelled triangle mesh in camera space (metres): 12 sofa triangles and 2
  // floor triangles, written as a binary PLY.
  std::string mesh_scene(const std::string& name, double shift = 0) const {
    io::Mesh m;
    auto vertex = [&](double x, double y, double z, int32_t sem, int32_t ins) {
      const Vec3 c = grid_->grid_to_camera({x, y, z});
      m.positions.push_back({static_cast<float>(c[0]), static_cast<float>(c[1]), static_cast<float>(c[2])});
      m.semantic.push_back(sem);
      m.instance.push_back(ins);
      return static_cast<int32_t>(m.positions.size() - 1);
    };
    int32_t corner[8];
    for (int k = 0; k < 8; ++k)
      corner[k] = vertex((k & 1 ? kSofaHi[0] : kSofaLo[0]) + shift, k & 2 ? kSofaHi[1] : kSofaLo[1],
                         k & 4 ? kSofaHi[2] : kSofaLo[2], kSofa, kSofaId);
    // Two triangles per face: the corners with bit `axis` equal to `side`.
    for (int axis = 0; axis < 3; ++axis)
      for (int side = 0; side < 2; ++side) {
        int32_t q[4];
        int n = 0;
        for (int k = 0; k < 8; ++k)
          if (((k >> axis) & 1) == side) q[n++] = corner[k];
        m.faces.push_back({q[0], q[1], q[3]});
        m.faces.push_back({q[0], q[3], q[2]});
      }
    const int32_t f0 = vertex(kFloorLo, kFloorY, kFloorLo, kFloor, 0), f1 = vertex(kFloorHi, kFloorY, kFloorLo, kFloor, 0),
                  f2 = vertex(kFloorLo, kFloorY, kFloorHi, kFloor, 0), f3 = vertex(kFloorHi, kFloorY, kFloorHi, kFloor, 0);
    m.faces.push_back({f0, f1, f3});
    m.faces.push_back({f0, f3, f2});
    const std::string path = dir_ + "/" + name + ".ply";
    io::write_ply(path, m);
    return path;
  }

  std::unique_ptr<geometry::FrustumGrid> grid_;
  std::string dir_;
};

torch::Tensor surface(const PanopticVolume& v) { return v.distance.abs() < 1; }

void expect_same_segments(const std::vector<Segment>& a, const std::vector<Segment>& b) {
  ASSERT_EQ(a.size(), b.size());
  for (size_t k = 0; k < a.size(); ++k) {
    EXPECT_EQ(a[k].semantic, b[k].semantic) << k;
    EXPECT_EQ(a[k].id, b[k].id) << k;
    EXPECT_EQ(a[k].voxels, b[k].voxels) << k;
  }
}

}  // namespace

TEST_F(MeshProtocol, BoxMeshScoresAsItsVoxelVolumeAtThreeCentimetres) {
  const PanopticVolume gt = voxel_scene();
  const PanopticVolume mesh = read_mesh_prediction(mesh_scene("box"), *grid_, 1);
  const torch::Tensor mask = torch::ones({kN, kN, kN}, torch::kBool);
  const auto options = PanopticQualityOptions::for_dataset("front3d");
  // Hand count: the sofa's surface is the 11^3 box [10, 20] x [12, 22] x [14, 24] without its 7^3
  // interior; the floor's the 39 x 39 voxels (x, z in [1, 39]) of rows y = 30 and 31.
  EXPECT_EQ(surface(gt).sum().item<int64_t>(), (1331 - 343) + 2 * 39 * 39);
  EXPECT_TRUE(torch::equal(surface(mesh), surface(gt)));
  const std::vector<Segment> gt_segments = extract_segments(gt, mask, options);
  ASSERT_EQ(gt_segments.size(), 2u);
  expect_same_segments(extract_segments(mesh, mask, options), gt_segments);

  const ImageResult voxel_result = evaluate_image(gt, &gt, mask, options);
  const ImageResult mesh_result = evaluate_image(gt, &mesh, mask, options);
  EXPECT_DOUBLE_EQ(summarize(voxel_result.stats, options).prq, 1.0);
  EXPECT_DOUBLE_EQ(summarize(mesh_result.stats, options).prq, 1.0);
  EXPECT_EQ(mesh_result.stats.per_class[kSofa].tp, 1);
  EXPECT_EQ(mesh_result.stats.per_class[kFloor].tp, 1);
}

TEST_F(MeshProtocol, BoxMeshScoresAsItsVoxelVolumeAtSixCentimetres) {
  // The ground truth is brought to 6 cm by 2x2x2 blocks and the mesh, voxelized on the 3 cm grid,
  // by the same blocks: the same segments, PRQ 1.
  const PanopticVolume gt = downsample_volume(voxel_scene(), 2);
  const PanopticVolume mesh = read_mesh_prediction(mesh_scene("box"), *grid_, 2);
  ASSERT_EQ(mesh.distance.sizes(), (std::vector<int64_t>{kN / 2, kN / 2, kN / 2}));
  const torch::Tensor mask = downsample_mask(torch::ones({kN, kN, kN}, torch::kBool), 2);
  const auto options = PanopticQualityOptions::for_dataset("front3d");
  const torch::Tensor labelled = gt.semantic > 0;
  EXPECT_TRUE(torch::equal(mesh.semantic > 0, labelled));
  EXPECT_TRUE(torch::equal(mesh.semantic.masked_select(labelled), gt.semantic.masked_select(labelled)));
  expect_same_segments(extract_segments(mesh, mask, options), extract_segments(gt, mask, options));
  EXPECT_DOUBLE_EQ(summarize(evaluate_image(gt, &mesh, mask, options).stats, options).prq, 1.0);

  // Voxelized directly on the 6 cm grid instead, the same mesh no longer gives the ground truth's
  // segments: the two sides would not follow one rule.
  const geometry::FrustumGrid coarse = grid_->downsampled(2);
  geometry::VoxelizedMesh v = geometry::voxelize_mesh(io::read_ply(dir_ + "/box.ply"), coarse);
  const PanopticVolume direct{torch::from_blob(v.distance.data(), {kN / 2, kN / 2, kN / 2}, torch::kFloat32),
                              torch::from_blob(v.semantic.data(), {kN / 2, kN / 2, kN / 2}, torch::kInt32),
                              torch::from_blob(v.instance.data(), {kN / 2, kN / 2, kN / 2}, torch::kInt32)};
  const double prq_direct = summarize(evaluate_image(gt, &direct, mask, options).stats, options).prq;
  std::printf("box mesh voxelized directly at 6 cm: PRQ %.4f\n", prq_direct);
  EXPECT_LT(prq_direct, 0.9);
}

TEST_F(MeshProtocol, ShiftedSofaGivesTheHandComputedIoU) {
  // The sofa moved by one voxel (3 cm) along x. Its surface S (hand count above) dilated by one
  // voxel is the 13^3 box [9, 21] x [11, 23] x [13, 25] without the 5^3 box [13, 17] x [15, 19] x
  // [17, 21]: 2072 voxels. Moved by one: the outer boxes share 12 x 13 x 13 = 2028 voxels, of
  // which the union of the holes (x in [13, 18]: 6 x 5 x 5 = 150) is in neither segment:
  // IoU = 1878 / (2 * 2072 - 1878) = 939 / 1133.
  const PanopticVolume gt = voxel_scene();
  const PanopticVolume mesh = read_mesh_prediction(mesh_scene("shifted", 1.0), *grid_, 1);
  const torch::Tensor mask = torch::ones({kN, kN, kN}, torch::kBool);
  const auto options = PanopticQualityOptions::for_dataset("front3d");
  const std::vector<Segment> gt_segments = extract_segments(gt, mask, options);
  ASSERT_EQ(gt_segments.size(), 2u);
  EXPECT_EQ(gt_segments[0].voxels.size(), 2072u);
  const ImageResult r = evaluate_image(gt, &mesh, mask, options);
  ASSERT_EQ(r.matches.size(), 2u);
  const double iou = 939.0 / 1133.0;
  EXPECT_EQ(r.stats.per_class[kSofa].tp, 1);
  EXPECT_NEAR(r.stats.per_class[kSofa].iou_sum, iou, 1e-12);
  EXPECT_NEAR(r.stats.per_class[kFloor].iou_sum, 1.0, 1e-12);
  EXPECT_NEAR(summarize(r.stats, options).prq, (iou + 1.0) / 2, 1e-12);
  // The voxel volume of the shifted scene gives the same.
  const PanopticVolume voxels = voxel_scene(1.0);
  EXPECT_NEAR(summarize(evaluate_image(gt, &voxels, mask, options).stats, options).prq, (iou + 1.0) / 2, 1e-12);
}

TEST_F(MeshProtocol, VolumeFilesAtEitherResolution) {
  // At 6 cm a volume file of the data grid (3 cm) goes through the ground truth's blocks; one of
  // the evaluation grid is taken as it is.
  const PanopticVolume fine = voxel_scene(), coarse = downsample_volume(fine, 2);
  write_prediction(dir_ + "/fine.npz", fine);
  write_prediction(dir_ + "/coarse.npz", coarse);
  for (const char* name : {"fine", "coarse"}) {
    const PanopticVolume v = read_prediction_for_evaluation(dir_ + "/" + name + ".npz", PredictionFormat::kNpz, *grid_, 2);
    EXPECT_TRUE(torch::equal(v.distance, coarse.distance)) << name;
    EXPECT_TRUE(torch::equal(v.semantic, coarse.semantic)) << name;
    EXPECT_TRUE(torch::equal(v.instance, coarse.instance)) << name;
  }
  // At 3 cm only the data grid's shape is accepted.
  const std::string msg = test::input_error_of(
      [&] { read_prediction_for_evaluation(dir_ + "/coarse.npz", PredictionFormat::kNpz, *grid_, 1); });
  EXPECT_NE(msg.find("coarse.npz: key 'distance': expected shape (40, 40, 40), got (20, 20, 20)"), std::string::npos)
      << msg;
}

TEST_F(MeshProtocol, BadPlyNamesTheFile) {
  const std::string corrupt = dir_ + "/corrupt.ply";
  std::ofstream(corrupt) << "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n0\n";
  std::string msg = test::input_error_of([&] { read_mesh_prediction(corrupt, *grid_, 1); });
  EXPECT_EQ(msg.rfind(corrupt, 0), 0u) << msg;
  EXPECT_EQ(msg.find('\n'), std::string::npos) << msg;

  const std::string missing = dir_ + "/missing.ply";
  msg = test::input_error_of([&] { read_mesh_prediction(missing, *grid_, 1); });
  EXPECT_NE(msg.find(missing), std::string::npos) << msg;

  io::Mesh unlabelled;
  unlabelled.positions = {{0, 0, 1}, {0.1f, 0, 1}, {0, 0.1f, 1}};
  unlabelled.faces = {{0, 1, 2}};
  const std::string plain = dir_ + "/plain.ply";
  io::write_ply(plain, unlabelled);
  msg = test::input_error_of([&] { read_mesh_prediction(plain, *grid_, 2); });
  EXPECT_EQ(msg.rfind(plain, 0), 0u) << msg;
  EXPECT_NE(msg.find("'semantic'"), std::string::npos) << msg;
}
