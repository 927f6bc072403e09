// SPDX-License-Identifier: MIT
// Training of the 3D stage (src/train/trainer3d) and the panoptic model file: resume equals
// straight training, logs and checkpoints, refusal of another config, and the model file's round
// trip.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>
#include <fstream>

#include "core/config.h"
#include "model2d/model2d.h"
#include "reconstruct/model_file.h"
#include "test_util.h"
#include "train/trainer3d.h"
#include "test_models.h"

using namespace p3d;
namespace fs = std::filesystem;

namespace {

const std::string kRoot = std::string(P3D_SAMPLES_DIR) + "/front3d-furniture";
const std::string& kModel2d = test::kShippedModel2d;
nlohmann::json tiny_config() { return test::tiny_model_config(); }

std::string temp_dir(const std::string& name) {
  const std::string d = ::testing::TempDir() + "/p3d_train3d_" + name;
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

// Largest parameter difference of two modules of one architecture, over the parameters whose
// name starts with `prefix`.
double module_difference(const torch::nn::Module& a, const torch::nn::Module& b, const std::string& prefix) {
  double m = 0;
  const auto pb = b.named_parameters();
  for (const auto& p : a.named_parameters())
    if (p.key().rfind(prefix, 0) == 0) m = std::max(m, (p.value() - pb[p.key()]).abs().max().item<double>());
  return m;
}
template <class M>
double max_difference(const M& a, const M& b, const std::string& prefix = "") {
  return module_difference(*a, *b, prefix);
}

}  // namespace

TEST(Train3d, ResumedTrainingEqualsStraightTraining) {
  const Config config = Config::from_json(tiny_config(), "tiny");
  const std::string straight = temp_dir("straight"), resumed = temp_dir("resumed");
  const auto full = train::train_3d(config, kModel2d, kRoot, straight, false, 4);
  EXPECT_EQ(full.iterations_done, 4);
  train::train_3d(config, kModel2d, kRoot, resumed, false, 2);
  const auto mid = reconstruct::load_panoptic_model(resumed + "/checkpoint.pt");
  const auto r = train::train_3d(config, kModel2d, kRoot, resumed, true, 4);
  EXPECT_EQ(r.iterations_done, 4);
  const auto a = reconstruct::load_panoptic_model(straight + "/checkpoint.pt");
  const auto b = reconstruct::load_panoptic_model(resumed + "/checkpoint.pt");
  EXPECT_LT(max_difference(a.model3d, b.model3d), 1e-6);
  EXPECT_GT(max_difference(b.model3d, mid.model3d), 1e-5);  // the resumed iterations did train
  // losses.csv: header + 4 rows, with the per-level columns of the 16/32/64 grid.
  std::ifstream csv(resumed + "/losses.csv");
  std::string header, line;
  std::getline(csv, header);
  int rows = 0;
  while (std::getline(csv, line)) ++rows;
  EXPECT_EQ(rows, 4);
  for (const char* k : {"occupancy_16", "semantic_32", "instance_64", "distance_64"})
    EXPECT_NE(header.find(k), std::string::npos) << header;
  // Validation at the end of each run, with the paper's metric.
  std::ifstream val(resumed + "/validation.jsonl");
  std::vector<nlohmann::json> rows_v;
  while (std::getline(val, line)) rows_v.push_back(nlohmann::json::parse(line));
  ASSERT_EQ(rows_v.size(), 2u);
  for (const char* k : {"prq", "rsq", "rrq", "prq_things", "prq_stuff"}) EXPECT_TRUE(rows_v[1].contains(k)) << k;
  EXPECT_EQ(rows_v[1]["iteration"], 4);
  // Another model3d config is refused by name.
  nlohmann::json other = tiny_config();
  other["model3d"]["widths"]["decoder"] = {8, 8};
  const std::string e = test::input_error_of(
      [&] { train::train_3d(Config::from_json(other, "other"), kModel2d, kRoot, resumed, true, 5); });
  EXPECT_NE(e.find("trained with another model3d config (differs in: widths)"), std::string::npos) << e;
  // --init from the 2-iteration checkpoint continues the schedule at iteration 2: the weights it
  // starts from and the batch are the straight run's, so the first logged loss is too.
  const std::string init = temp_dir("init");
  EXPECT_EQ(mid.trained_iterations, 2);
  reconstruct::save_panoptic_model(mid, init + "/mid.pt", torch::kFloat);
  const auto ri = train::train_3d(config, "", kRoot, init, false, 3, init + "/mid.pt");
  EXPECT_EQ(ri.iterations_done, 3);
  std::ifstream init_csv(init + "/losses.csv");
  std::vector<std::string> init_rows;
  while (std::getline(init_csv, line)) init_rows.push_back(line);
  ASSERT_EQ(init_rows.size(), 2u);  // header + one row
  std::ifstream straight_csv(straight + "/losses.csv");
  std::vector<std::string> straight_rows;
  while (std::getline(straight_csv, line)) straight_rows.push_back(line);
  ASSERT_EQ(straight_rows.size(), 5u);
  // Iteration 2 (row "3,...") of both, every column but seconds_per_iteration.
  const auto without_time = [](const std::string& row) { return row.substr(0, row.rfind(',')); };
  EXPECT_EQ(without_time(init_rows[1]), without_time(straight_rows[3]));
  const auto after = reconstruct::load_panoptic_model(init + "/checkpoint.pt");
  EXPECT_EQ(after.trained_iterations, 3);
  EXPECT_GT(max_difference(after.model3d, mid.model3d), 1e-5);
  EXPECT_NE(test::input_error_of([&] {
              train::train_3d(Config::from_json(other, "other"), "", kRoot, init, false, 5, init + "/mid.pt");
            }).find("trained with another model3d config"),
            std::string::npos);
  // Other loss settings (class weights recomputed for other data, loss weights): --init takes
  // them, the run records them, and the first logged loss changes with them; --resume refuses.
  nlohmann::json reweighted = tiny_config();
  for (auto& w : reweighted["model3d"]["semantic_class_weights"]) w = 2.0 * w.get<double>();
  reweighted["model3d"]["loss_weights"]["distance"] = 1.0 + reweighted["model3d"]["loss_weights"]["distance"].get<double>();
  // The inference settings are no part of the network either (a model file older than them has none).
  reweighted["model3d"]["instance_class"] = "majority";
  reweighted["model3d"]["inference_precision"] = "float32";
  // Nor is a lifting threshold chosen on the validation list (the shipped model's is 0.3, cpu's 0.5).
  reweighted["model3d"]["lift_score_threshold"] = 0.3;
  const std::string init2 = temp_dir("init_reweighted");
  train::train_3d(Config::from_json(reweighted, "reweighted"), "", kRoot, init2, false, 3, init + "/mid.pt");
  std::ifstream init2_csv(init2 + "/losses.csv");
  std::vector<std::string> init2_rows;
  while (std::getline(init2_csv, line)) init2_rows.push_back(line);
  ASSERT_EQ(init2_rows.size(), 2u);
  EXPECT_NE(without_time(init2_rows[1]), without_time(straight_rows[3]));
  EXPECT_EQ(init2_rows[1].substr(0, init2_rows[1].find(',')), "3");
  std::ifstream run_config(init2 + "/config.json");
  const nlohmann::json recorded = nlohmann::json::parse(run_config);
  EXPECT_EQ(recorded["model3d"]["semantic_class_weights"], reweighted["model3d"]["semantic_class_weights"]);
  EXPECT_EQ(recorded["model3d"]["instance_class"], "majority");
  const auto reweighted_model = reconstruct::load_panoptic_model(init2 + "/checkpoint.pt");
  EXPECT_FALSE(reweighted_model.model3d->options.instance_class_from_detection);
  EXPECT_FALSE(reweighted_model.model3d->options.bf16_inference);
  EXPECT_DOUBLE_EQ(reweighted_model.model3d->options.lift_score_threshold, 0.3);
  EXPECT_NE(test::input_error_of([&] {
              train::train_3d(Config::from_json(reweighted, "reweighted"), kModel2d, kRoot, resumed, true, 5);
            }).find("trained with another model3d config (differs in: inference_precision, instance_class, "
                  "lift_score_threshold, loss_weights, semantic_class_weights)"),
            std::string::npos);
  fs::remove_all(init2);
  fs::remove_all(init);
  fs::remove_all(straight);
  fs::remove_all(resumed);
}

// --init MODEL with --model2d FILE (a 3D stage adapted to a fine-tuned 2D stage): the file's 3D
// stage and schedule position, the other file's 2D stage and model2d config (its input size and
// anchors may differ), and that 2D stage is what the run lifts; a 2D stage whose output the 3D
// stage cannot take is refused naming the keys.
TEST(Train3d, InitTakesAnotherTwoDStageWhenGiven) {
  const Config config = Config::from_json(tiny_config(), "tiny");
  const std::string base = temp_dir("init2d_base"), kept = temp_dir("init2d_kept"),
                    replaced = temp_dir("init2d_replaced");
  train::train_3d(config, kModel2d, kRoot, base, false, 2);
  const std::string init = base + "/checkpoint.pt";
  const auto start = reconstruct::load_panoptic_model(init);
  // Another 2D stage: the shipped one at 320x240 with doubled anchors and perturbed weights.
  nlohmann::json config2d;
  model2d::Model2d other = model2d::load_model2d(kModel2d, &config2d);
  {
    torch::NoGradGuard no_grad;
    torch::manual_seed(3);
    for (auto& p : other->parameters()) p.add_(1e-2 * torch::randn_like(p));
  }
  config2d["model2d"]["input_size"] = {320, 240};
  config2d["model2d"]["detection"]["anchor_sizes"] = {32, 64, 128, 256};
  const std::string other_file = base + "/other2d.pt";
  model2d::save_model2d(other, config2d, other_file);
  EXPECT_EQ(train::train_3d(config, "", kRoot, kept, false, 3, init).iterations_done, 3);
  EXPECT_EQ(train::train_3d(config, other_file, kRoot, replaced, false, 3, init).iterations_done, 3);
  const auto k = reconstruct::load_panoptic_model(kept + "/checkpoint.pt");
  const auto r = reconstruct::load_panoptic_model(replaced + "/checkpoint.pt");
  EXPECT_EQ(max_difference(k.model2d, start.model2d), 0.0);
  EXPECT_LT(max_difference(r.model2d, other), 1e-7);
  EXPECT_GT(max_difference(r.model2d, start.model2d), 1e-3);
  EXPECT_EQ(r.trained_iterations, 3);
  EXPECT_EQ(r.config["model2d"]["input_size"], nlohmann::json({320, 240}));
  EXPECT_EQ(k.config["model2d"]["input_size"], start.config["model2d"]["input_size"]);
  // Both continue the file's 3D stage at iteration 2 on the same batch; only the lifted 2D
  // output differs, and so does the first loss.
  const auto first_row = [](const std::string& run) {
    std::ifstream csv(run + "/losses.csv");
    std::string header, row;
    std::getline(csv, header);
    std::getline(csv, row);
    return row.substr(0, row.rfind(','));
  };
  EXPECT_EQ(first_row(kept).substr(0, 2), "3,");
  EXPECT_EQ(first_row(replaced).substr(0, 2), "3,");
  EXPECT_NE(first_row(kept), first_row(replaced));
  // A 2D stage of another theta and depth size does not fit the 3D stage.
  nlohmann::json tiny2d = test::tiny_model2d_config();
  torch::manual_seed(0);
  model2d::Model2d small(model2d::Model2dOptions::from_config(Config::from_json(tiny2d, "tiny2d")));
  const std::string small_file = base + "/small2d.pt";
  model2d::save_model2d(small, tiny2d, small_file);
  const std::string e =
      test::input_error_of([&] { train::train_3d(config, small_file, kRoot, temp_dir("init2d_bad"), false, 3, init); });
  EXPECT_NE(e.find(small_file + ": its 2D stage does not fit the 3D stage of " + init +
                   " (model2d differs in: theta_channels, depth_size)"),
            std::string::npos)
      << e;
  for (const auto& d : {base, kept, replaced}) fs::remove_all(d);
}

TEST(Train3d, ModelFileRoundTripsInFloat16AndNamesWrongFiles) {
  const Config config = Config::from_json(tiny_config(), "tiny");
  reconstruct::PanopticModel m;
  m.model2d = model2d::load_model2d(kModel2d);
  m.model3d = model3d::Model3d(model3d::Model3dOptions::from_config(config));
  m.config = config.json();
  const std::string dir = temp_dir("model_file");
  reconstruct::save_panoptic_model(m, dir + "/m.pt", torch::kHalf);
  const auto back = reconstruct::load_panoptic_model(dir + "/m.pt");
  for (const auto& p : back.model3d->parameters()) EXPECT_EQ(p.scalar_type(), torch::kFloat);
  const double err = max_difference(m.model3d, back.model3d);
  EXPECT_GT(err, 0);     // float16 rounding happened
  EXPECT_LT(err, 2e-2);  // but only that
  EXPECT_EQ(back.config["model3d"], m.config["model3d"]);
  EXPECT_EQ(back.trained_iterations, 0);
  m.trained_iterations = 1234;
  reconstruct::save_panoptic_model(m, dir + "/m.pt", torch::kHalf);
  EXPECT_EQ(reconstruct::load_panoptic_model(dir + "/m.pt").trained_iterations, 1234);
  // A 2D model file is not a panoptic model.
  const std::string e = test::input_error_of([&] { reconstruct::load_panoptic_model(kModel2d); });
  EXPECT_NE(e.find("no model3d section"), std::string::npos) << e;
  // A missing file and a damaged one are named.
  EXPECT_NE(test::input_error_of([&] { reconstruct::load_panoptic_model(dir + "/none.pt"); }).find("no such model file"),
            std::string::npos);
  std::ofstream(dir + "/bad.pt") << "not an archive";
  EXPECT_NE(test::input_error_of([&] { reconstruct::load_panoptic_model(dir + "/bad.pt"); }).find("not a LibTorch archive"),
            std::string::npos);
  fs::remove_all(dir);
}

// Joint fine-tuning (train --stage joint): from a panoptic model file, N iterations + resume M
// equal N + M straight for both stages; only the named 2D submodule ("depth") changes, and it
// changes through the 3D losses alone (depth_loss_weight 0) as well; the CSV has the depth
// columns; a prefix that names no parameter is refused.
TEST(Train3d, JointFineTuningResumesExactlyAndTrainsOnlyTheNamed2dLayers) {
  const Config config3d = Config::from_json(tiny_config(), "tiny");
  const std::string base = temp_dir("joint_base"), straight = temp_dir("joint_straight"),
                    resumed = temp_dir("joint_resumed"), only3d = temp_dir("joint_only3d");
  train::train_3d(config3d, kModel2d, kRoot, base, false, 3);
  const std::string init = base + "/init.pt";
  const auto start = reconstruct::load_panoptic_model(base + "/checkpoint.pt");
  reconstruct::save_panoptic_model(start, init, torch::kFloat);
  nlohmann::json j = tiny_config();
  j["train_joint"]["model2d_trainable"] = {"depth"};
  const Config config = Config::from_json(j, "tiny-joint");
  EXPECT_EQ(train::train_joint(config, init, kRoot, straight, false, 4).iterations_done, 4);
  train::train_joint(config, init, kRoot, resumed, false, 2);
  EXPECT_EQ(train::train_joint(config, "", kRoot, resumed, true, 4).iterations_done, 4);
  const auto a = reconstruct::load_panoptic_model(straight + "/checkpoint.pt");
  const auto b = reconstruct::load_panoptic_model(resumed + "/checkpoint.pt");
  EXPECT_LT(max_difference(a.model3d, b.model3d), 1e-6);
  EXPECT_LT(max_difference(a.model2d, b.model2d), 1e-6);
  EXPECT_EQ(a.trained_iterations, 4);
  EXPECT_GT(max_difference(a.model3d, start.model3d), 1e-5);
  EXPECT_GT(max_difference(a.model2d, start.model2d, "depth."), 1e-7);
  EXPECT_EQ(max_difference(a.model2d, start.model2d, "encoder."), 0.0);
  EXPECT_EQ(max_difference(a.model2d, start.model2d, "detection."), 0.0);
  std::ifstream csv(straight + "/losses.csv");
  std::string header;
  std::getline(csv, header);
  for (const char* k : {"distance_64", ",depth,", "depth_gradient", "depth_normal"})
    EXPECT_NE(header.find(k), std::string::npos) << header;
  // The 3D losses alone reach the depth decoder through the lifted θ.
  j["train_joint"]["depth_loss_weight"] = 0.0;
  train::train_joint(Config::from_json(j, "tiny-joint-3d-only"), init, kRoot, only3d, false, 1);
  const auto c = reconstruct::load_panoptic_model(only3d + "/checkpoint.pt");
  EXPECT_GT(max_difference(c.model2d, start.model2d, "depth."), 1e-7);
  EXPECT_EQ(max_difference(c.model2d, start.model2d, "encoder."), 0.0);
  // Refusals: a prefix naming nothing; no model to start from.
  j["train_joint"]["model2d_trainable"] = {"depth", "decoder"};
  const std::string e = test::input_error_of(
      [&] { train::train_joint(Config::from_json(j, "tiny-joint-bad"), init, kRoot, temp_dir("joint_bad"), false, 1); });
  EXPECT_NE(e.find("train_joint.model2d_trainable: 'decoder' names no parameter of the 2D stage"), std::string::npos) << e;
  EXPECT_NE(test::input_error_of([&] { train::train_joint(config, "", kRoot, temp_dir("joint_none"), false, 1); })
                .find("joint training starts from a panoptic model (--init FILE)"),
            std::string::npos);
  for (const auto& d : {base, straight, resumed, only3d}) fs::remove_all(d);
}
