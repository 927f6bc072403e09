// SPDX-License-Identifier: MIT
// `panoptic3d reconstruct` as a user meets it (every file of a photo, a folder with a corrupt
// photo, intrinsics of another photo size, the prediction read back by `evaluate`, the summary's
// objects against the meshes), on a small untrained 3D stage behind the shipped 2D model; and
// the "w/o 3D" back-projection baseline against a hand-computed case.
#include <gtest/gtest.h>
#include <torch/types.h>
#include <torch/utils.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <regex>
#include <set>
#include <sstream>

#include <unistd.h>

#include "core/atomic_file.h"
#include "core/config.h"
#include "eval/prediction.h"
#include "io/image.h"
#include "io/ply.h"
#include "model2d/model2d.h"
#include "reconstruct/model_file.h"
#include "reconstruct/photo.h"
#include "reconstruct/reconstruct.h"
#include "test_models.h"
#include "test_grids.h"
#include "test_util.h"

using namespace p3d;
namespace fs = std::filesystem;

namespace {

const std::string kSampleRoot = std::string(P3D_SAMPLES_DIR) + "/front3d-furniture";
const std::string kPhoto = kSampleRoot + "/synth-4-00000/rgb_0000.png";
const char* kFiles[] = {"mesh_panoptic.ply", "mesh_semantic.ply", "mesh_instance.ply", "prediction.npz",
                        "depth.exr",         "depth.png",         "overlay.png",       "summary.json",
                        "input.png",         "camera.json",       "viewer.html"};

/// This process's scratch folder, removed at exit: ctest runs every test in a process of its own,
/// two at a time, so fixed names would let one test delete another's files.
const std::string& scratch_root() {
  struct Root {
    std::string path = ::testing::TempDir() + "/p3d_reconstruct_" + std::to_string(::getpid());
    ~Root() {
      std::error_code ec;
      fs::remove_all(path, ec);
    }
  };
  static const Root root;
  return root.path;
}

std::string fresh_dir(const std::string& name) {
  const std::string d = scratch_root() + "/" + name;
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

nlohmann::json read_json(const std::string& path) { return nlohmann::json::parse(std::ifstream(path)); }

/// The shipped 2D model with an untrained tiny 3D stage (seeded), as a panoptic model file.
std::string tiny_model_file() {
  static const std::string path = [] {
    const std::string dir = fresh_dir("model");
    const Config config = Config::from_json(test::tiny_model_config(), "tiny");
    reconstruct::PanopticModel m;
    nlohmann::json config2d;
    m.model2d = model2d::load_model2d(test::kShippedModel2d, &config2d);
    m.config = config.json();
    m.config["model2d"] = config2d["model2d"];
    // The shipped 2D model's detections on this photo score 0.32-0.39 (predict-2d): lifted at
    // 0.3 rather than the config's 0.5, so the instance checks below have objects to check.
    m.config["model3d"]["lift_score_threshold"] = 0.3;
    torch::manual_seed(7);
    m.model3d = model3d::Model3d(model3d::Model3dOptions::from_config(config));
    reconstruct::save_panoptic_model(m, dir + "/tiny.pt", torch::kHalf);
    return dir + "/tiny.pt";
  }();
  return path;
}

/// A folder with the shipped photo and a corrupt one, reconstructed once for the suite.
class ReconstructFolder : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    const std::string photos = fresh_dir("photos");
    fs::copy_file(kPhoto, photos + "/room.png");
    std::ofstream(photos + "/broken.png") << "\x89PNG\r\n\x1a\n this is not a PNG body";
    out_ = fresh_dir("out");
    result_ = test::run_cli("reconstruct " + photos + " --model " + tiny_model_file() + " --out " + out_);
  }
  static std::string out_;
  static test::RunResult result_;
};
std::string ReconstructFolder::out_;
test::RunResult ReconstructFolder::result_;

}  // namespace

TEST_F(ReconstructFolder, ACorruptPhotoIsNamedOnOneLineAndTheOthersAreStillDone) {
  EXPECT_EQ(result_.exit_code, 2) << result_.output;
  int error_lines = 0;
  std::istringstream lines(result_.output);
  for (std::string line; std::getline(lines, line);)
    if (line.find("error") != std::string::npos) {
      ++error_lines;
      EXPECT_NE(line.find("panoptic3d: error: "), std::string::npos) << line;
      EXPECT_NE(line.find("broken.png"), std::string::npos) << line;
    }
  EXPECT_EQ(error_lines, 1) << result_.output;
  EXPECT_NE(result_.output.find("no intrinsics given; each photo's from its Exif 35 mm equivalent focal length where it "
                                "has one, else the 3D-Front camera"),
            std::string::npos)
      << result_.output;
  // Nothing of the broken photo, no temporary folder left behind; the good one complete.
  std::set<std::string> entries;
  for (const auto& e : fs::directory_iterator(out_)) entries.insert(e.path().filename().string());
  EXPECT_EQ(entries, std::set<std::string>{"room"});
}

TEST_F(ReconstructFolder, WritesEveryFileOfThePhoto) {
  for (const char* f : kFiles) {
    const fs::path p = fs::path(out_) / "room" / f;
    ASSERT_TRUE(fs::is_regular_file(p)) << p;
    EXPECT_GT(fs::file_size(p), 0u) << p;
  }
  const nlohmann::json s = read_json(out_ + "/room/summary.json");
  for (const char* stage : {"2d", "lifting", "3d", "fusion", "mesh"}) EXPECT_TRUE(s["seconds"].contains(stage)) << stage;
  EXPECT_EQ(s["grid"]["dims"], nlohmann::json({64, 64, 64}));  // the tiny model's grid_factor 4
  EXPECT_NEAR(s["grid"]["voxel_size"].get<double>(), 0.12, 1e-9);
  EXPECT_FALSE(s["resized"].get<bool>());
  // The viewer is titled by the result's name, not by the temporary folder it was written in.
  std::stringstream html;
  html << std::ifstream(out_ + "/room/viewer.html").rdbuf();
  EXPECT_NE(html.str().find("<title>room — panoptic3d viewer</title>"), std::string::npos);
  EXPECT_EQ(html.str().find(".tmp."), std::string::npos);
  // The line per photo: what was found, where it went, its time and the process's peak memory.
  EXPECT_TRUE(std::regex_search(result_.output, std::regex("room\\.png: [0-9]+ objects, [0-9]+ triangles -> .*/room "
                                                           "\\([0-9]+\\.[0-9]{2} s with the files, peak memory [1-9][0-9]* MB\\)\n")))
      << result_.output;
  EXPECT_NE(result_.output.find("tensor threads"), std::string::npos) << result_.output;
}

// Every object of the summary is an instance of the prediction with the stated voxel count and
// class, and every instance id on the meshes' vertices is an object of the summary.
TEST_F(ReconstructFolder, SummaryObjectsAreThePredictionsAndTheMeshesInstances) {
  const std::string dir = out_ + "/room";
  const nlohmann::json s = read_json(dir + "/summary.json");
  const eval::PanopticVolume v = eval::read_prediction(dir + "/prediction.npz", {64, 64, 64});
  // The shipped 2D model detects objects on this photo, and the untrained instance heads' argmax
  // lands on lifted channels somewhere: the check below is not vacuous.
  ASSERT_FALSE(s["objects"].empty()) << s.dump();
  std::map<int32_t, int32_t> objects;
  for (const auto& o : s["objects"]) {
    const int32_t id = o["id"].get<int32_t>(), cls = o["class"].get<int32_t>();
    objects[id] = cls;
    const torch::Tensor mask = v.instance.eq(id);
    EXPECT_EQ(mask.sum().item<int64_t>(), o["voxels"].get<int64_t>()) << id;
    EXPECT_TRUE(v.semantic.masked_select(mask).eq(cls).all().item<bool>()) << id;
    for (int a = 0; a < 3; ++a) EXPECT_LT(o["box_min"][a].get<double>(), o["box_max"][a].get<double>());
  }
  // No instance in the volume that the summary leaves out.
  const torch::Tensor ids = std::get<0>(at::_unique(v.instance.flatten()));
  for (int64_t i = 0; i < ids.size(0); ++i) {
    const int32_t id = ids[i].item<int32_t>();
    if (id != 0) EXPECT_TRUE(objects.count(id)) << id;
  }
  for (const char* mesh : {"mesh_panoptic.ply", "mesh_instance.ply", "mesh_semantic.ply"}) {
    const io::Mesh m = io::read_ply(dir + "/" + mesh);
    ASSERT_EQ(m.instance.size(), m.positions.size()) << mesh;
    EXPECT_FALSE(m.faces.empty()) << mesh;
    for (size_t i = 0; i < m.instance.size(); ++i) {
      if (m.instance[i] == 0) continue;
      ASSERT_TRUE(objects.count(m.instance[i])) << mesh << ": vertex " << i << " id " << m.instance[i];
      EXPECT_EQ(m.semantic[i], objects[m.instance[i]]) << mesh << ": vertex " << i;
    }
  }
}

// The library's photo API (what a program embedding the method calls) gives what the command
// wrote: the same objects, boxes and mesh.
TEST_F(ReconstructFolder, ThePhotoApiGivesTheObjectsAndMeshTheCommandWrote) {
  const nlohmann::json s = read_json(out_ + "/room/summary.json");
  reconstruct::PhotoReconstructor engine = reconstruct::PhotoReconstructor::from_file(tiny_model_file());
  const auto result = engine.run(io::read_photo_rgb8(kPhoto), std::nullopt, "room.png");
  EXPECT_EQ(result.photo.rgb.sizes(), (std::vector<int64_t>{240, 320, 3}));
  EXPECT_FALSE(result.photo.crop.cropped);
  EXPECT_NEAR(result.photo.intrinsics.fx, 277.1281435, 1e-6);
  EXPECT_EQ(result.grid.grid_dims(), (std::array<int64_t, 3>{64, 64, 64}));
  EXPECT_EQ(result.reconstruction.mesh.faces.size(), s["triangles"].get<size_t>());
  ASSERT_EQ(result.objects.size(), s["objects"].size());
  ASSERT_FALSE(result.objects.empty());
  for (size_t i = 0; i < result.objects.size(); ++i) {
    const reconstruct::Object3d& o = result.objects[i];
    const nlohmann::json& j = s["objects"][i];
    EXPECT_EQ(o.id, j["id"].get<int32_t>());
    EXPECT_EQ(o.semantic_class, j["class"].get<int32_t>());
    EXPECT_EQ(o.name, j["name"].get<std::string>());
    EXPECT_EQ(o.voxels, j["voxels"].get<int64_t>());
    EXPECT_EQ(o.detection, j.value("detection", int64_t{-1}));
    ASSERT_TRUE(o.has_box);
    for (int a = 0; a < 3; ++a) {
      EXPECT_NEAR(o.box_min[static_cast<size_t>(a)], j["box_min"][a].get<double>(), 1e-9);
      EXPECT_NEAR(o.box_max[static_cast<size_t>(a)], j["box_max"][a].get<double>(), 1e-9);
    }
  }
  // A photo too small for the model is refused with its name.
  EXPECT_NE(test::input_error_of([&] { engine.run(io::Image8(6, 40, 3), std::nullopt, "tiny.png"); })
                .find("tiny.png: the photo is 6x40 pixels, too small"),
            std::string::npos);
}

// Inference settings of a trained model changed without retraining: the live modules and the
// recorded config follow; network and training settings, malformed settings and values the
// config refuses are one-line errors naming the setting; export-3d writes them into a model file.
TEST(InferenceSettings, ChangeTheLiveModelAndItsConfigAndRefuseTheRest) {
  reconstruct::PanopticModel m = reconstruct::load_panoptic_model(tiny_model_file());
  ASSERT_TRUE(m.model3d->options.instance_class_from_detection);
  reconstruct::apply_inference_settings(m, {"model3d.prune_threshold=0.7", "model3d.instance_class=majority",
                                            "model2d.detection.max_detections=3", "model3d.lift_score_threshold=0.25",
                                            "model2d.detection.detection_nms=0.6", "model2d.detection.class_agnostic_nms=true",
                                            "model3d.thing_label_distance=0.35"});
  EXPECT_DOUBLE_EQ(m.model3d->options.prune_threshold, 0.7);
  EXPECT_DOUBLE_EQ(m.model3d->options.thing_label_distance, 0.35);
  EXPECT_EQ(m.config["model3d"]["thing_label_distance"], 0.35);
  EXPECT_DOUBLE_EQ(m.model2d->detection->options.detection_nms, 0.6);
  EXPECT_TRUE(m.model2d->detection->options.class_agnostic_nms);
  EXPECT_EQ(m.config["model2d"]["detection"]["class_agnostic_nms"], true);
  EXPECT_FALSE(m.model3d->options.instance_class_from_detection);
  EXPECT_DOUBLE_EQ(m.model3d->options.lift_score_threshold, 0.25);
  EXPECT_EQ(m.model2d->detection->options.max_detections, 3);
  EXPECT_EQ(m.config["model3d"]["prune_threshold"], 0.7);
  EXPECT_EQ(m.config["model3d"]["instance_class"], "majority");
  EXPECT_EQ(m.config["model2d"]["detection"]["max_detections"], 3);
  const auto error = [&](const std::string& setting) {
    return test::input_error_of([&] { reconstruct::apply_inference_settings(m, {setting}); });
  };
  EXPECT_NE(error("model3d.levels=2").find("model3d.levels is not an inference setting"), std::string::npos);
  EXPECT_NE(error("model3d.prune_threshold").find("expected KEY=VALUE"), std::string::npos);
  EXPECT_NE(error("model3d.prune_threshold=abc").find("'model3d.prune_threshold' must be a number"), std::string::npos);
  EXPECT_NE(error("model3d.prune_threshold=1.5").find("a threshold in [0, 1]"), std::string::npos);
  EXPECT_NE(error("model3d.instance_class=largest").find("must be \"majority\" or \"detection\""), std::string::npos);
  EXPECT_NE(error("model2d.detection.max_detections=0").find("at least one detection"), std::string::npos);
  EXPECT_NE(error("model2d.detection.detection_nms=2").find("a threshold in [0, 1]"), std::string::npos);
  EXPECT_NE(error("model2d.detection.class_agnostic_nms=maybe").find("class_agnostic_nms"), std::string::npos);
  EXPECT_NE(error("model3d.thing_label_distance=-1").find("thing_label_distance must be >= 0"), std::string::npos);
  EXPECT_DOUBLE_EQ(m.model3d->options.prune_threshold, 0.7);  // a refused setting changes nothing
  // Through the command: the detections capped, the settings in the summary.
  const std::string dir = fresh_dir("settings");
  const test::RunResult r = test::run_cli("reconstruct " + kPhoto + " --model " + tiny_model_file() + " --out " + dir +
                                          " --set model2d.detection.max_detections=1");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json s = read_json(dir + "/rgb_0000/summary.json");
  EXPECT_LE(s["detections"].size(), 1u);
  EXPECT_EQ(s["settings"], nlohmann::json::array({"model2d.detection.max_detections=1"}));
  // export-3d --set writes a model whose config holds the setting as its own (the weights unchanged);
  // a refused setting writes nothing.
  const test::RunResult e = test::run_cli("export-3d --checkpoint " + tiny_model_file() + " --out " + dir +
                                          "/tuned.pt --set model3d.lift_score_threshold=0.35 --set model3d.prune_threshold=0.4");
  ASSERT_EQ(e.exit_code, 0) << e.output;
  reconstruct::PanopticModel tuned = reconstruct::load_panoptic_model(dir + "/tuned.pt");
  EXPECT_DOUBLE_EQ(tuned.model3d->options.lift_score_threshold, 0.35);
  EXPECT_DOUBLE_EQ(tuned.model3d->options.prune_threshold, 0.4);
  EXPECT_EQ(tuned.config["model3d"]["lift_score_threshold"], 0.35);
  const reconstruct::PanopticModel plain = reconstruct::load_panoptic_model(tiny_model_file());
  nlohmann::json expected = plain.config;
  expected["model3d"]["lift_score_threshold"] = 0.35;
  expected["model3d"]["prune_threshold"] = 0.4;
  EXPECT_EQ(tuned.config, expected);  // nothing else changed
  const auto p = plain.model3d->named_parameters(), q = tuned.model3d->named_parameters();
  ASSERT_EQ(p.size(), q.size());
  for (const auto& kv : p) EXPECT_TRUE(torch::equal(kv.value(), q[kv.key()])) << kv.key();
  const test::RunResult bad = test::run_cli("export-3d --checkpoint " + tiny_model_file() + " --out " + dir +
                                            "/bad.pt --set model3d.levels=2");
  EXPECT_NE(bad.exit_code, 0);
  EXPECT_NE(bad.output.find("model3d.levels is not an inference setting"), std::string::npos) << bad.output;
  EXPECT_FALSE(fs::exists(dir + "/bad.pt"));
}

TEST_F(ReconstructFolder, EvaluateReadsThePrediction) {
  const std::string pred = fresh_dir("pred");
  fs::create_directories(pred + "/synth-4-00000");
  fs::copy_file(out_ + "/room/prediction.npz", eval::prediction_path(pred, "synth-4-00000/0000"));
  std::ofstream(pred + "/list.txt") << "synth-4-00000/0000\n";
  const test::RunResult r = test::run_cli("evaluate --gt-root " + kSampleRoot + " --pred-root " + pred + " --list " +
                                          pred + "/list.txt --voxel-size 0.12 --json " + pred + "/result.json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json j = read_json(pred + "/result.json");
  EXPECT_EQ(j["num_images"].get<int64_t>(), 1);
  EXPECT_TRUE(j["missing_predictions"].empty()) << j["missing_predictions"].dump();
}

// The shipped photo with every pixel doubled: a 640x480 photo of the same room.
io::Image8 photo_at_640x480() {
  const io::Image8 small = io::read_image_rgb8(kPhoto);
  io::Image8 big(2 * small.width, 2 * small.height, 3);
  for (int y = 0; y < big.height; ++y)
    for (int x = 0; x < big.width; ++x)
      for (int c = 0; c < 3; ++c) big.at(y, x, c) = small.at(y / 2, x / 2, c);
  return big;
}

// A 640x480 photo: resized to the model's 320x240 with its intrinsics scaled to match
// (fx * 320/640, cx * 319/639); a wider camera or another aspect: cropped to the model's view.
TEST(Reconstruct, IntrinsicsOfA640x480PhotoAreScaledToTheModelInput) {
  const io::Image8 big = photo_at_640x480();
  const std::string dir = fresh_dir("big");
  io::write_png(dir + "/big.png", big);
  const double fx = 2 * 277.1281435, cx = 159.5 * 639.0 / 319.0, cy = 119.5 * 479.0 / 239.0;  // 319.5, 239.5
  const test::RunResult r =
      test::run_cli("reconstruct " + dir + "/big.png --model " + tiny_model_file() + " --out " + dir + "/out" +
                    " --intrinsics " + std::to_string(fx) + "," + std::to_string(fx) + "," + std::to_string(cx) + "," +
                    std::to_string(cy));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json k = read_json(dir + "/out/big/summary.json")["intrinsics"];
  EXPECT_TRUE(read_json(dir + "/out/big/summary.json")["resized"].get<bool>());
  EXPECT_EQ(k["width"].get<int>(), 320);
  EXPECT_EQ(k["height"].get<int>(), 240);
  EXPECT_NEAR(k["fx"].get<double>(), 277.1281435, 1e-4);
  EXPECT_NEAR(k["fy"].get<double>(), 277.1281435, 1e-4);
  EXPECT_NEAR(k["cx"].get<double>(), 159.5, 1e-4);
  EXPECT_NEAR(k["cy"].get<double>(), 119.5, 1e-4);
  EXPECT_FALSE(read_json(dir + "/out/big/summary.json")["crop"]["cropped"].get<bool>());
  // Half that focal length is twice the model's field of view: the central 320x240 pixels around
  // the principal point are what the model's camera sees (fx 138.56 * 640 / 320 = 277.13).
  const test::RunResult wide = test::run_cli("reconstruct " + dir + "/big.png --model " + tiny_model_file() +
                                             " --out " + dir + "/wide --intrinsics 277.1281435,277.1281435,319.5,239.5");
  ASSERT_EQ(wide.exit_code, 0) << wide.output;
  const nlohmann::json ws = read_json(dir + "/wide/big/summary.json");
  EXPECT_EQ(ws["crop"], nlohmann::json({{"x0", 160}, {"y0", 120}, {"width", 320}, {"height", 240}, {"cropped", true}}));
  EXPECT_FALSE(ws["resized"].get<bool>());
  EXPECT_NEAR(ws["intrinsics"]["fx"].get<double>(), 277.1281435, 1e-4);
  EXPECT_NEAR(ws["intrinsics"]["cx"].get<double>(), 159.5, 1e-4);
  EXPECT_NE(wide.output.find("640x480 cropped to 320x240 at (160, 120)"), std::string::npos) << wide.output;
  // A 16:9 photo without intrinsics: the model camera's vertical view, the central 4:3 part.
  io::Image8 pano(640, 360, 3);
  io::write_png(dir + "/pano.png", pano);
  const test::RunResult p = test::run_cli("reconstruct " + dir + "/pano.png --model " + tiny_model_file() + " --out " + dir + "/pano");
  ASSERT_EQ(p.exit_code, 0) << p.output;
  const nlohmann::json ps = read_json(dir + "/pano/pano/summary.json");
  EXPECT_EQ(ps["crop"], nlohmann::json({{"x0", 80}, {"y0", 0}, {"width", 480}, {"height", 360}, {"cropped", true}}));
  EXPECT_NEAR(ps["intrinsics"]["fx"].get<double>(), 277.1281435, 1e-4);
  EXPECT_NEAR(ps["intrinsics"]["fy"].get<double>(), 277.1281435, 1e-4);
  // Refused photos and intrinsics: exit 2, one line saying why, nothing written for the photo.
  auto expect_refused = [&](const std::string& photo, const std::string& out, const std::string& flags,
                            const std::string& message) {
    const test::RunResult r = test::run_cli("reconstruct " + dir + "/" + photo + ".png --model " + tiny_model_file() +
                                            " --out " + dir + "/" + out + flags);
    EXPECT_EQ(r.exit_code, 2) << r.output;
    EXPECT_NE(r.output.find(message), std::string::npos) << r.output;
    EXPECT_FALSE(fs::exists(dir + "/" + out + "/" + photo)) << photo << " -> " << out;
  };
  // A photo or a part in the model's view too small to hold anything (here a 2-pixel-wide view
  // of a focal length of 2 pixels).
  io::write_png(dir + "/dot.png", io::Image8(1, 1, 3, 50));
  expect_refused("dot", "dot", "", "dot.png: the photo is 1x1 pixels, too small for the model (at least 8 per side)");
  expect_refused("big", "narrow", " --intrinsics 2,2,319.5,239.5",
                 "big.png: the part in the model's view is 2x1 pixels, too small for the model");
  // Malformed intrinsics.
  expect_refused("big", "bad", " --intrinsics 1,2,3", "panoptic3d: error: --intrinsics: '1,2,3' must be four numbers");
}

TEST(Reconstruct, APhotoStoredTurnedIsReconstructedUprightByItsExifOrientation) {
  // The shipped photo stored turned counter-clockwise, tagged 6 (show it turned clockwise), as
  // a phone stores a portrait photo: the model sees the photo upright.
  const io::Image8 upright = io::read_image_rgb8(kPhoto);
  const std::string dir = fresh_dir("exif");
  std::vector<uint8_t> jpg = io::encode_jpeg(io::apply_exif_orientation(upright, 8), 95);
  write_file_atomic(dir + "/turned.jpg", test::with_exif_orientation(jpg, 6, /*big_endian=*/true));
  const test::RunResult r = test::run_cli("reconstruct " + dir + "/turned.jpg --model " + tiny_model_file() + " --out " + dir + "/out");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("turned.jpg: turned upright by its EXIF orientation 6 (320x240)"), std::string::npos) << r.output;
  const io::Image8 seen = io::read_image_rgb8(dir + "/out/turned/input.png");
  ASSERT_EQ(seen.width, upright.width);
  ASSERT_EQ(seen.height, upright.height);
  double diff = 0;
  for (size_t i = 0; i < seen.data.size(); ++i) diff += std::abs(int{seen.data[i]} - int{upright.data[i]});
  EXPECT_LT(diff / static_cast<double>(seen.data.size()), 3.0) << "mean absolute difference to the upright photo";
  EXPECT_FALSE(read_json(dir + "/out/turned/summary.json")["crop"]["cropped"].get<bool>());
}

// A phone photo without --intrinsics: the camera of its Exif 35 mm equivalent focal length. At
// 26 mm a 640x480 photo sees wider than the model (fx 480.7 < 554.3 at that size), so the central
// part with the model's field of view is taken; given intrinsics win over the Exif ones.
TEST(Reconstruct, APhotosExifFocalLengthIsItsCameraUnlessIntrinsicsAreGiven) {
  const io::Image8 big = photo_at_640x480();
  const std::string dir = fresh_dir("exif_focal");
  test::ExifTags tags;
  tags.focal_35mm = 26;
  write_file_atomic(dir + "/phone.jpg", test::with_exif(io::encode_jpeg(big, 95), tags));
  const test::RunResult r = test::run_cli("reconstruct " + dir + "/phone.jpg --model " + tiny_model_file() + " --out " + dir + "/out");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const geometry::Intrinsics phone = geometry::Intrinsics::from_35mm_equivalent(26, 640, 480);
  char expected[128];
  std::snprintf(expected, sizeof(expected), "phone.jpg: Exif 35 mm equivalent focal length 26 mm: fx = fy = %.2f at 640x480",
                phone.fx);
  EXPECT_NE(r.output.find(expected), std::string::npos) << r.output;
  const nlohmann::json s = read_json(dir + "/out/phone/summary.json");
  EXPECT_EQ(s["intrinsics_source"], nlohmann::json({{"from", "exif"}, {"focal_length_35mm", 26.0}}));
  // The crop keeps the model's fx: 320 * 480.7 / 277.13 = 555.1 pixels wide, 4:3 (555x416).
  const double wc = 320 * phone.fx / 277.1281435;
  const int crop_width = static_cast<int>(std::floor(wc + 1e-6)), crop_height = static_cast<int>(std::floor(wc * 0.75 + 1e-6));
  EXPECT_EQ(s["crop"]["width"].get<int>(), crop_width);
  EXPECT_EQ(s["crop"]["height"].get<int>(), crop_height);
  EXPECT_TRUE(s["crop"]["cropped"].get<bool>());
  EXPECT_NEAR(s["intrinsics"]["fx"].get<double>(), phone.fx * 320 / crop_width, 1e-6);
  EXPECT_NEAR(s["intrinsics"]["fy"].get<double>(), phone.fy * 240 / crop_height, 1e-6);
  // Given intrinsics: the Exif focal length is not read.
  const test::RunResult g = test::run_cli("reconstruct " + dir + "/phone.jpg --model " + tiny_model_file() + " --out " + dir +
                                          "/given --intrinsics 554.2562870,554.2562870,319.5,239.5");
  ASSERT_EQ(g.exit_code, 0) << g.output;
  EXPECT_EQ(g.output.find("Exif 35 mm"), std::string::npos) << g.output;
  const nlohmann::json gs = read_json(dir + "/given/phone/summary.json");
  EXPECT_EQ(gs["intrinsics_source"], nlohmann::json({{"from", "intrinsics"}}));
  EXPECT_FALSE(gs["crop"]["cropped"].get<bool>());
  EXPECT_NEAR(gs["intrinsics"]["fx"].get<double>(), 277.1281435, 1e-4);
  // No Exif focal length (the PNG of the test above): the model's camera.
  io::write_png(dir + "/plain.png", big);
  const test::RunResult p = test::run_cli("reconstruct " + dir + "/plain.png --model " + tiny_model_file() + " --out " + dir + "/plain");
  ASSERT_EQ(p.exit_code, 0) << p.output;
  EXPECT_EQ(read_json(dir + "/plain/plain/summary.json")["intrinsics_source"], nlohmann::json({{"from", "default"}}));
}

TEST(Reconstruct, PhotosOfOneNameAndTwoFormatsKeepTheirOwnResults) {
  const std::string dir = fresh_dir("same_name");
  fs::create_directories(dir + "/photos");
  fs::copy_file(kPhoto, dir + "/photos/room.png");
  io::write_jpeg(dir + "/photos/room.jpg", io::read_image_rgb8(kPhoto), 90);
  fs::copy_file(kPhoto, dir + "/photos/other.png");
  const test::RunResult r = test::run_cli("reconstruct " + dir + "/photos --model " + tiny_model_file() + " --out " + dir + "/out");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::set<std::string> entries;
  for (const auto& e : fs::directory_iterator(dir + "/out")) entries.insert(e.path().filename().string());
  EXPECT_EQ(entries, (std::set<std::string>{"other", "room_jpg", "room_png"}));
  EXPECT_EQ(read_json(dir + "/out/room_jpg/summary.json")["photo"], dir + "/photos/room.jpg");
  EXPECT_EQ(read_json(dir + "/out/room_png/summary.json")["photo"], dir + "/photos/room.png");
}

TEST(Reconstruct, AnOutputPathThatIsAFileAndABinaryIntrinsicsFileAreOneLineErrors) {
  const std::string dir = fresh_dir("bad_paths");
  std::ofstream(dir + "/a_file") << "x";
  test::RunResult r = test::run_cli("reconstruct " + kPhoto + " --model " + tiny_model_file() + " --out " + dir + "/a_file");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("panoptic3d: error: --out " + dir + "/a_file: not a folder\n"), std::string::npos) << r.output;
  r = test::run_cli("reconstruct " + kPhoto + " --model " + tiny_model_file() + " --out " + dir + "/a_file/below");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("panoptic3d: error: --out " + dir + "/a_file/below: cannot create the folder ("), std::string::npos)
      << r.output;
  // A photo given as the intrinsics file: named, without its bytes in the message.
  r = test::run_cli("reconstruct " + kPhoto + " --model " + tiny_model_file() + " --out " + dir + "/out --intrinsics-file " +
                    kPhoto);
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("panoptic3d: error: " + kPhoto + ": not JSON ("), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("\\x89"), std::string::npos) << "the PNG's first byte, escaped: " << r.output;
  for (const char c : r.output) EXPECT_TRUE(c == '\n' || (c >= 0x20 && c < 0x7f)) << "byte " << int(c) << " in " << r.output;
  EXPECT_FALSE(fs::exists(dir + "/out/rgb_0000"));
}

// "w/o 3D": a 4x4 camera (fx = fy = 4, cx = cy = 1.5) looking at a wall 1.6 m away through an
// 8^3 grid of 0.25 m voxels (the planar case of test_lifting: pixel columns 0..3 land in voxel
// x 1, 2, 4, 5, rows likewise in y, all at z 4). One detection of class 3 whose mask covers the
// two left columns, lifted as channel 1: those 8 voxels are instance 1 / class 3, the other 8
// surface voxels unlabelled, every voxel off the surface at the truncation.
TEST(Reconstruct, BackprojectionBaselineLabelsTheHandComputedSurface) {
  const geometry::FrustumGrid grid = test::small_grid();
  model2d::Prediction2d p;
  p.depth = torch::full({4, 4}, 1.6f);
  p.masks = torch::zeros({1, 4, 4});
  p.masks.narrow(2, 0, 2).fill_(0.9f);
  p.detections.scores = torch::tensor({0.8f});
  p.detections.labels = torch::tensor({int64_t{3}});
  model3d::Model3dOptions o;
  o.max_instances = 15;
  o.truncation = 3.0;
  const torch::Tensor frustum = torch::ones({8, 8, 8}, torch::kBool);
  const reconstruct::PanopticPrediction r = reconstruct::backprojection_prediction(p, {1}, o, grid, frustum);
  const std::map<int, int> column{{1, 0}, {2, 1}, {4, 2}, {5, 3}};
  for (int x = 0; x < 8; ++x)
    for (int y = 0; y < 8; ++y)
      for (int z = 0; z < 8; ++z) {
        const bool surface = column.count(x) && column.count(y) && z == 4;
        const bool left = surface && column.at(x) < 2;
        EXPECT_EQ(r.volume.distance[x][y][z].item<float>(), surface ? 0.0f : 3.0f) << x << " " << y << " " << z;
        EXPECT_EQ(r.volume.semantic[x][y][z].item<int32_t>(), left ? 3 : 0) << x << " " << y << " " << z;
        EXPECT_EQ(r.volume.instance[x][y][z].item<int32_t>(), left ? 1 : 0) << x << " " << y << " " << z;
      }
  EXPECT_EQ(r.instance_classes, (std::map<int32_t, int32_t>{{1, 3}}));
  EXPECT_EQ(r.instance_voxels, (std::map<int32_t, int64_t>{{1, 8}}));
  // A detection that was not lifted (channel -1) labels nothing.
  const reconstruct::PanopticPrediction none = reconstruct::backprojection_prediction(p, {-1}, o, grid, frustum);
  EXPECT_EQ(none.volume.instance.count_nonzero().item<int64_t>(), 0);
  EXPECT_EQ(none.volume.distance.eq(0).sum().item<int64_t>(), 16);
}

namespace {

// A one-level 3D output of single voxels (batch 0, coordinates x y z per voxel) with the given
// distance, class (semantic argmax) and instance channel (instance argmax).
model3d::Output3d one_level_output(const std::vector<std::array<int, 3>>& voxels, const std::vector<float>& distance,
                                   const std::vector<int64_t>& classes, const std::vector<int64_t>& channels,
                                   const model3d::Model3dOptions& o) {
  const auto n = static_cast<int64_t>(voxels.size());
  torch::Tensor coords = torch::zeros({n, 4}, torch::kInt);
  torch::Tensor semantic = torch::zeros({n, o.num_classes}), instance = torch::zeros({n, o.instance_channels()});
  for (int64_t i = 0; i < n; ++i) {
    const auto k = static_cast<size_t>(i);
    for (int a = 0; a < 3; ++a) coords[i][a + 1] = voxels[k][static_cast<size_t>(a)];
    semantic[i][classes[k]] = 5.0f;
    instance[i][channels[k]] = 5.0f;
  }
  model3d::LevelOutput lo;
  lo.distance = sparse::SparseTensor::from_coordinates(coords, torch::tensor(distance).view({n, 1}));
  lo.semantic = sparse::SparseTensor::from_coordinates(coords, semantic);
  lo.instance = sparse::SparseTensor::from_coordinates(coords, instance);
  model3d::Output3d out;
  out.levels.push_back(lo);
  return out;
}

}  // namespace

// A coarse model grid (grid_factor 2) keeps labels only where the ground truth brought to it has
// them (distance < 1 / 2 model voxels, eval::downsample_volume); the data grid (factor 1) keeps
// the fusion's band. Four voxels: an object's at distance 0.2 and 0.7, a wall's at 0.3 and 0.6.
TEST(Reconstruct, OnACoarseModelGridOnlyTheGroundTruthsLabelBandIsLabelled) {
  model3d::Model3dOptions o;
  o.levels = 1;
  o.max_instances = 15;
  o.truncation = 3.0;
  const std::vector<std::array<int, 3>> voxels{{1, 1, 1}, {1, 1, 2}, {2, 2, 2}, {2, 2, 3}};
  const model3d::Output3d out = one_level_output(voxels, {0.2f, 0.7f, 0.3f, 0.6f}, {3, 3, 10, 10}, {1, 1, 0, 0}, o);
  const torch::Tensor frustum = torch::ones({4, 4, 4}, torch::kBool);
  for (const int64_t factor : {1, 2}) {
    o.grid_factor = factor;
    const reconstruct::PanopticPrediction p =
        reconstruct::panoptic_from_output(out, o, frustum, {1}, torch::tensor({int64_t{3}}));
    const bool band = factor == 1;  // the voxels at 0.7 and 0.6 keep their labels
    EXPECT_EQ(p.volume.semantic[1][1][1].item<int32_t>(), 3) << factor;
    EXPECT_EQ(p.volume.instance[1][1][1].item<int32_t>(), 1) << factor;
    EXPECT_EQ(p.volume.semantic[1][1][2].item<int32_t>(), band ? 3 : 0) << factor;
    EXPECT_EQ(p.volume.instance[1][1][2].item<int32_t>(), band ? 1 : 0) << factor;
    EXPECT_EQ(p.volume.semantic[2][2][2].item<int32_t>(), 10) << factor;
    EXPECT_EQ(p.volume.semantic[2][2][3].item<int32_t>(), band ? 10 : 0) << factor;
    EXPECT_EQ(p.volume.semantic.count_nonzero().item<int64_t>(), band ? 4 : 2) << factor;
    EXPECT_EQ(p.instance_voxels, (std::map<int32_t, int64_t>{{1, band ? 2 : 1}})) << factor;
    EXPECT_FLOAT_EQ(p.volume.distance[1][1][2].item<float>(), 0.7f) << factor;  // the geometry is untouched
  }
  // An instance whose every voxel lies beyond the band is no object of the prediction.
  model3d::Output3d far = out;
  far.levels[0].distance = one_level_output(voxels, {0.8f, 0.8f, 0.8f, 0.8f}, {3, 3, 10, 10}, {1, 1, 0, 0}, o).levels[0].distance;
  o.grid_factor = 2;
  const reconstruct::PanopticPrediction none =
      reconstruct::panoptic_from_output(far, o, frustum, {1}, torch::tensor({int64_t{3}}));
  EXPECT_TRUE(none.instance_classes.empty());
  EXPECT_TRUE(none.instance_voxels.empty());
  EXPECT_EQ(none.volume.semantic.count_nonzero().item<int64_t>(), 0);
}

// model3d.thing_label_distance narrows the objects' label band only: an object's voxels at 0.1,
// 0.3 and 0.45 and a wall's at 0.1 and 0.45 on the coarse grid (factor 2, band < 0.5); at 0.35 the
// object keeps 0.1 and 0.3, the wall both; 0 leaves the grid-factor band.
TEST(Reconstruct, ThingLabelDistanceThinsObjectsAndLeavesStuff) {
  model3d::Model3dOptions o;
  o.levels = 1;
  o.max_instances = 15;
  o.truncation = 3.0;
  o.grid_factor = 2;
  const model3d::Output3d out = one_level_output({{1, 1, 1}, {1, 1, 2}, {1, 1, 3}, {3, 3, 1}, {3, 3, 2}},
                                                 {0.1f, 0.3f, 0.45f, 0.1f, 0.45f}, {3, 3, 3, 10, 10}, {1, 1, 1, 0, 0}, o);
  const torch::Tensor frustum = torch::ones({4, 4, 4}, torch::kBool);
  for (const double thing : {0.0, 0.35}) {
    o.thing_label_distance = thing;
    const reconstruct::PanopticPrediction p =
        reconstruct::panoptic_from_output(out, o, frustum, {1}, torch::tensor({int64_t{3}}));
    const bool thin = thing > 0;
    EXPECT_EQ(p.volume.instance[1][1][1].item<int32_t>(), 1) << thing;
    EXPECT_EQ(p.volume.instance[1][1][2].item<int32_t>(), 1) << thing;
    EXPECT_EQ(p.volume.semantic[1][1][3].item<int32_t>(), thin ? 0 : 3) << thing;
    EXPECT_EQ(p.volume.instance[1][1][3].item<int32_t>(), thin ? 0 : 1) << thing;
    EXPECT_EQ(p.volume.semantic[3][3][1].item<int32_t>(), 10) << thing;
    EXPECT_EQ(p.volume.semantic[3][3][2].item<int32_t>(), 10) << thing;
    EXPECT_EQ(p.instance_voxels, (std::map<int32_t, int64_t>{{1, thin ? 2 : 3}})) << thing;
    EXPECT_FLOAT_EQ(p.volume.distance[1][1][3].item<float>(), 0.45f) << thing;
  }
}
