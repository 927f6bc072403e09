// SPDX-License-Identifier: MIT
// The Matterport variant of the preprocessed format on box-room samples the project writes with
// the facts of a real Matterport3D sample: 3-channel uint32 segmaps, int16 weighting, signed
// distances with a bool mask (true outside the frustum), per-image float64 intrinsics, 16-bit
// depth PNGs at 4000 units per metre, JPEG colour, and volumes stored without the 3D-Front flips.
// Voxel indices and distances below are computed by hand from the grid rule
// (geometry/frustum_grid.h) for the intrinsics of that real sample.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <set>

#include "core/labels.h"
#include "data/dataset.h"
#include "data/inspect.h"
#include "eval/prediction.h"
#include "io/image.h"
#include "io/npy.h"
#include "io/npz.h"
#include "reconstruct/evaluate_dataset.h"
#include "synth/box_scene.h"
#include "test_models.h"
#include "test_util.h"

using namespace p3d;
using namespace p3d::data;
namespace fs = std::filesystem;

namespace {

constexpr int64_t D = 256;
const std::string kUuid = "5f2ab9c04d1e4c7a8e6b3d2f1a0c9b87";
const std::string kImage = kUuid + "_1_4";

int64_t flat(int64_t x, int64_t y, int64_t z) { return (x * D + y) * D + z; }

// A 3 x 2.4 x 4 m room (world y up) with one cabinet (stored instance 7) in front of a camera at
// (1, 0.75, 0.5) looking along +z without pitch. Camera space (x right, y down, z forward):
// x = 1 - world x, y = 0.75 - world y, z = world z - 0.5, so the far wall is the plane z = 3.5,
// the right wall (world x = 0) x = +1, the left wall x = -2, the floor y = +0.75, the ceiling
// y = -1.65, and the cabinet's front face z = 2.0 spans x in [-0.3, 0.3], y in [-0.45, 0.75].
synth::BoxScene wall_scene() {
  synth::BoxScene s;
  s.room_size = {3.0, 2.4, 4.0};
  s.light = {1.5, 2.2, 1.0};
  synth::LabelledBox cabinet;
  cabinet.lo = {0.7, 0.0, 2.5};
  cabinet.hi = {1.3, 1.2, 2.9};
  cabinet.semantic = kCabinet;
  cabinet.instance = 7;
  s.boxes.push_back(cabinet);
  return s;
}

DatasetOptions matterport_options() {
  DatasetOptions o;  // the paper's grid: 256^3 at 3 cm, 0.4-6 m, index offset (0, 1, 1)
  o.kind = DatasetKind::kMatterport;
  return o;
}

// Reads an npz key, or fails the test.
io::NdArray npz(const std::string& path, const std::string& key) { return io::read_npz_array(path, key); }

// Rewrites a sample's 3D volumes with the 3D-Front flips (what the reader undid before it knew
// Matterport's orientation), to see the checks catch a wrong convention.
void flip_stored_volumes(const SamplePaths& p) {
  auto flip = [](io::NdArray a) {
    const size_t item = io::dtype_size(a.dtype);
    const int64_t channels = a.dim() == 4 ? a.shape[0] : 1;
    std::vector<uint8_t> out(a.data.size());
    for (int64_t c = 0; c < channels; ++c)
      for (int64_t x = 0; x < D; ++x)
        for (int64_t y = 0; y < D; ++y) {
          const size_t src = static_cast<size_t>(c * D * D * D + flat(D - 1 - x, D - 1 - y, 0)) * item;
          const size_t dst = static_cast<size_t>(c * D * D * D + flat(x, y, 0)) * item;
          std::memcpy(out.data() + dst, a.data.data() + src, static_cast<size_t>(D) * item);
        }
    a.data = std::move(out);
    return a;
  };
  io::write_npz(p.geometry, {{"data", flip(npz(p.geometry, "data"))}, {"mask", flip(npz(p.geometry, "mask"))}}, true);
  io::write_npz(p.segmentation, {{"data", flip(npz(p.segmentation, "data"))}}, true);
  io::write_npz(p.weighting, {{"data", flip(npz(p.weighting, "data"))}}, true);
}

// One hand-made view of wall_scene(), written once for the suite (a 256^3 sample takes seconds).
class MatterportFixture : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    root_ = new std::string(::testing::TempDir() + "/p3d_matterport_" + std::to_string(::getpid()));
    fs::remove_all(*root_);
    synth::write_box_view(*root_, "scene1", kImage, wall_scene(),
                          synth::box_sample_intrinsics(DatasetKind::kMatterport),
                          synth::look_transform({1.0, 0.75, 0.5}, 0.0, 0.0), DatasetKind::kMatterport);
  }
  static void TearDownTestSuite() {
    fs::remove_all(*root_);
    delete root_;
    root_ = nullptr;
  }
  void SetUp() override { torch::manual_seed(0); }

  static Sample load(uint32_t fields = kAll) {
    DatasetOptions o = matterport_options();
    o.fields = fields;
    return Dataset(*root_, std::vector<std::string>{"scene1/" + kImage}, o).load(0);
  }
  static SamplePaths paths() { return sample_paths(DatasetKind::kMatterport, *root_, "scene1", kImage); }

  static std::string* root_;
};
std::string* MatterportFixture::root_ = nullptr;

}  // namespace

TEST_F(MatterportFixture, FilesHaveTheNamesDtypesAndShapesOfTheRealData) {
  const std::string dir = *root_ + "/scene1/" + kUuid;
  const SamplePaths p = paths();
  EXPECT_EQ(p.color, dir + "_i1_4.jpg");
  EXPECT_EQ(p.depth, dir + "_d1_4.png");
  EXPECT_EQ(p.segmap, dir + "_segmap1_4.mapped.npz");
  EXPECT_EQ(p.segmentation, dir + "_segmentation1_4.mapped.npz");
  EXPECT_EQ(p.geometry, dir + "_geometry1_4.npz");
  EXPECT_EQ(p.weighting, dir + "_weighting1_4.npz");
  EXPECT_EQ(p.intrinsics, dir + "_intrinsics_1.npy");
  for (const std::string& f : {p.color, p.depth, p.segmap, p.segmentation, p.geometry, p.weighting, p.intrinsics})
    EXPECT_TRUE(fs::exists(f)) << f;
  EXPECT_FALSE(fs::exists(*root_ + "/frustum_mask.npz"));  // Matterport: the per-image mask

  std::ifstream jpeg(p.color, std::ios::binary);
  EXPECT_EQ(jpeg.get(), 0xff);
  EXPECT_EQ(jpeg.get(), 0xd8);  // a JPEG stream
  const io::Image16 depth = io::read_png_u16(p.depth);
  EXPECT_EQ(depth.width, 320);
  EXPECT_EQ(depth.height, 240);
  EXPECT_EQ(depth.at(125, 160), 8000);  // the cabinet at 2 m, 4000 units per metre
  EXPECT_EQ(depth.at(40, 80), 14000);   // the far wall at 3.5 m

  const io::NdArray seg = npz(p.segmap, "data");
  EXPECT_EQ(seg.dtype, io::DType::kUInt32);
  EXPECT_EQ(seg.shape, (std::vector<int64_t>{240, 320, 3}));
  std::set<uint32_t> third;
  for (int64_t i = 0; i < 240 * 320; ++i) third.insert(seg.ptr<uint32_t>()[i * 3 + 2]);
  EXPECT_EQ(third, (std::set<uint32_t>{3, 16}));  // stuff, things: a map the reader must ignore

  const io::NdArray geometry = npz(p.geometry, "data");
  EXPECT_EQ(geometry.dtype, io::DType::kFloat32);
  EXPECT_EQ(geometry.shape, (std::vector<int64_t>{D, D, D}));
  const float* g = geometry.ptr<float>();
  EXPECT_EQ(*std::min_element(g, g + geometry.numel()), -12.0f);  // signed: solid matter is negative
  EXPECT_EQ(*std::max_element(g, g + geometry.numel()), 12.0f);
  const io::NdArray mask = npz(p.geometry, "mask");
  EXPECT_EQ(mask.dtype, io::DType::kBool);
  EXPECT_EQ(mask.shape, (std::vector<int64_t>{D, D, D}));
  // True outside the frustum: the complement of the frustum of the image's own intrinsics.
  geometry::FrustumGridOptions go;
  go.intrinsics = synth::box_sample_intrinsics(DatasetKind::kMatterport).rescaled(160, 120);
  const std::vector<uint8_t> frustum = geometry::FrustumGrid(go).compute_frustum_mask();
  int64_t outside = 0, mismatched = 0;
  for (int64_t i = 0; i < mask.numel(); ++i) {
    outside += mask.ptr<bool>()[i];
    mismatched += mask.ptr<bool>()[i] == (frustum[static_cast<size_t>(i)] != 0);
  }
  EXPECT_EQ(mismatched, 0);
  EXPECT_GT(outside, mask.numel() * 8 / 10);  // 82 % on the real sample

  const io::NdArray segmentation = npz(p.segmentation, "data");
  EXPECT_EQ(segmentation.dtype, io::DType::kInt32);
  EXPECT_EQ(segmentation.shape, (std::vector<int64_t>{2, D, D, D}));
  const io::NdArray weighting = npz(p.weighting, "data");
  EXPECT_EQ(weighting.dtype, io::DType::kInt16);
  EXPECT_EQ(weighting.shape, (std::vector<int64_t>{D, D, D}));
  const io::NdArray k = io::read_npy(p.intrinsics);
  EXPECT_EQ(k.dtype, io::DType::kFloat64);
  EXPECT_EQ(k.shape, (std::vector<int64_t>{4, 4}));
  EXPECT_EQ(k.ptr<double>()[0], 269.42);
  EXPECT_EQ(k.ptr<double>()[5], 252.70);
  EXPECT_EQ(k.ptr<double>()[2], 159.21);
  EXPECT_EQ(k.ptr<double>()[6], 125.21);
}

// The grid of the intrinsics at 160x120: fx = 134.71, fy = 126.35, cx = 159.21 * 159/319 =
// 79.35545, cy = 125.21 * 119/239 = 62.34305. Corners at 6 m: x = (0 - cx) * 6 / fx = -3.53450 m,
// (160 - cx) * 6 / fx = 3.59192 m; y = -2.96049 m, 2.73796 m; z 0.4 .. 6 m. In voxels:
// min = (-117.8167, -98.6831, 13.3333), dims = (238, 190, 187), pad = (9, 33, 34), and with the
// index offset (0, 1, 1) a camera point p has grid coordinates p / 0.03 + (126.8167, 132.6831, 21.6667).
TEST_F(MatterportFixture, PlanarWallsLandWhereComputedByHand) {
  const Sample s = load(kGeometry | kSegmentation3d | kInstances2d | kWeighting);
  geometry::FrustumGridOptions go = matterport_options().grid;
  go.intrinsics = s.depth_intrinsics;
  const geometry::FrustumGrid grid(go);
  EXPECT_NEAR(grid.min_corner()[0], -117.8167, 1e-4);
  EXPECT_NEAR(grid.min_corner()[1], -98.6831, 1e-4);
  EXPECT_NEAR(grid.min_corner()[2], 13.3333, 1e-4);
  EXPECT_EQ(grid.frustum_dims(), (geometry::Index3{238, 190, 187}));
  EXPECT_EQ(grid.pad(), (geometry::Index3{9, 33, 34}));

  struct Expected {
    int64_t x, y, z;
    float distance;
    int label;
  };
  const Expected cases[] = {
      // Far wall z = 3.5: g_z = 116.667 + 21.667 = 138.33. Voxel 138 has its centre at
      // (138 - 21.667) * 0.03 = 3.49 m (+1/3 voxel, in the room), 139 at 3.52 m (-2/3, behind
      // the wall), 137 at 3.46 m (4/3). x = 157, y = 99: centre (0.9055, -1.0105).
      {157, 99, 138, 1.0f / 3, kWall},
      {157, 99, 139, -2.0f / 3, kWall},
      {157, 99, 137, 4.0f / 3, 0},
      // Right wall x = +1: g_x = 33.333 + 126.817 = 160.15. Voxel 160: centre 0.99550 m (+0.15006),
      // 161: 1.02550 m (-0.84994), 159: 0.96550 m (1.15006). y = 133, z = 122: (0.0095, 3.01).
      {160, 133, 122, 0.150057f, kWall},
      {161, 133, 122, -0.849943f, kWall},
      {159, 133, 122, 1.150057f, 0},
      // Floor y = +0.75: g_y = 25 + 132.683 = 157.68. Voxel 158: centre 0.75951 m (below the floor,
      // -0.31689), 157: 0.72951 m (+0.68311). x = 110, z = 105: (-0.5045, 2.5).
      {110, 158, 105, -0.316891f, kFloor},
      {110, 157, 105, 0.683109f, kFloor},
      // The cabinet's front face z = 2.0: g_z = 88.33. Voxel 88: 1.99 m (+1/3), 89: 2.02 m, inside
      // the box (-2/3). x = 127, y = 133: (0.0055, 0.0095).
      {127, 133, 88, 1.0f / 3, kCabinet},
      {127, 133, 89, -2.0f / 3, kCabinet},
  };
  const io::NdArray stored = npz(paths().geometry, "data");
  for (const Expected& e : cases) {
    SCOPED_TRACE(testing::Message() << "voxel (" << e.x << ", " << e.y << ", " << e.z << ")");
    EXPECT_NEAR(s.distance[e.x][e.y][e.z].item<float>(), e.distance, 1e-4);
    // Stored in the grid convention: the file holds the same value at the same index.
    EXPECT_NEAR(stored.ptr<float>()[flat(e.x, e.y, e.z)], e.distance, 1e-4);
    EXPECT_EQ(s.semantic3d[e.x][e.y][e.z].item<uint8_t>(), e.label);
    EXPECT_TRUE(s.frustum_mask[e.x][e.y][e.z].item<bool>());
  }
  // Mirrored through the 3D-Front flips, the right wall and floor voxels are empty space (the
  // nearest surface > 12 voxels away): an x/y-flipping reader cannot pass the checks above.
  EXPECT_FLOAT_EQ(s.distance[D - 1 - 160][D - 1 - 133][122].item<float>(), 12.0f);
  EXPECT_FLOAT_EQ(s.distance[D - 1 - 110][D - 1 - 158][105].item<float>(), 12.0f);
  // The cabinet voxel carries the 2D target id of stored instance 7; weights 8 on the surface.
  EXPECT_EQ(s.instance3d[127][133][88].item<uint8_t>(), 1);
  EXPECT_EQ(s.instance3d[160][133][122].item<uint8_t>(), 0);
  EXPECT_FLOAT_EQ(s.weighting3d[160][133][122].item<float>(), 8.0f);
  EXPECT_FLOAT_EQ(s.weighting3d[159][133][122].item<float>(), 4.0f);
  EXPECT_FLOAT_EQ(s.weighting3d[0][0][0].item<float>(), 0.0f);  // outside the frustum
  EXPECT_FALSE(s.frustum_mask[0][0][0].item<bool>());
}

// The cabinet's front face projects (u = cx + fx x / z, v = cy + fy y / z at z = 2) onto
// u in [118.80, 199.62], v in [68.35, 219.97]: integer pixels u 119..199, v 69..219, 81 x 151 =
// 12231 pixels; walls and floor carry no instance id.
TEST_F(MatterportFixture, TwoDimensionalTargetsFromTheFirstTwoSegmapChannels) {
  const Sample s = load(kAll2d);
  EXPECT_DOUBLE_EQ(s.intrinsics.fx, 269.42);
  EXPECT_DOUBLE_EQ(s.intrinsics.cy, 125.21);
  EXPECT_NEAR(s.depth_intrinsics.cx, 79.355455, 1e-6);
  ASSERT_EQ(s.instances2d.size(), 1u);
  const Instance2d& inst = s.instances2d[0];
  EXPECT_EQ(inst.stored_id, 7);
  EXPECT_EQ(inst.id, 1);
  EXPECT_EQ(inst.semantic, kCabinet);
  EXPECT_EQ(inst.pixels, 12231);
  EXPECT_EQ(inst.box, (std::array<float, 4>{119, 69, 199, 219}));
  EXPECT_EQ(s.instance_masks2d.sizes(), (std::vector<int64_t>{1, 240, 320}));
  EXPECT_EQ(s.instance_masks2d.sum().item<int64_t>(), 12231);
  EXPECT_TRUE(s.instance_masks2d[0][69][119].item<bool>());
  EXPECT_FALSE(s.instance_masks2d[0][68][119].item<bool>());
  EXPECT_EQ(s.semantic2d.sizes(), (std::vector<int64_t>{240, 320}));
  EXPECT_EQ(s.semantic2d[125][160].item<int64_t>(), kCabinet);
  EXPECT_EQ(s.semantic2d[40][80].item<int64_t>(), kWall);
  EXPECT_EQ(s.semantic2d[239][10].item<int64_t>(), kFloor);
  EXPECT_EQ(s.semantic2d[0][160].item<int64_t>(), kCeiling);  // y/z = -0.4955 < -1.65/3.5
  EXPECT_FLOAT_EQ(s.depth_full[125][160].item<float>(), 2.0f);
  EXPECT_FLOAT_EQ(s.depth_full[40][80].item<float>(), 3.5f);
  EXPECT_FLOAT_EQ(s.depth[20][40].item<float>(), 3.5f);  // full-resolution pixel (81, 41)
  EXPECT_EQ(s.color_u8.sizes(), (std::vector<int64_t>{240, 320, 3}));
}

TEST_F(MatterportFixture, InspectReportsDepthAndLabelsAgreeing) {
  const std::string out = *root_ + "/inspect";
  DatasetOptions o = matterport_options();
  o.fields = kAll & ~kHierarchy;
  const Dataset ds(*root_, std::vector<std::string>{"scene1/" + kImage}, o);
  const nlohmann::json j = inspect_sample(ds, 0, out);
  RecordProperty("hit_rate", std::to_string(j["backprojection_hit_rate"].get<double>()));
  RecordProperty("label_agreement", std::to_string(j["backprojection_label_agreement"].get<double>()));
  EXPECT_EQ(j["dataset"], "matterport");
  EXPECT_EQ(j["backprojected_pixels"], 160 * 120);
  EXPECT_GT(j["backprojection_hit_rate"].get<double>(), 0.97);
  EXPECT_GT(j["backprojection_labelled_pixels"].get<int64_t>(), 160 * 120 * 97 / 100);
  EXPECT_GT(j["backprojection_label_agreement"].get<double>(), 0.99);
  EXPECT_EQ(j["grid"]["pad"], nlohmann::json::array({9, 33, 34}));
}

TEST(MatterportSample, AWrongVolumeOrientationShowsInTheChecks) {
  const std::string root = ::testing::TempDir() + "/p3d_matterport_flip_" + std::to_string(::getpid());
  fs::remove_all(root);
  const auto names = synth::write_box_sample(root, 1, 1, DatasetKind::kMatterport);
  ASSERT_EQ(names.size(), 1u);
  DatasetOptions o = matterport_options();
  o.fields = kAll & ~kHierarchy;
  const Dataset ds(root, names, o);
  const nlohmann::json right = inspect_sample(ds, 0, root + "/inspect");
  RecordProperty("hit_rate", std::to_string(right["backprojection_hit_rate"].get<double>()));
  RecordProperty("label_agreement", std::to_string(right["backprojection_label_agreement"].get<double>()));
  EXPECT_GT(right["backprojection_hit_rate"].get<double>(), 0.97);
  EXPECT_GT(right["backprojection_label_agreement"].get<double>(), 0.98);

  const size_t slash = names[0].find('/');
  flip_stored_volumes(sample_paths(DatasetKind::kMatterport, root, names[0].substr(0, slash), names[0].substr(slash + 1)));
  const nlohmann::json wrong = inspect_sample(ds, 0, root + "/inspect");
  RecordProperty("flipped_hit_rate", std::to_string(wrong["backprojection_hit_rate"].get<double>()));
  RecordProperty("flipped_label_agreement", std::to_string(wrong["backprojection_label_agreement"].get<double>()));
  EXPECT_LT(wrong["backprojection_hit_rate"].get<double>(), 0.5);
  EXPECT_LT(wrong["backprojection_label_agreement"].get<double>(), 0.7);
  fs::remove_all(root);
}

// check_backprojection on hand-set volumes: the search order along z (0, +1, -1, +2, -2), hits
// (|d| < 1, strict), pixels outside the grid.
TEST(BackprojectionCheck, SearchesAlongZInOrderAndCountsAsDefined) {
  geometry::FrustumGridOptions go;
  go.grid_dims = {64, 64, 64};
  go.voxel_size = 0.12;
  go.intrinsics = geometry::Intrinsics::front3d().rescaled(160, 120);
  const geometry::FrustumGrid grid(go);
  torch::Tensor depth = torch::zeros({120, 160});
  torch::Tensor sem2d = torch::zeros({120, 160}, torch::kInt64);
  torch::Tensor distance = torch::full({64, 64, 64}, 12.0f);
  torch::Tensor sem3d = torch::zeros({64, 64, 64}, torch::kUInt8);
  auto voxel = [&](int u, int v, double z) {
    depth[v][u] = static_cast<float>(z);
    const geometry::Index3 g = grid.voxel_of(go.intrinsics.unproject(u, v, z));
    EXPECT_TRUE(grid.in_bounds({g[0], g[1], g[2] - 3}) && grid.in_bounds({g[0], g[1], g[2] + 3}));
    return g;
  };
  // Labels at +1 and -1: +1 is taken (agrees); a hit (0.5).
  const auto a = voxel(80, 60, 2.0);
  sem3d[a[0]][a[1]][a[2] + 1] = 5;
  sem3d[a[0]][a[1]][a[2] - 1] = 3;
  distance[a[0]][a[1]][a[2]] = 0.5f;
  sem2d[60][80] = 5;
  // Labels at -2 and +2: +2 is taken (agrees); distance exactly 1 is no hit.
  const auto b = voxel(10, 10, 3.0);
  sem3d[b[0]][b[1]][b[2] - 2] = 4;
  sem3d[b[0]][b[1]][b[2] + 2] = 6;
  distance[b[0]][b[1]][b[2]] = -1.0f;
  sem2d[10][10] = 6;
  // Its own voxel first (9), though +1 has the 2D label: disagrees; a hit (-0.2).
  const auto c = voxel(150, 100, 1.5);
  sem3d[c[0]][c[1]][c[2]] = 9;
  sem3d[c[0]][c[1]][c[2] + 1] = 2;
  distance[c[0]][c[1]][c[2]] = -0.2f;
  sem2d[100][150] = 2;
  // A label 3 voxels away: not labelled.
  const auto d = voxel(40, 90, 2.5);
  sem3d[d[0]][d[1]][d[2] + 3] = 7;
  sem2d[90][40] = 7;
  // Far beyond the grid: a pixel, nothing else.
  depth[5][150] = 100.0f;

  const BackprojectionCheck check = check_backprojection(grid, depth, sem2d, distance, sem3d);
  EXPECT_EQ(check.pixels, 5);
  EXPECT_EQ(check.hits, 2);
  EXPECT_EQ(check.labelled, 3);
  EXPECT_EQ(check.agreeing, 2);
  EXPECT_DOUBLE_EQ(check.hit_rate(), 0.4);
  EXPECT_DOUBLE_EQ(check.label_agreement(), 2.0 / 3.0);
  EXPECT_TRUE(std::isnan(check_backprojection(grid, depth, sem2d, distance, torch::zeros_like(sem3d)).label_agreement()));
  EXPECT_THROW(check_backprojection(grid, depth, sem2d.to(torch::kInt32), distance, sem3d), c10::Error);
}

// `panoptic3d make-sample --dataset matterport`, then `inspect` and `evaluate` (6 cm) on it.
TEST(MatterportCli, MakeSampleInspectAndEvaluateAtSixCentimetres) {
  const std::string root = ::testing::TempDir() + "/p3d_matterport_cli_" + std::to_string(::getpid());
  fs::remove_all(root);
  test::RunResult r = test::run_cli("make-sample --dataset matterport --out " + root + " --seed 3 --views 1");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::vector<std::string> names = read_file_list(root + "/test_list_3d.txt");
  ASSERT_EQ(names.size(), 1u);
  for (const std::string& n : names) EXPECT_NE(n.find("_1_"), std::string::npos) << n;

  r = test::run_cli("inspect --dataset matterport --data-root " + root + " --sample " + names[0] + " --json " + root +
                    "/i.json --out " + root + "/inspect");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::ifstream in(root + "/i.json");
  const nlohmann::json j = nlohmann::json::parse(in);
  RecordProperty("label_agreement", std::to_string(j["backprojection_label_agreement"].get<double>()));
  EXPECT_GT(j["backprojection_label_agreement"].get<double>(), 0.98);
  EXPECT_NE(r.output.find("label agreement"), std::string::npos) << r.output;

  const std::string base = "evaluate --dataset matterport --gt-root " + root + " --list test_list_3d.txt ";
  r = test::run_cli(base + "--oracle --json " + root + "/o.json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("evaluated at 6 cm (2x2x2 blocks"), std::string::npos) << r.output;
  std::ifstream oin(root + "/o.json");
  const nlohmann::json o = nlohmann::json::parse(oin);
  for (const char* key : {"prq", "rsq", "rrq", "prq_things", "prq_stuff"})
    EXPECT_DOUBLE_EQ(o[key].get<double>(), 100.0) << key;
  EXPECT_EQ(o["num_images"], 1);
  EXPECT_DOUBLE_EQ(o["options"]["voxel_size"].get<double>(), 0.06);
  EXPECT_TRUE(o["per_class"].contains("10"));
  EXPECT_TRUE(o["per_class"].contains("11"));

  // The ground truth as prediction files scores 100; the same volumes with the 3D-Front flips
  // (what a reader with the wrong orientation would compare against) score far less.
  DatasetOptions options = matterport_options();
  options.fields = kGeometry | kSegmentation3d;
  options.keep_all_instances3d = true;
  const Dataset ds(root, names, options);
  for (size_t i = 0; i < ds.size(); ++i) {
    const Sample s = ds.load(i);
    eval::write_prediction(eval::prediction_path(root + "/pred", s.name), {s.distance, s.semantic3d, s.instance3d});
    eval::write_prediction(eval::prediction_path(root + "/flipped", s.name),
                           {s.distance.flip({0, 1}), s.semantic3d.flip({0, 1}), s.instance3d.flip({0, 1})});
  }
  r = test::run_cli(base + "--pred-root " + root + "/pred --json " + root + "/p.json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::ifstream pin(root + "/p.json");
  const nlohmann::json p = nlohmann::json::parse(pin);
  EXPECT_DOUBLE_EQ(p["prq"].get<double>(), 100.0);
  EXPECT_TRUE(p["missing_predictions"].empty());
  r = test::run_cli(base + "--pred-root " + root + "/flipped --json " + root + "/f.json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::ifstream fin(root + "/f.json");
  const double flipped_prq = nlohmann::json::parse(fin)["prq"].get<double>();
  RecordProperty("flipped_prq", std::to_string(flipped_prq));
  EXPECT_LT(flipped_prq, 50.0);

  // The same root read as 3D-Front: one line naming the first file that format expects.
  r = test::run_cli("evaluate --dataset front3d --gt-root " + root + " --list test_list_3d.txt --oracle");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  const std::string scene = names[0].substr(0, names[0].find('/'));
  const std::string image = names[0].substr(names[0].find('/') + 1);
  EXPECT_NE(r.output.find(root + "/" + scene + "/segmap_" + image + ".mapped.npz: file not found"), std::string::npos)
      << r.output;
  fs::remove_all(root);
}

// The evaluation resolution of a model on a dataset: the model grid, or the paper's 6 cm for
// Matterport when the model is finer.
TEST(MatterportEvaluation, GridFactorIsTheModelsOrSixCentimetres) {
  const Config paper = Config::load("paper"), cpu = Config::load("cpu");
  const Config tiny = Config::from_json(test::tiny_model_config(), "tiny");
  EXPECT_EQ(reconstruct::evaluation_grid_factor(paper, DatasetKind::kFront3d), 1);
  EXPECT_EQ(reconstruct::evaluation_grid_factor(paper, DatasetKind::kMatterport), 2);
  EXPECT_EQ(reconstruct::evaluation_grid_factor(cpu, DatasetKind::kFront3d), 2);
  EXPECT_EQ(reconstruct::evaluation_grid_factor(cpu, DatasetKind::kMatterport), 2);
  EXPECT_EQ(reconstruct::evaluation_grid_factor(tiny, DatasetKind::kMatterport), 4);
  EXPECT_EQ(dataset_kind_of(cpu), DatasetKind::kFront3d);
  EXPECT_EQ(dataset_kind_of(Config::load("cpu_matterport")), DatasetKind::kMatterport);
  nlohmann::json bad = cpu.json();
  bad["data"]["dataset"] = "scannet";
  EXPECT_NE(test::input_error_of([&] { dataset_kind_of(Config::from_json(bad, "bad.json")); })
                .find("bad.json: data.dataset 'scannet' is no dataset kind"),
            std::string::npos);
}

// A model trained, run and scored on Matterport-format data through the commands: `train
// --dataset matterport` records the format in the run, the model's predictions for a list are
// written from it (`reconstruct --pred-root`, the format taken from the model's config) and
// `evaluate --dataset matterport` reads every one of them.
TEST(MatterportCli, TrainReconstructAndEvaluateOnMatterportData) {
  const std::string root = ::testing::TempDir() + "/p3d_matterport_e2e_" + std::to_string(::getpid());
  fs::remove_all(root);
  test::RunResult r = test::run_cli("make-sample --dataset matterport --out " + root + "/data --seed 3 --views 2");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string data = root + "/data";
  const std::vector<std::string> names = read_file_list(data + "/test_list_3d.txt");
  ASSERT_EQ(names.size(), 2u);
  nlohmann::json c = test::tiny_model_config();
  c["train3d"]["validate_every"] = 2;
  std::ofstream(root + "/tiny.json") << c.dump(2);

  r = test::run_cli("train --stage 3d --config " + root + "/tiny.json --dataset matterport --model2d " +
                    test::kShippedModel2d + " --data-root " + data + " --out " + root + "/run --iterations 2");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::ifstream cin(root + "/run/config.json");
  EXPECT_EQ(nlohmann::json::parse(cin)["data"]["dataset"], "matterport");
  std::ifstream vin(root + "/run/validation.jsonl");
  std::string line;
  ASSERT_TRUE(std::getline(vin, line)) << "no validation line";
  EXPECT_TRUE(nlohmann::json::parse(line).contains("prq")) << line;
  r = test::run_cli("export-3d --checkpoint " + root + "/run/checkpoint.pt --out " + root + "/model.pt");
  ASSERT_EQ(r.exit_code, 0) << r.output;

  // Read as 3D-Front, the root is refused with one line naming a file of that format.
  r = test::run_cli("reconstruct --model " + root + "/model.pt --dataset front3d --pred-root " + root +
                    "/pred --data-root " + data + " --list test_list_3d.txt");
  EXPECT_NE(r.output.find("file not found"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(eval::prediction_path(root + "/pred", names[0])));

  r = test::run_cli("reconstruct --model " + root + "/model.pt --pred-root " + root + "/pred --data-root " + data +
                    " --list test_list_3d.txt");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  for (const std::string& n : names) EXPECT_TRUE(fs::is_regular_file(eval::prediction_path(root + "/pred", n))) << n;
  r = test::run_cli("evaluate --dataset matterport --voxel-size 0.12 --gt-root " + data + " --pred-root " + root +
                    "/pred --list test_list_3d.txt --json " + root + "/e.json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::ifstream ein(root + "/e.json");
  const nlohmann::json e = nlohmann::json::parse(ein);
  EXPECT_EQ(e["num_images"], 2);
  EXPECT_TRUE(e["missing_predictions"].empty()) << e["missing_predictions"].dump();
  fs::remove_all(root);
}
