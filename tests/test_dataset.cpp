// SPDX-License-Identifier: MIT
// The reader of the authors' preprocessed format, on hand-made samples whose every value is known.
// A 64^3 grid at 12 cm keeps the files small; the code path is the one used for 256^3.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <numeric>
#include <set>
#include <tuple>

#include "core/error.h"
#include "data/dataset.h"
#include "io/exr.h"
#include "io/image.h"
#include "io/npy.h"
#include "io/npz.h"
#include "test_util.h"

using namespace p3d;
using namespace p3d::data;
namespace fs = std::filesystem;

namespace {

constexpr int64_t D = 64;

DatasetOptions small_options(DatasetKind kind) {
  DatasetOptions o;
  o.kind = kind;
  o.grid.grid_dims = {D, D, D};
  o.grid.voxel_size = 0.12;
  o.grid.intrinsics = geometry::Intrinsics::front3d().rescaled(160, 120);
  return o;
}

int64_t flat(int64_t x, int64_t y, int64_t z) { return (x * D + y) * D + z; }

// Segmap: instance 3 (table, 250 px), 5 (chair, 300 px), 9 (a wall with an instance id),
// 4 (lamp, 150 px: too small), 6 (bed, exactly 200 px: kept).
std::vector<uint32_t> make_segmap() {
  std::vector<uint32_t> seg(240 * 320 * 2, 0);
  auto put = [&](int x, int y, uint32_t sem, uint32_t inst) {
    seg[(static_cast<size_t>(y) * 320 + x) * 2] = sem;
    seg[(static_cast<size_t>(y) * 320 + x) * 2 + 1] = inst;
  };
  for (int y = 0; y < 240; ++y)
    for (int x = 0; x < 320; ++x) put(x, y, 10, 9);  // wall everywhere
  for (int i = 0; i < 250; ++i) put(10 + i % 25, 20 + i / 25, 5, 3);     // table: x 10..34, y 20..29
  for (int i = 0; i < 300; ++i) put(100 + i % 30, 50 + i / 30, 3, 5);   // chair
  put(100, 50, 9, 5);                                                   // one "other" pixel in the chair
  for (int i = 0; i < 150; ++i) put(200 + i % 10, 100 + i / 10, 8, 4);  // lamp, too small
  for (int i = 0; i < 200; ++i) put(250 + i % 20, 150 + i / 20, 2, 6);  // bed, exactly 200 px
  return seg;
}

io::NdArray volume_f32(float fill) {
  io::NdArray a(io::DType::kFloat32, {D, D, D});
  std::fill(a.ptr<float>(), a.ptr<float>() + a.numel(), fill);
  return a;
}

class DatasetTest : public ::testing::Test {
 protected:
  void SetUp() override {
    torch::manual_seed(0);
    root_ = ::testing::TempDir() + "/p3d_dataset_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name();
    fs::remove_all(root_);
    fs::create_directories(root_ + "/s1");
    write_front3d_sample("s1", "0007");
  }
  void TearDown() override { fs::remove_all(root_); }

  void write_front3d_sample(const std::string& scene, const std::string& image) {
    const std::string dir = root_ + "/" + scene + "/";
    io::Image8 rgb(320, 240, 3);
    for (int y = 0; y < 240; ++y)
      for (int x = 0; x < 320; ++x) {
        rgb.at(y, x, 0) = static_cast<uint8_t>(x % 256);
        rgb.at(y, x, 1) = static_cast<uint8_t>(y);
        rgb.at(y, x, 2) = 128;
      }
    io::write_png(dir + "rgb_" + image + ".png", rgb);
    io::ImageF depth(320, 240, 1);
    for (int y = 0; y < 240; ++y)
      for (int x = 0; x < 320; ++x) depth.at(y, x) = 1.0f + 0.01f * x + 0.001f * y;
    depth.at(0, 0) = 0.0f;                                        // invalid pixel
    depth.at(0, 1) = std::numeric_limits<float>::infinity();      // no hit
    io::write_exr_depth(dir + "depth_" + image + ".exr", depth);
    const std::vector<uint32_t> seg = make_segmap();
    io::NdArray segmap(io::DType::kUInt32, {240, 320, 2});
    std::copy(seg.begin(), seg.end(), segmap.ptr<uint32_t>());
    io::write_npz(dir + "segmap_" + image + ".mapped.npz", {{"data", segmap}}, true);

    // Geometry as stored: flipped along axes 0 and 1 relative to the grid.
    io::NdArray geometry = volume_f32(12.0f);
    geometry.ptr<float>()[flat(D - 1 - 10, D - 1 - 20, 30)] = 0.5f;  // grid voxel (10, 20, 30)
    geometry.ptr<float>()[flat(D - 1 - 11, D - 1 - 20, 30)] = 2.5f;  // grid voxel (11, 20, 30)
    geometry.ptr<float>()[flat(0, 0, 0)] = 40.0f;                    // beyond truncation
    io::write_npz(dir + "geometry_" + image + ".npz", {{"data", geometry}}, true);

    // Segmentation as stored: (2, D, D, D) flipped along axes 1 and 2.
    io::NdArray segmentation(io::DType::kInt32, {2, D, D, D});
    int32_t* s = segmentation.ptr<int32_t>();
    const int64_t n = D * D * D;
    s[flat(D - 1 - 10, D - 1 - 20, 30)] = 5;       // table class
    s[n + flat(D - 1 - 10, D - 1 - 20, 30)] = 3;   // stored instance 3
    s[flat(D - 1 - 40, D - 1 - 41, 42)] = 3;       // chair
    s[n + flat(D - 1 - 40, D - 1 - 41, 42)] = 5;   // stored instance 5
    s[flat(D - 1 - 1, D - 1 - 2, 3)] = 8;          // lamp, not a 2D target
    s[n + flat(D - 1 - 1, D - 1 - 2, 3)] = 4;
    io::write_npz(dir + "segmentation_" + image + ".mapped.npz", {{"data", segmentation}}, true);

    io::NdArray weighting(io::DType::kInt16, {D, D, D});
    weighting.ptr<int16_t>()[flat(D - 1 - 10, D - 1 - 20, 30)] = 8;
    io::write_npz(dir + "weighting_" + image + ".npz", {{"data", weighting}}, true);

    io::NdArray pose(io::DType::kFloat64, {4, 4});
    for (int i = 0; i < 16; ++i) pose.ptr<double>()[i] = (i % 5 == 0) ? 1.0 : 0.0;
    pose.ptr<double>()[3] = 2.5;
    io::write_npz(dir + "campose_" + image + ".npz", {{"camera2world", pose}}, false);
  }

  std::string root_;
};

}  // namespace

TEST(Segmap, InstancesFollowTheReferenceRules) {
  const std::vector<uint32_t> seg = make_segmap();
  const auto inst = instances_from_segmap(seg.data(), 320, 240, 200, 15);
  ASSERT_EQ(inst.size(), 3u);  // table (3), chair (5), bed (6); wall, small lamp dropped
  EXPECT_EQ(inst[0].stored_id, 3);
  EXPECT_EQ(inst[0].semantic, 5);
  EXPECT_EQ(inst[0].pixels, 250);
  EXPECT_EQ(inst[0].id, 1);
  EXPECT_EQ(inst[0].box, (std::array<float, 4>{10, 20, 34, 29}));
  EXPECT_EQ(inst[1].stored_id, 5);
  EXPECT_EQ(inst[1].semantic, 3);  // majority, despite one "other" pixel
  EXPECT_EQ(inst[1].id, 2);
  EXPECT_EQ(inst[2].stored_id, 6);
  EXPECT_EQ(inst[2].pixels, 200);
  EXPECT_EQ(inst[2].id, 3);
}

TEST(Segmap, AtMostMaxInstancesKeepingTheLowestIdsAndTiesPickTheSmallerClass) {
  std::vector<uint32_t> seg(240 * 320 * 2, 0);
  for (int k = 0; k < 20; ++k)
    for (int i = 0; i < 300; ++i) {
      const size_t p = (static_cast<size_t>(k * 12 + i / 300) * 320 + i % 300) * 2;
      seg[p] = static_cast<uint32_t>(k % 2 ? 2 : 4);  // bed or sofa
      seg[p + 1] = static_cast<uint32_t>(100 - k);      // descending ids
    }
  // Instance 100: half sofa (4), half bed (2): the tie goes to bed.
  for (int i = 0; i < 150; ++i) seg[static_cast<size_t>(i) * 2] = 2;
  const auto inst = instances_from_segmap(seg.data(), 320, 240, 200, 15);
  ASSERT_EQ(inst.size(), 15u);
  EXPECT_EQ(inst.front().stored_id, 81);
  EXPECT_EQ(inst.back().stored_id, 95);
  const auto inst_all = instances_from_segmap(seg.data(), 320, 240, 200, 20);
  EXPECT_EQ(inst_all.back().stored_id, 100);
  EXPECT_EQ(inst_all.back().semantic, 2);
}

TEST(Segmap, ShuffledIdsAreAPermutationSubsetAndSeeded) {
  const std::vector<uint32_t> seg = make_segmap();
  std::mt19937 a(42), b(42);
  const auto x = instances_from_segmap(seg.data(), 320, 240, 200, 15, &a);
  const auto y = instances_from_segmap(seg.data(), 320, 240, 200, 15, &b);
  ASSERT_EQ(x.size(), 3u);
  std::set<int32_t> ids;
  for (size_t i = 0; i < x.size(); ++i) {
    EXPECT_EQ(x[i].id, y[i].id);
    EXPECT_GE(x[i].id, 1);
    EXPECT_LE(x[i].id, 15);
    ids.insert(x[i].id);
  }
  EXPECT_EQ(ids.size(), 3u);
}

TEST(ResizeNearest, PicksPixelsAsPilNearestDoes) {
  std::vector<float> src(320 * 240);
  for (size_t i = 0; i < src.size(); ++i) src[i] = static_cast<float>(i);
  const auto out = resize_nearest(src.data(), 320, 240, 160, 120);
  for (int y : {0, 1, 59, 119})
    for (int x : {0, 7, 159}) EXPECT_EQ(out[static_cast<size_t>(y) * 160 + x], src[(2 * y + 1) * 320 + 2 * x + 1]);
}

TEST(MaxPoolLabels, EqualsDenseMaxPool3d) {
  torch::manual_seed(0);
  for (const auto& [k, st, pad] : std::vector<std::tuple<int64_t, int64_t, int64_t>>{{4, 2, 1}, {8, 4, 2}, {3, 1, 1}}) {
    const torch::Tensor labels = torch::randint(0, 13, {32, 24, 40}, torch::kUInt8);
    const torch::Tensor expected =
        torch::max_pool3d(labels.to(torch::kFloat32).unsqueeze(0), {k, k, k}, {st, st, st}, {pad, pad, pad})
            .squeeze(0)
            .to(torch::kUInt8);
    const torch::Tensor got = max_pool_labels(labels, k, st, pad);
    ASSERT_EQ(got.sizes(), expected.sizes()) << k;
    EXPECT_TRUE(torch::equal(got, expected)) << "kernel " << k;
  }
  EXPECT_THROW(max_pool_labels(torch::zeros({4, 4}, torch::kUInt8), 2, 2, 0), c10::Error);
}

TEST(FileList, ParsesAndReportsBadLines) {
  const std::string path = ::testing::TempDir() + "/p3d_list.txt";
  {
    std::ofstream f(path);
    f << "# comment\n\nscene_a/0001\r\n  scene_b/0002  \n";
  }
  EXPECT_EQ(read_file_list(path), (std::vector<std::string>{"scene_a/0001", "scene_b/0002"}));
  {
    std::ofstream f(path);
    f << "scene_a/0001\nno_slash_here\n";
  }
  try {
    read_file_list(path);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find(":2:"), std::string::npos) << e.what();
  }
  EXPECT_THROW(read_file_list(path + ".missing"), InputError);
}

TEST_F(DatasetTest, LoadsEveryFieldInTheGridConvention) {
  const Dataset ds(root_, std::vector<std::string>{"s1/0007"}, small_options(DatasetKind::kFront3d));
  const Sample s = ds.load(0);
  // Colour: ImageNet normalisation of pixel (x=3, y=7) = (3, 7, 128).
  EXPECT_NEAR(s.color[0][7][3].item<float>(), (3 / 255.0f - 0.485f) / 0.229f, 1e-5);
  EXPECT_NEAR(s.color[1][7][3].item<float>(), (7 / 255.0f - 0.456f) / 0.224f, 1e-5);
  EXPECT_NEAR(s.color[2][7][3].item<float>(), (128 / 255.0f - 0.406f) / 0.225f, 1e-5);
  // Depth: inf becomes invalid (0); 160x120 picks the odd pixels.
  EXPECT_EQ(s.depth_full[0][1].item<float>(), 0.0f);
  EXPECT_EQ(s.depth.sizes(), (std::vector<int64_t>{120, 160}));
  EXPECT_FLOAT_EQ(s.depth[10][20].item<float>(), 1.0f + 0.01f * 41 + 0.001f * 21);
  // 2D instances and masks.
  ASSERT_EQ(s.instances2d.size(), 3u);
  EXPECT_EQ(s.instance_masks2d.sizes(), (std::vector<int64_t>{3, 240, 320}));
  EXPECT_EQ(s.instance_masks2d[0].sum().item<int64_t>(), 250);
  EXPECT_TRUE(s.instance_masks2d[0][20][10].item<bool>());
  // Geometry flipped back: stored (D-1-10, D-1-20, 30) is grid voxel (10, 20, 30).
  EXPECT_FLOAT_EQ(s.distance[10][20][30].item<float>(), 0.5f);
  EXPECT_FLOAT_EQ(s.distance[D - 1][D - 1][0].item<float>(), 12.0f);  // 40 clipped to 12
  EXPECT_FLOAT_EQ(s.geometry[11][20][30].item<float>(), 2.5f);
  EXPECT_FLOAT_EQ(s.geometry[0][0][0].item<float>(), 3.0f);  // truncated at 3
  EXPECT_EQ(s.occupancy_256.sum().item<int64_t>(), 2);
  EXPECT_TRUE(s.occupancy_256[11][20][30].item<bool>());
  EXPECT_EQ(s.occupancy_128.sizes(), (std::vector<int64_t>{32, 32, 32}));
  EXPECT_EQ(s.occupancy_64.sizes(), (std::vector<int64_t>{16, 16, 16}));
  // Labels flipped back, ids remapped as in 2D (stored 3 -> 1, 5 -> 2), others dropped.
  EXPECT_EQ(s.semantic3d[10][20][30].item<uint8_t>(), 5);
  EXPECT_EQ(s.instance3d[10][20][30].item<uint8_t>(), 1);
  EXPECT_EQ(s.semantic3d[40][41][42].item<uint8_t>(), 3);
  EXPECT_EQ(s.instance3d[40][41][42].item<uint8_t>(), 2);
  EXPECT_EQ(s.semantic3d[1][2][3].item<uint8_t>(), 8);
  EXPECT_EQ(s.instance3d[1][2][3].item<uint8_t>(), 0);
  EXPECT_EQ(s.instance3d.sum().item<int64_t>(), 3);
  // Max-pool (4, 2, 1): coarse voxel j covers fine 2j-1 .. 2j+2.
  EXPECT_EQ(s.semantic3d_128[5][10][15].item<uint8_t>(), 5);
  EXPECT_EQ(s.semantic3d_128[6][10][15].item<uint8_t>(), 0);
  EXPECT_EQ(s.instance3d_64[2][5][7].item<uint8_t>(), 1);  // (8, 4, 2): 4j-2 .. 4j+5
  EXPECT_FLOAT_EQ(s.weighting3d[10][20][30].item<float>(), 8.0f);
  EXPECT_EQ(s.weighting3d_128.sizes(), (std::vector<int64_t>{32, 32, 32}));
  // No frustum_mask.npz in this root: computed from the grid.
  geometry::FrustumGridOptions go = ds.options().grid;
  go.intrinsics = s.depth_intrinsics;
  const auto computed = geometry::FrustumGrid(go).compute_frustum_mask();
  EXPECT_EQ(s.frustum_mask.sum().item<int64_t>(), std::accumulate(computed.begin(), computed.end(), int64_t{0}));
  EXPECT_DOUBLE_EQ(s.camera_to_world[0][3].item<double>(), 2.5);
}

// The volumes' buffers are reused from sample to sample: alternating two samples of different
// volumes gives each its own values every time.
TEST_F(DatasetTest, AlternatingSamplesReadTheirOwnVolumesFromReusedBuffers) {
  fs::create_directories(root_ + "/s2");
  write_front3d_sample("s2", "0001");
  io::write_npz(root_ + "/s2/geometry_0001.npz", {{"data", volume_f32(1.5f)}}, true);
  io::NdArray segmentation(io::DType::kInt32, {2, D, D, D});
  std::fill(segmentation.ptr<int32_t>(), segmentation.ptr<int32_t>() + D * D * D, 11);  // floor everywhere
  io::write_npz(root_ + "/s2/segmentation_0001.mapped.npz", {{"data", segmentation}}, true);
  const Dataset ds(root_, std::vector<std::string>{"s1/0007", "s2/0001"}, small_options(DatasetKind::kFront3d));
  const Sample a = ds.load(0), b = ds.load(1);
  ASSERT_FALSE(torch::equal(a.distance, b.distance));
  ASSERT_FALSE(torch::equal(a.semantic3d, b.semantic3d));
  for (int round = 0; round < 2; ++round) {
    const Sample a2 = ds.load(0), b2 = ds.load(1);
    for (const auto& [x, y] : {std::pair{a.distance, a2.distance}, {a.semantic3d, a2.semantic3d},
                               {a.instance3d, a2.instance3d}, {a.weighting3d, a2.weighting3d},
                               {b.distance, b2.distance}, {b.semantic3d, b2.semantic3d},
                               {b.instance3d, b2.instance3d}, {b.weighting3d, b2.weighting3d}})
      EXPECT_TRUE(torch::equal(x, y)) << "round " << round;
  }
}

TEST_F(DatasetTest, ReadsTheFrustumMaskFileUnflipped) {
  io::NdArray mask(io::DType::kBool, {D, D, D});
  mask.ptr<bool>()[flat(1, 2, 3)] = true;
  io::write_npz(root_ + "/frustum_mask.npz", {{"mask", mask}}, true);
  const Dataset ds(root_, std::vector<std::string>{"s1/0007"}, small_options(DatasetKind::kFront3d));
  const Sample s = ds.load(0);
  EXPECT_EQ(s.frustum_mask.sum().item<int64_t>(), 1);
  EXPECT_TRUE(s.frustum_mask[1][2][3].item<bool>());
}

TEST_F(DatasetTest, BadFilesNameThePathAndTryLoadSkips) {
  auto options = small_options(DatasetKind::kFront3d);
  const Dataset ds(root_, std::vector<std::string>{"s1/0007", "s1/0008"}, options);
  try {
    ds.load(1);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("s1/rgb_0008.png"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(ds.try_load(1).has_value());
  EXPECT_TRUE(ds.try_load(0).has_value());

  // Wrong shape.
  io::write_npz(root_ + "/s1/geometry_0007.npz", {{"data", io::NdArray(io::DType::kFloat32, {D, D, 2})}}, true);
  try {
    ds.load(0);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("geometry_0007.npz"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("expected shape (64, 64, 64)"), std::string::npos) << e.what();
  }
  // Corrupt archive.
  { std::ofstream f(root_ + "/s1/geometry_0007.npz", std::ios::binary); f << "PK\x03\x04 not a zip"; }
  EXPECT_THROW(ds.load(0), InputError);
  // NaN depth.
  io::ImageF depth(320, 240, 1, 2.0f);
  depth.at(5, 7) = std::numeric_limits<float>::quiet_NaN();
  io::write_exr_depth(root_ + "/s1/depth_0007.exr", depth);
  try {
    options.fields = kDepth;
    Dataset(root_, std::vector<std::string>{"s1/0007"}, options).load(0);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("NaN depth at pixel (x=7, y=5)"), std::string::npos) << e.what();
  }
}

// Voxel-level faults name the grid voxel (flip undone) of the first file that has them.
TEST_F(DatasetTest, BadVoxelsNameTheFileAndTheGridVoxel) {
  auto options = small_options(DatasetKind::kFront3d);
  options.fields = kGeometry | kSegmentation3d;
  const std::string dir = root_ + "/s1/";
  auto error_of = [&](const DatasetOptions& o) {
    try {
      Dataset(root_, std::vector<std::string>{"s1/0007"}, o).load(0);
    } catch (const InputError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  const int64_t grid_voxel = (12 * D + 22) * D + 33;  // grid (12, 22, 33), stored at (D-13, D-23, 33)
  // NaN distance.
  io::NdArray geometry = volume_f32(12.0f);
  geometry.ptr<float>()[flat(D - 1 - 12, D - 1 - 22, 33)] = std::numeric_limits<float>::quiet_NaN();
  io::write_npz(dir + "geometry_0007.npz", {{"data", geometry}}, true);
  std::string m = error_of(options);
  EXPECT_NE(m.find("geometry_0007.npz: key 'data' contains NaN"), std::string::npos) << m;
  io::write_npz(dir + "geometry_0007.npz", {{"data", volume_f32(12.0f)}}, true);
  EXPECT_EQ(error_of(options), "no error");
  // A semantic label above 255, then a negative instance id (kept ids are int32).
  io::NdArray segmentation(io::DType::kInt64, {2, D, D, D});
  const int64_t n = D * D * D;
  segmentation.ptr<int64_t>()[flat(D - 1 - 12, D - 1 - 22, 33)] = 300;
  io::write_npz(dir + "segmentation_0007.mapped.npz", {{"data", segmentation}}, true);
  m = error_of(options);
  EXPECT_NE(m.find("segmentation_0007.mapped.npz: semantic label outside 0..255 at voxel " + std::to_string(grid_voxel)),
            std::string::npos)
      << m;
  segmentation.ptr<int64_t>()[flat(D - 1 - 12, D - 1 - 22, 33)] = 4;
  segmentation.ptr<int64_t>()[n + flat(D - 1 - 12, D - 1 - 22, 33)] = -1;
  io::write_npz(dir + "segmentation_0007.mapped.npz", {{"data", segmentation}}, true);
  auto keep_all = options;
  keep_all.keep_all_instances3d = true;
  m = error_of(keep_all);
  EXPECT_NE(m.find("segmentation_0007.mapped.npz: instance id outside 0..2^31-1 at voxel " + std::to_string(grid_voxel)),
            std::string::npos)
      << m;
  EXPECT_EQ(error_of(options), "no error");  // the 2D-target mapping reads only ids it knows
}

TEST_F(DatasetTest, MatterportVariant) {
  const std::string dir = root_ + "/mp1/";
  fs::create_directories(dir);
  const std::string uuid = "0f3c2ab";
  io::Image8 rgb(320, 240, 3, 90);
  io::write_jpeg(dir + uuid + "_i1_2.jpg", rgb);
  io::Image16 depth(320, 240, 1, 8000);  // 2 m at 4000 units per metre
  depth.at(3, 4) = 0;
  io::write_png(dir + uuid + "_d1_2.png", depth);
  io::Image16 room(320, 240, 1, 1);
  room.at(100, 200) = 0;  // another region
  io::write_png(dir + uuid + "_rm1_2.png", room);
  io::NdArray k(io::DType::kFloat64, {4, 4});
  const double km[16] = {250, 0, 160, 0, 0, 240, 120, 0, 0, 0, 1, 0, 0, 0, 0, 1};
  std::copy(km, km + 16, k.ptr<double>());
  io::write_npy(dir + uuid + "_intrinsics_1.npy", k);
  // Segmap as Matterport stores it: three channels (semantic, instance, a map to ignore).
  const std::vector<uint32_t> seg = make_segmap();
  io::NdArray segmap(io::DType::kUInt32, {240, 320, 3});
  for (size_t p = 0; p < 240 * 320; ++p) {
    segmap.ptr<uint32_t>()[p * 3] = seg[p * 2];
    segmap.ptr<uint32_t>()[p * 3 + 1] = seg[p * 2 + 1];
    segmap.ptr<uint32_t>()[p * 3 + 2] = 15 + p % 2;
  }
  io::write_npz(dir + uuid + "_segmap1_2.mapped.npz", {{"data", segmap}}, true);
  // Volumes in the grid convention: Matterport stores them without the 3D-Front flips.
  io::NdArray geometry = volume_f32(-12.0f);  // signed: unseen
  geometry.ptr<float>()[flat(10, 20, 30)] = -0.5f;
  io::NdArray mask(io::DType::kBool, {D, D, D});
  std::fill(mask.ptr<bool>(), mask.ptr<bool>() + mask.numel(), true);  // true = outside
  mask.ptr<bool>()[flat(10, 20, 30)] = false;
  io::write_npz(dir + uuid + "_geometry1_2.npz", {{"data", geometry}, {"mask", mask}}, true);
  io::NdArray segmentation(io::DType::kInt32, {2, D, D, D});
  segmentation.ptr<int32_t>()[flat(10, 20, 30)] = 5;               // table
  segmentation.ptr<int32_t>()[D * D * D + flat(10, 20, 30)] = 3;   // stored instance 3
  io::write_npz(dir + uuid + "_segmentation1_2.mapped.npz", {{"data", segmentation}}, true);
  io::NdArray weighting(io::DType::kFloat64, {D, D, D});  // any numeric dtype
  weighting.ptr<double>()[flat(10, 20, 30)] = 2.5;
  io::write_npz(dir + uuid + "_weighting1_2.npz", {{"data", weighting}}, true);

  const Dataset ds(root_, std::vector<std::string>{"mp1/" + uuid + "_1_2"}, small_options(DatasetKind::kMatterport));
  const Sample s = ds.load(0);
  EXPECT_DOUBLE_EQ(s.intrinsics.fx, 250.0);
  EXPECT_DOUBLE_EQ(s.depth_intrinsics.fx, 125.0);
  EXPECT_FLOAT_EQ(s.depth_full[50][50].item<float>(), 2.0f);
  EXPECT_FLOAT_EQ(s.depth_full[3][4].item<float>(), 0.0f);
  EXPECT_FLOAT_EQ(s.depth_full[100][200].item<float>(), 0.0f);  // masked: other region
  EXPECT_EQ(s.color_u8[0][0][0].item<uint8_t>(), 90);
  EXPECT_FLOAT_EQ(s.distance[10][20][30].item<float>(), -0.5f);  // signed kept, not flipped
  EXPECT_FLOAT_EQ(s.geometry[10][20][30].item<float>(), 0.5f);
  EXPECT_EQ(s.frustum_mask.sum().item<int64_t>(), 1);
  EXPECT_TRUE(s.frustum_mask[10][20][30].item<bool>());
  EXPECT_EQ(s.semantic3d[10][20][30].item<uint8_t>(), 5);
  EXPECT_EQ(s.instance3d[10][20][30].item<uint8_t>(), 1);  // stored 3 is the first 2D target
  EXPECT_FLOAT_EQ(s.weighting3d[10][20][30].item<float>(), 2.5f);
  EXPECT_FLOAT_EQ(s.weighting3d.sum().item<float>(), 2.5f);
  // 2D targets from the first two channels, as from the 2-channel map.
  const auto expected = instances_from_segmap(seg.data(), 320, 240, 200, 15);
  ASSERT_EQ(s.instances2d.size(), expected.size());
  for (size_t i = 0; i < expected.size(); ++i) {
    EXPECT_EQ(s.instances2d[i].stored_id, expected[i].stored_id);
    EXPECT_EQ(s.instances2d[i].pixels, expected[i].pixels);
  }
  EXPECT_EQ(s.semantic2d[25][20].item<int64_t>(), 5);  // table pixel (x 10..34, y 20..29)
  EXPECT_EQ(s.semantic2d[0][0].item<int64_t>(), 10);
  EXPECT_THROW(sample_paths(DatasetKind::kMatterport, root_, "mp1", "nounderscore"), InputError);
}

TEST_F(DatasetTest, KeepsAllStoredInstanceIdsForEvaluation) {
  DatasetOptions o = small_options(DatasetKind::kFront3d);
  o.fields = kGeometry | kSegmentation3d;
  o.keep_all_instances3d = true;
  const Dataset ds(root_, std::vector<std::string>{"s1/0007"}, o);
  const Sample s = ds.load(0);
  ASSERT_EQ(s.instance3d.scalar_type(), torch::kInt32);
  // Stored ids, flipped back into the grid convention; the lamp (not a 2D target) is kept.
  EXPECT_EQ(s.instance3d[10][20][30].item<int32_t>(), 3);
  EXPECT_EQ(s.instance3d[40][41][42].item<int32_t>(), 5);
  EXPECT_EQ(s.instance3d[1][2][3].item<int32_t>(), 4);
  EXPECT_EQ(s.instance3d.sum().item<int64_t>(), 12);
  EXPECT_EQ(s.semantic3d[1][2][3].item<uint8_t>(), 8);
  o.fields |= kHierarchy;
  EXPECT_THROW(Dataset(root_, std::vector<std::string>{"s1/0007"}, o).load(0), c10::Error);
}

TEST(Segmap, ReadsTheFirstTwoChannelsOfAnyIntegerDtype) {
  const std::string path = ::testing::TempDir() + "/p3d_segmap_" + std::to_string(::getpid()) + ".npz";
  const std::vector<uint32_t> seg = make_segmap();
  for (const io::DType dtype : {io::DType::kUInt8, io::DType::kInt16, io::DType::kInt32, io::DType::kUInt32,
                                io::DType::kInt64}) {
    for (const int64_t channels : {2, 3, 5}) {
      io::NdArray a(io::DType::kInt64, {240, 320, channels});
      for (size_t p = 0; p < 240 * 320; ++p)
        for (int64_t c = 0; c < channels; ++c)
          a.ptr<int64_t>()[p * channels + c] = c < 2 ? seg[p * 2 + c] : 77 + c;
      io::write_npz(path, {{"data", a.cast(dtype)}}, true);
      EXPECT_EQ(read_segmap(path, 320, 240), seg) << io::dtype_name(dtype) << " x " << channels;
    }
  }
  // One channel, another size, a float map, a negative id: one line naming the file and key.
  io::write_npz(path, {{"data", io::NdArray(io::DType::kUInt32, {240, 320, 1})}}, true);
  EXPECT_NE(test::input_error_of([&] { read_segmap(path, 320, 240); })
                .find(path + ": key 'data': expected shape (240, 320, C) with C >= 2 channels (semantic, instance, "
                             "...), got (240, 320, 1)"),
            std::string::npos);
  io::write_npz(path, {{"data", io::NdArray(io::DType::kUInt32, {120, 160, 2})}}, true);
  EXPECT_NE(test::input_error_of([&] { read_segmap(path, 320, 240); }).find("got (120, 160, 2)"), std::string::npos);
  io::write_npz(path, {{"data", io::NdArray(io::DType::kFloat32, {240, 320, 2})}}, true);
  EXPECT_NE(test::input_error_of([&] { read_segmap(path, 320, 240); })
                .find(path + ": key 'data': expected an integer dtype, got float32"),
            std::string::npos);
  io::NdArray negative(io::DType::kInt16, {240, 320, 3});
  negative.ptr<int16_t>()[(2 * 320 + 5) * 3 + 1] = -1;
  negative.ptr<int16_t>()[(2 * 320 + 6) * 3 + 2] = -1;  // the ignored channel may hold anything
  io::write_npz(path, {{"data", negative}}, true);
  EXPECT_NE(test::input_error_of([&] { read_segmap(path, 320, 240); })
                .find(path + ": key 'data': instance id -1 outside 0..2^32-1 at pixel (x=5, y=2)"),
            std::string::npos);
  fs::remove(path);
}
