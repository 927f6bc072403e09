// SPDX-License-Identifier: MIT
// Furniture catalog, triangle renderer/voxeliser and the furniture-room generator (`synth`).
#include <gtest/gtest.h>
#include <torch/torch.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>
#include <nlohmann/json.hpp>
#include <set>

#include "core/atomic_file.h"
#include "core/labels.h"
#include "data/dataset.h"
#include "data/inspect.h"
#include "synth/furniture_catalog.h"
#include "synth/furniture_room.h"
#include "synth/mesh_scene.h"
#include "test_util.h"

namespace fs = std::filesystem;
using namespace p3d;
using namespace p3d::synth;

namespace {

const std::string kFurnitureDir = "/usr/share/sweethome3d/furniture";
const std::string kDefaultCatalog = "/usr/share/sweethome3d/sweethome3d.jar";

class SynthTest : public ::testing::Test {
 protected:
  void SetUp() override {
    torch::manual_seed(0);
    root_ = ::testing::TempDir() + "/p3d_synth_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name();
    fs::remove_all(root_);
    fs::create_directories(root_);
  }
  void TearDown() override { fs::remove_all(root_); }
  std::string root_;
};

const FurnitureLibrary& library() {
  static const FurnitureLibrary lib(SynthOptions().catalogs, SynthOptions().class_table);
  return lib;
}

}  // namespace

TEST_F(SynthTest, PropertiesEscapesContinuationsAndComments) {
  const auto p = parse_properties(
      "# comment\n! also\nname#1=Bill 10\\u20ac\nkey\\=x : v\\tw\nlong=a\\\n    b\n  spaced   =  1 2 \r\n", "<t>");
  EXPECT_EQ(p.at("name#1"), "Bill 10\xE2\x82\xAC");
  EXPECT_EQ(p.at("key=x"), "v\tw");
  EXPECT_EQ(p.at("long"), "ab");
  EXPECT_EQ(p.at("spaced"), "1 2 ");
  EXPECT_EQ(p.size(), 4u);
  EXPECT_NE(test::input_error_of([] { parse_properties("a=\\u12g4\n", "f.properties"); }).find("f.properties:1"),
            std::string::npos);
}

TEST_F(SynthTest, ClassRulesFirstMatchWinsAndDoorsAreLeftOut) {
  const std::string path = root_ + "/rules.txt";
  write_file_atomic(path, "# test\nexclude | Exterior | *\nlamp | Lights | desk lamp\nchair | * | *chair\n"
                          "table | * | *table\n");
  const auto rules = read_class_rules(path);
  ASSERT_EQ(rules.size(), 4u);
  CatalogEntry e;
  e.name = "Desk Lamp";
  e.category = "Lights";
  EXPECT_EQ(classify_entry(rules, e), kLamp);
  e.category = "Office";
  EXPECT_EQ(classify_entry(rules, e), 0);  // unmatched
  e.name = "Garden chair";
  e.category = "Exterior";
  EXPECT_EQ(classify_entry(rules, e), 0);
  e.category = "Living room";
  EXPECT_EQ(classify_entry(rules, e), kChair);
  e.name = "Coffee table";
  EXPECT_EQ(classify_entry(rules, e), kTable);
  e.door_or_window = true;
  EXPECT_EQ(classify_entry(rules, e), 0);
  write_file_atomic(path, "chair | x\n");
  EXPECT_NE(test::input_error_of([&] { read_class_rules(path); }).find(path + ":1"), std::string::npos);
  write_file_atomic(path, "stool | * | x\n");
  EXPECT_NE(test::input_error_of([&] { read_class_rules(path); }).find("unknown class 'stool'"), std::string::npos);
}

TEST_F(SynthTest, LibraryMapsEveryClassWithDisjointModelSplits) {
  ASSERT_TRUE(fs::is_directory(kFurnitureDir)) << "scripts/setup.sh installs sweethome3d-furniture";
  ASSERT_TRUE(fs::is_regular_file(kDefaultCatalog)) << "scripts/setup.sh installs sweethome3d";
  const FurnitureLibrary& lib = library();
  EXPECT_GT(lib.entries().size(), 900u);
  const auto counts = lib.counts();
  std::set<size_t> seen;
  for (int32_t c = 1; c <= 9; ++c) {
    const int total = counts[c][0] + counts[c][1];
    EXPECT_GE(counts[c][0], 1) << class_name(c);
    // ~10 % held out: every 10th of the sorted models, at least one of a class of 2 or more.
    if (total >= 2) {
      EXPECT_EQ(counts[c][1], std::max(1, (total + 2) / 10)) << class_name(c);
    }
    for (int s = 0; s < 2; ++s)
      for (size_t i : lib.models(c, static_cast<ModelSplit>(s))) {
        EXPECT_TRUE(seen.insert(i).second) << "model in two splits: " << lib.entries()[i].id;
        EXPECT_EQ(lib.semantic(i), c);
        EXPECT_FALSE(lib.entries()[i].door_or_window);
      }
  }
  // Spot checks of the table: doors, cars and people are out; beds and chairs are in; the
  // default catalog of the jar is read, with its licence decoded from ISO-8859-1.
  size_t from_jar = 0;
  for (size_t i = 0; i < lib.entries().size(); ++i) {
    const auto& e = lib.entries()[i];
    if (e.category == "Vehicles" || e.category == "Characters" || e.door_or_window) EXPECT_EQ(lib.semantic(i), 0) << e.name;
    if (e.name == "Bed") EXPECT_EQ(lib.semantic(i), kBed);
    if (e.name == "Chair" && e.category == "Living room") EXPECT_EQ(lib.semantic(i), kChair);
    if (e.archive == kDefaultCatalog) {
      ++from_jar;
      EXPECT_EQ(e.license, "GNU GPL / CC-BY 3.0  \u00a9 Emmanuel Puybaret / eTeks") << e.name;
    }
    EXPECT_FALSE(e.license.empty()) << e.archive << " " << e.name;
  }
  EXPECT_GE(from_jar, 90u);
}

TEST_F(SynthTest, RoomsSplitAsThePaperWithExtraUnseenModelRooms) {
  SynthOptions opt;
  std::array<int, 4> n{};
  for (int64_t r = 0; r < 4000; ++r) n[static_cast<size_t>(room_split(7, r, opt))]++;
  // 10 % unseen-model rooms; of the others 80 / 10 / 10 (binomial sd ~0.5 %).
  EXPECT_NEAR(n[3] / 4000.0, 0.10, 0.015);
  const double shared = n[0] + n[1] + n[2];
  EXPECT_NEAR(n[0] / shared, 0.80, 0.02);
  EXPECT_NEAR(n[1] / shared, 0.10, 0.015);
  EXPECT_NEAR(n[2] / shared, 0.10, 0.015);
  EXPECT_EQ(room_models(RoomSplit::kTest), ModelSplit::kShared);
  EXPECT_EQ(room_models(RoomSplit::kUnseenModels), ModelSplit::kHeldOut);
  EXPECT_STREQ(room_split_name(RoomSplit::kUnseenModels), "test_unseen_models");
  // Rooms draw only from their model set.
  const FurnitureLibrary& lib = library();
  for (ModelSplit models : {ModelSplit::kShared, ModelSplit::kHeldOut})
    for (int64_t r = 0; r < 20; ++r)
      for (const PlacedObject& o : generate_room(lib, opt, 7, r, models, false).objects) {
        const auto& allowed = lib.models(o.semantic, models);
        EXPECT_NE(std::find(allowed.begin(), allowed.end(), o.entry), allowed.end()) << lib.entries()[o.entry].id;
      }
}

TEST_F(SynthTest, MeshIsScaledToTheCatalogBox) {
  const FurnitureLibrary& lib = library();
  int checked = 0;
  for (int32_t c : {kBed, kChair, kLamp}) {
    const size_t i = lib.models(c, ModelSplit::kShared).front();
    const CatalogEntry& e = lib.entries()[i];
    const auto mesh = lib.mesh(i);
    ASSERT_GT(mesh->num_triangles(), 10u);
    std::array<float, 3> lo{1e9f, 1e9f, 1e9f}, hi{-1e9f, -1e9f, -1e9f};
    for (const auto& v : mesh->vertices)
      for (int a = 0; a < 3; ++a) {
        lo[a] = std::min(lo[a], v[a]);
        hi[a] = std::max(hi[a], v[a]);
      }
    EXPECT_NEAR(hi[0] - lo[0], e.width, 1e-4) << e.name;
    EXPECT_NEAR(hi[1] - lo[1], e.height, 1e-4) << e.name;
    EXPECT_NEAR(hi[2] - lo[2], e.depth, 1e-4) << e.name;
    EXPECT_NEAR(lo[1], 0.0, 1e-5);
    EXPECT_NEAR(lo[0] + hi[0], 0.0, 1e-4);
    EXPECT_NEAR(lo[2] + hi[2], 0.0, 1e-4);
    ++checked;
  }
  EXPECT_EQ(checked, 3);
}

// Every model of the Debian 12 catalogs (and of Sweet Home 3D's default catalog) loads (OBJ + MTL through tinyobjloader, textures):
// triangles with finite vertices in the catalog box, materials in range, and the Reallusion
// figures' "Material#25"-style names resolve to their textured materials.
TEST_F(SynthTest, EveryCatalogModelLoads) {
  std::vector<std::string> archives;
  for (const auto& de : fs::directory_iterator(kFurnitureDir))
    if (de.path().extension() == ".sh3f") archives.push_back(de.path().string());
  archives.push_back(kDefaultCatalog);
  size_t entries = 0, textured_reallusion = 0, light_sources = 0;
  for (const std::string& archive : archives)
    for (const CatalogEntry& e : read_catalog(archive)) {
      ++entries;
      // Sweet Home 3D's light sources are line drawings of a sphere (`l` statements only).
      if (e.model == "com/eteks/sweethome3d/io/resources/lightSource.obj") {
        EXPECT_NE(test::input_error_of([&] { load_furniture_mesh(e); }).find("model has no faces"), std::string::npos);
        ++light_sources;
        continue;
      }
      const FurnitureMesh m = load_furniture_mesh(e);
      ASSERT_GT(m.num_triangles(), 0u) << archive << " #" << e.index;
      ASSERT_EQ(m.vertices.size(), 3 * m.num_triangles());
      for (const auto& v : m.vertices)
        for (int a = 0; a < 3; ++a) ASSERT_TRUE(std::isfinite(v[a])) << archive << " #" << e.index;
      for (int32_t k : m.material) ASSERT_LT(static_cast<size_t>(k), m.materials.size());
      if (e.model == "reallusion/holdingFemale03/holdingFemale03.obj")
        for (const auto& mat : m.materials) textured_reallusion += mat.texture != nullptr;
    }
  EXPECT_EQ(entries, 820u + 100u) << "sweethome3d-furniture of Debian 12 has 820 models, sweethome3d's jar 100";
  EXPECT_EQ(textured_reallusion, 3u);
  EXPECT_EQ(light_sources, 8u);
}

TEST_F(SynthTest, PointTriangleDistanceMatchesDenseSampling) {
  std::mt19937 rng(0);
  std::uniform_real_distribution<double> u(-1, 1);
  for (int trial = 0; trial < 50; ++trial) {
    const Vec3 a{u(rng), u(rng), u(rng)}, b{u(rng), u(rng), u(rng)}, c{u(rng), u(rng), u(rng)};
    const Vec3 p{2 * u(rng), 2 * u(rng), 2 * u(rng)};
    double best = 1e9;
    const int n = 300;
    for (int i = 0; i <= n; ++i)
      for (int j = 0; i + j <= n; ++j) {
        const double s = static_cast<double>(i) / n, t = static_cast<double>(j) / n;
        Vec3 q;
        for (int k = 0; k < 3; ++k) q[k] = a[k] + s * (b[k] - a[k]) + t * (c[k] - a[k]);
        best = std::min(best, std::sqrt((p[0] - q[0]) * (p[0] - q[0]) + (p[1] - q[1]) * (p[1] - q[1]) +
                                        (p[2] - q[2]) * (p[2] - q[2])));
      }
    const double d = point_triangle_distance(p, a, b, c);
    EXPECT_LE(d, best + 1e-9);
    EXPECT_NEAR(d, best, 0.01);
  }
}

// Triangles with coincident corners (zero area) are their segments: finite distances in every
// Voronoi region (a zero edge once made 0/0 = NaN in the geometry of synth-1-00033/0001).
TEST_F(SynthTest, PointTriangleDistanceOfDegenerateTriangles) {
  const Vec3 a{0, 0, 0}, b{1, 0, 0};
  auto segment = [](const Vec3& p, const Vec3& s0, const Vec3& s1) {
    double t = 0, ee = 0;
    for (int k = 0; k < 3; ++k) {
      t += (p[k] - s0[k]) * (s1[k] - s0[k]);
      ee += (s1[k] - s0[k]) * (s1[k] - s0[k]);
    }
    t = ee > 0 ? std::clamp(t / ee, 0.0, 1.0) : 0.0;
    double d = 0;
    for (int k = 0; k < 3; ++k) d += std::pow(p[k] - s0[k] - t * (s1[k] - s0[k]), 2);
    return std::sqrt(d);
  };
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-2, 2);
  for (int trial = 0; trial < 200; ++trial) {
    const Vec3 p{u(rng), u(rng), u(rng)};
    const double want = segment(p, a, b);
    for (const auto& [x, y, z] : {std::array<Vec3, 3>{a, a, b}, std::array<Vec3, 3>{a, b, b},
                                  std::array<Vec3, 3>{a, b, a}, std::array<Vec3, 3>{b, a, a}}) {
      const double d = point_triangle_distance(p, x, y, z);
      ASSERT_TRUE(std::isfinite(d)) << trial;
      EXPECT_NEAR(d, want, 1e-12);
    }
    EXPECT_NEAR(point_triangle_distance(p, a, a, a), segment(p, a, a), 1e-12);
    // Collinear corners are their outer segment too.
    EXPECT_NEAR(point_triangle_distance(p, a, {0.5, 0, 0}, b), want, 1e-12);
  }
}

TEST_F(SynthTest, BvhAgreesWithBruteForce) {
  std::mt19937 rng(1);
  std::uniform_real_distribution<float> u(-1, 1);
  TriangleScene s;
  s.add_material({});
  for (int i = 0; i < 500; ++i) {
    const std::array<float, 3> c{3 * u(rng), 3 * u(rng), 3 * u(rng)};
    s.add_triangle({c[0] + 0.3f * u(rng), c[1] + 0.3f * u(rng), c[2] + 0.3f * u(rng)},
                   {c[0] + 0.3f * u(rng), c[1] + 0.3f * u(rng), c[2] + 0.3f * u(rng)},
                   {c[0] + 0.3f * u(rng), c[1] + 0.3f * u(rng), c[2] + 0.3f * u(rng)}, 0, 1, 1);
  }
  const TriangleBvh bvh(s);
  int hits = 0;
  for (int r = 0; r < 500; ++r) {
    const std::array<float, 3> o{5 * u(rng), 5 * u(rng), 5 * u(rng)};
    const std::array<float, 3> d{-o[0] + u(rng), -o[1] + u(rng), -o[2] + u(rng)};
    TriangleScene one;
    float best = 1e30f;
    int32_t best_tri = -1;
    for (size_t t = 0; t < s.num_triangles(); ++t) {
      one.vertices.assign(s.vertices.begin() + static_cast<long>(t * 3), s.vertices.begin() + static_cast<long>(t * 3 + 3));
      one.material = {0};
      one.semantic = {1};
      one.instance = {1};
      one.uvs.assign(3, {0, 0});
      const TriangleHit h = TriangleBvh(one).intersect(o, d, 1e-4f, 1e30f);
      if (h.triangle >= 0 && h.t < best) {
        best = h.t;
        best_tri = static_cast<int32_t>(t);
      }
    }
    const TriangleHit h = bvh.intersect(o, d, 1e-4f, 1e30f);
    EXPECT_EQ(h.triangle, best_tri);
    if (best_tri >= 0) {
      EXPECT_FLOAT_EQ(h.t, best);
      EXPECT_TRUE(bvh.occluded(o, d, 1e-4f, best * 1.001f));
      ++hits;
    }
    EXPECT_FALSE(bvh.occluded(o, d, 1e-4f, (best_tri >= 0 ? best : 1e30f) * 0.999f));
  }
  EXPECT_GT(hits, 50);
}

TEST_F(SynthTest, PlaneDepthAndDistancesAreAnalytic) {
  // A large floor 0.75 m below a camera looking horizontally (+z): depth and distances known.
  TriangleScene s;
  s.add_material({});
  const float L = 40;
  s.add_triangle({-L, 0, -L}, {L, 0, -L}, {L, 0, L}, 0, kFloor, 0);
  s.add_triangle({-L, 0, -L}, {L, 0, L}, {-L, 0, L}, 0, kFloor, 0);
  const TriangleBvh bvh(s);
  const geometry::Mat4 c2w = look_transform({0, 0.75, 0}, 0.0, 0.0);
  const geometry::Intrinsics k = geometry::Intrinsics::front3d();
  const BoxView view = render_triangle_view(s, bvh, k, c2w, 2);
  for (int v = 0; v < k.height; ++v)
    for (int u = 0; u < k.width; ++u) {
      const float d = view.depth.at(v, u);
      if (v <= k.cy) {
        EXPECT_EQ(d, 0.0f);
      } else if (0.75 * k.fy / (v - k.cy) < 30.0) {  // rows that see the 40 m floor
        EXPECT_NEAR(d, 0.75 * k.fy / (v - k.cy), 1e-4 * d) << u << "," << v;
        EXPECT_EQ(view.segmap[(static_cast<size_t>(v) * k.width + u) * 2], static_cast<uint32_t>(kFloor));
      }
    }
  geometry::FrustumGridOptions go;
  go.intrinsics = k.rescaled(160, 120);
  const geometry::FrustumGrid grid(go);
  VolumeOptions vo;
  vo.threads = 2;
  const BoxVolumes vol = compute_triangle_volumes(s, grid, c2w, vo);
  const auto& dims = grid.grid_dims();
  int64_t checked = 0, surface = 0;
  for (int64_t x = 0; x < dims[0]; x += 3)
    for (int64_t y = 0; y < dims[1]; ++y)
      for (int64_t z = 0; z < dims[2]; z += 3) {
        const size_t i = static_cast<size_t>(grid.flat_index({x, y, z}));
        if (!vol.frustum[i]) {
          EXPECT_EQ(vol.distance[i], 12.0f);
          EXPECT_EQ(vol.weighting[i], 0);
          continue;
        }
        const Vec3 cam = grid.grid_to_camera({static_cast<double>(x), static_cast<double>(y), static_cast<double>(z)});
        // Camera y is down: the floor is at camera y = 0.75.
        const double expected = std::min(std::abs(0.75 - cam[1]) / grid.voxel_size(), 12.0);
        EXPECT_NEAR(vol.distance[i], expected, 1e-3) << x << "," << y << "," << z;
        if (expected < 1) {
          EXPECT_EQ(vol.semantic[i], kFloor);
          ++surface;
        }
        ++checked;
      }
  EXPECT_GT(checked, 100000);
  EXPECT_GT(surface, 1000);
}

TEST_F(SynthTest, RoomsAreFurnishedWithoutOverlapAndEveryClassAppears) {
  const FurnitureLibrary& lib = library();
  SynthOptions opt;
  std::array<int, 10> seen{};
  for (int64_t r = 0; r < 60; ++r) {
    const FurnitureRoom room = generate_room(lib, opt, 5, r, ModelSplit::kShared, false);
    ASSERT_GE(room.objects.size(), 1u);
    EXPECT_LE(static_cast<int>(room.objects.size()), opt.max_objects);
    EXPECT_GE(room.height, opt.min_room_height);
    EXPECT_LE(room.height, opt.max_room_height);
    for (size_t i = 0; i < room.objects.size(); ++i) {
      const PlacedObject& a = room.objects[i];
      seen[static_cast<size_t>(a.semantic)]++;
      EXPECT_EQ(a.instance, i + 1);
      // Footprint corners inside the room.
      const double c = std::cos(a.yaw), s = std::sin(a.yaw);
      for (double sx : {-1.0, 1.0})
        for (double sz : {-1.0, 1.0}) {
          const double lx = sx * a.width / 2, lz = sz * a.depth / 2;
          EXPECT_TRUE(room.contains(a.x + c * lx + s * lz, a.z - s * lx + c * lz)) << "room " << r << " object " << i;
        }
      // No two objects' boxes overlap: sample points of a's box must lie outside b's box
      // (or touch its top, for lamps standing on tables).
      for (size_t j = i + 1; j < room.objects.size(); ++j) {
        const PlacedObject& b = room.objects[j];
        const double cb = std::cos(b.yaw), sb = std::sin(b.yaw);
        for (double fx = -0.45; fx <= 0.46; fx += 0.15)
          for (double fz = -0.45; fz <= 0.46; fz += 0.15) {
            const double px = a.x + c * fx * a.width + s * fz * a.depth, pz = a.z - s * fx * a.width + c * fz * a.depth;
            const double dx = px - b.x, dz = pz - b.z;
            const bool inside_b = std::abs(cb * dx - sb * dz) < b.width / 2 && std::abs(sb * dx + cb * dz) < b.depth / 2;
            const bool vertical = a.elevation < b.elevation + b.height - 1e-6 && b.elevation < a.elevation + a.height - 1e-6;
            EXPECT_FALSE(inside_b && vertical) << "room " << r << " objects " << i << " and " << j;
          }
      }
    }
  }
  for (int32_t cls = 1; cls <= 9; ++cls) EXPECT_GT(seen[static_cast<size_t>(cls)], 0) << class_name(cls);
}

TEST_F(SynthTest, DatasetIsReadableConsistentAndReproducible) {
  const FurnitureLibrary& lib = library();
  SynthOptions opt;
  opt.views_per_room = 2;
  opt.view_attempts = 2;
  opt.threads = 1;
  // Find a room with a kept view among the first few (most rooms keep several).
  const std::string a = root_ + "/a", b = root_ + "/b";
  const SynthStats st = generate_rooms(a, lib, opt, 3, 0, 2);
  write_file_lists(a, opt, 3, 2);
  ASSERT_GE(st.views_kept, 1);
  EXPECT_EQ(st.rooms, 2);
  EXPECT_EQ(st.views_kept + st.views_dropped, 2 * opt.views_per_room);
  // A slot is dropped only after all its attempts failed; a kept slot stopped at the first pass.
  int64_t rejected = 0;
  for (int64_t r = 0; r < 2; ++r)
    for (int v = 0; v < opt.views_per_room; ++v) {
      char id[16];
      std::snprintf(id, sizeof(id), "%04d", v);
      const auto bytes = read_file_bytes(a + "/" + room_folder(3, r) + "/view_" + id + ".json");
      const auto j = nlohmann::json::parse(std::string(bytes.begin(), bytes.end()));
      const int64_t n = j.contains("rejected") ? static_cast<int64_t>(j["rejected"].size()) : 0;
      rejected += n;
      if (j["kept"].get<bool>()) EXPECT_LT(n, opt.view_attempts);
      else EXPECT_EQ(n, opt.view_attempts);
    }
  int64_t counted = 0;
  for (const auto& [why, n] : st.dropped) counted += n;
  EXPECT_EQ(counted, rejected);
  // room.json: the room's split and model set, each object's licence, the path tracer's lights.
  for (int64_t r = 0; r < 2; ++r) {
    const auto bytes = read_file_bytes(a + "/" + room_folder(3, r) + "/room.json");
    const auto j = nlohmann::json::parse(std::string(bytes.begin(), bytes.end()));
    const RoomSplit split = room_split(3, r, opt);
    EXPECT_EQ(j["split"], room_split_name(split));
    EXPECT_EQ(j["models"], split == RoomSplit::kUnseenModels ? "held_out" : "shared");
    ASSERT_TRUE(j.contains("lights"));
    EXPECT_GE(j["lights"].size(), 1u);
    for (const auto& o : j["objects"]) EXPECT_FALSE(o["license"].get<std::string>().empty());
  }
  // Same seed, two threads, two shards in roots of their own joined by merge_shards: same bytes.
  opt.threads = 2;
  const std::string shard0 = root_ + "/shard0", shard1 = root_ + "/shard1";
  generate_rooms(shard1, lib, opt, 3, 1, 2);
  generate_rooms(shard0, lib, opt, 3, 0, 1);
  {
    // Refused before anything moves: a room in two shards, a room in none, an unfinished view.
    const std::string dup = root_ + "/dup";
    fs::create_directories(dup);
    fs::copy(shard0 + "/" + room_folder(3, 0), dup + "/" + room_folder(3, 0), fs::copy_options::recursive);
    const std::string e1 = test::input_error_of([&] { merge_shards({shard0, shard1, dup}, b, opt, 3, 2); });
    EXPECT_NE(e1.find(room_folder(3, 0) + " is in both " + shard0 + " and " + dup + " (overlapping shards)"),
              std::string::npos) << e1;
    const std::string e2 = test::input_error_of([&] { merge_shards({shard1}, b, opt, 3, 2); });
    EXPECT_NE(e2.find("1 of 2 rooms are in no shard (first: " + room_folder(3, 0) + ")"), std::string::npos) << e2;
    fs::remove(dup + "/" + room_folder(3, 0) + "/view_0001.json");
    const std::string e3 = test::input_error_of([&] { merge_shards({dup, shard1}, b, opt, 3, 2); });
    EXPECT_NE(e3.find(room_folder(3, 0) + ": view 0001 is not finished"), std::string::npos) << e3;
    EXPECT_FALSE(fs::exists(b));
    fs::remove_all(dup);
  }
  EXPECT_EQ(merge_shards({shard0, shard1}, b, opt, 3, 2), 2);
  EXPECT_FALSE(fs::exists(shard0 + "/" + room_folder(3, 0)));
  int64_t compared = 0;
  for (const auto& e : fs::recursive_directory_iterator(a)) {
    if (!e.is_regular_file()) continue;
    const std::string rel = fs::relative(e.path(), a).string();
    ASSERT_TRUE(fs::exists(b + "/" + rel)) << rel;
    EXPECT_EQ(read_file_bytes(e.path().string()), read_file_bytes(b + "/" + rel)) << rel;
    ++compared;
  }
  EXPECT_GT(compared, 10);
  // Resume: a second run skips every view and reports the same statistics.
  const SynthStats again = generate_rooms(a, lib, opt, 3, 0, 2);
  EXPECT_EQ(again.views_kept, st.views_kept);
  EXPECT_EQ(again.voxels, st.voxels);

  std::vector<std::string> names;
  for (const char* list : {"train", "val", "test", "test_unseen_models"})
    for (const auto& n : data::read_file_list(a + "/" + list + "_list_3d.txt")) names.push_back(n);
  ASSERT_EQ(static_cast<int64_t>(names.size()), st.views_kept);
  data::DatasetOptions dopt;
  const data::Dataset ds(a, names, dopt);
  for (size_t i = 0; i < ds.size(); ++i) {
    const auto report = data::inspect_sample(ds, i, root_ + "/inspect");
    EXPECT_GE(report["backprojection_hit_rate"].get<double>(), 0.95) << ds.name(i);
    const data::Sample s = ds.load(i);
    ASSERT_GE(s.instances2d.size(), 1u);
    // 2D and 3D instance ids agree: each 2D instance's back-projected pixels land on voxels of
    // the same id (where they land on an instance voxel at all).
    const auto grid_opts = [&] {
      geometry::FrustumGridOptions g = dopt.grid;
      g.intrinsics = s.depth_intrinsics;
      return g;
    }();
    const geometry::FrustumGrid grid(grid_opts);
    const torch::Tensor depth = s.depth.contiguous();
    const auto pixels = geometry::backproject_depth(grid, depth.data_ptr<float>(), static_cast<int>(depth.size(1)),
                                                    static_cast<int>(depth.size(0)));
    const torch::Tensor masks = s.instance_masks2d;  // [K, H, W] at image size
    const torch::Tensor inst3d = s.instance3d.reshape({-1});
    const uint8_t* i3 = inst3d.data_ptr<uint8_t>();
    int64_t agree = 0, total = 0;
    const int64_t H = masks.size(1), W = masks.size(2);
    for (const auto& p : pixels) {
      if (!grid.in_bounds(p.voxel)) continue;
      const uint8_t v = i3[grid.flat_index(p.voxel)];
      if (v == 0) continue;
      // Pixel (u, v) at depth resolution -> image pixel (nearest).
      const int64_t x = std::min<int64_t>(W - 1, p.u * W / depth.size(1)), y = std::min<int64_t>(H - 1, p.v * H / depth.size(0));
      for (size_t k = 0; k < s.instances2d.size(); ++k)
        if (masks[static_cast<int64_t>(k)][y][x].item<bool>()) {
          ++total;
          agree += v == s.instances2d[k].id;
        }
    }
    ASSERT_GT(total, 100);
    EXPECT_GT(static_cast<double>(agree) / total, 0.95) << ds.name(i);
  }
  write_contact_sheet(a, names, root_ + "/sheet.png", 4);
  const io::Image8 sheet = io::read_image_rgb8(root_ + "/sheet.png");
  EXPECT_EQ(sheet.width, 4 * 320 + 6);
  EXPECT_EQ(sheet.height, static_cast<int>(std::min<size_t>(4, names.size())) * 242);
}

TEST_F(SynthTest, ShippedFurnitureSampleLandsOnSurfaceVoxels) {
  const std::string root = std::string(P3D_SOURCE_DIR) + "/data/samples/front3d-furniture";
  const data::Dataset ds(root, "train_list_3d.txt", data::DatasetOptions{});
  ASSERT_EQ(ds.size(), 1u);
  const data::Sample s = ds.load(0);
  // The view sees a wall 7.7 m away: pixels beyond the frustum's 6 m cannot land in the grid, so
  // the hit rate is taken over the pixels whose depth lies in the frustum's range.
  geometry::FrustumGridOptions go = ds.options().grid;
  go.intrinsics = s.depth_intrinsics;
  const geometry::FrustumGrid grid(go);
  const torch::Tensor depth = s.depth.contiguous();
  const auto pixels = geometry::backproject_depth(grid, depth.data_ptr<float>(), static_cast<int>(depth.size(1)),
                                                  static_cast<int>(depth.size(0)));
  const auto dist = s.distance.accessor<float, 3>();
  int64_t hits = 0, in_range = 0;
  for (const auto& px : pixels) {
    if (px.camera[2] < go.depth_min || px.camera[2] > go.depth_max) continue;
    ++in_range;
    hits += grid.in_bounds(px.voxel) && std::abs(dist[px.voxel[0]][px.voxel[1]][px.voxel[2]]) < 1.0f;
  }
  ASSERT_GT(in_range, 10000);
  EXPECT_GE(static_cast<double>(hits) / static_cast<double>(in_range), 0.95);
  EXPECT_GE(s.instances2d.size(), 3u);
  // Every 2D instance has surface voxels with its id in 3D.
  for (const auto& inst : s.instances2d)
    EXPECT_GT((s.instance3d == inst.id).sum().item<int64_t>(), 100) << inst.stored_id;
}

// The shipped bedroom sample (the demo photo and the shipped 3D model's test) is what today's
// generator makes for room 0 of seed 7 (make sample-bedroom): every file, byte for byte, so a
// generator change that alters it is seen, and the sample and the model's measured numbers are
// then made again together.
TEST_F(SynthTest, ShippedBedroomSampleIsTodaysGeneratorOutput) {
  const std::string shipped = std::string(P3D_SOURCE_DIR) + "/data/samples/front3d-bedroom";
  SynthOptions opt;
  opt.views_per_room = 2;
  opt.threads = 2;
  const SynthStats st = generate_rooms(root_, library(), opt, 7, 0, 1);
  EXPECT_EQ(st.views_kept, 2);
  EXPECT_EQ(write_file_lists(root_, opt, 7, 1), 1);
  int64_t compared = 0;
  for (const auto& e : fs::recursive_directory_iterator(shipped)) {
    const std::string rel = fs::relative(e.path(), shipped).string();
    if (!e.is_regular_file() || rel == "contact_sheet.png") continue;  // the CLI's picture of the views
    ASSERT_TRUE(fs::exists(root_ + "/" + rel)) << rel;
    EXPECT_EQ(read_file_bytes(e.path().string()), read_file_bytes(root_ + "/" + rel)) << rel;
    ++compared;
  }
  // 2 views x 8 files (rgb, depth, geometry, segmap, segmentation, weighting, campose, view json),
  // room.json, frustum_mask.npz and the four lists.
  EXPECT_EQ(compared, 22);
}
