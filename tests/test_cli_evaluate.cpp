// SPDX-License-Identifier: MIT
// `panoptic3d evaluate` on the shipped sample: the oracle scores 100, a prediction file written
// with write_prediction from the ground truth scores 100, a missing one counts as empty; the mesh
// protocol and the 6 cm protocol on the same sample; paper-tables' kept rows.
#include <gtest/gtest.h>

#include "test_util.h"
#include <torch/torch.h>

#include <unistd.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <set>
#include <nlohmann/json.hpp>

#include "data/dataset.h"
#include "eval/prediction.h"
#include "eval/resolution.h"
#include "geometry/panoptic_mesh.h"
#include "io/ply.h"

namespace fs = std::filesystem;
using namespace p3d;

namespace {

using p3d::test::RunResult;
using p3d::test::run_cli;
using p3d::test::file_text;

nlohmann::json read_json(const std::string& path) {
  std::ifstream in(path);
  return nlohmann::json::parse(in);
}

const std::string kSampleRoot = std::string(P3D_SAMPLES_DIR) + "/front3d-boxroom";

// The reader's options of `evaluate` for the shipped sample: geometry and every 3D instance.
data::DatasetOptions sample_options() {
  data::DatasetOptions o;
  o.fields = data::kGeometry | data::kSegmentation3d;
  o.keep_all_instances3d = true;
  o.grid.intrinsics = geometry::Intrinsics::front3d().rescaled(160, 120);
  return o;
}

data::Sample load_sample() { return data::Dataset(kSampleRoot, "test_list_3d.txt", sample_options()).load(0); }

class CliEvaluate : public ::testing::Test {
 protected:
  void SetUp() override {
    torch::manual_seed(0);
    dir_ = ::testing::TempDir() + "/p3d_cli_eval_" + std::to_string(::getpid());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string dir_;
};

}  // namespace

TEST_F(CliEvaluate, OracleScoresOneHundred) {
  const RunResult r = run_cli("evaluate --gt-root " + kSampleRoot + " --list test_list_3d.txt --oracle --json " +
                              dir_ + "/oracle.json --markdown " + dir_ + "/oracle.md");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json j = read_json(dir_ + "/oracle.json");
  for (const char* key : {"prq", "rsq", "rrq", "prq_things", "rsq_things", "rrq_things", "prq_stuff", "rsq_stuff",
                          "rrq_stuff"})
    EXPECT_DOUBLE_EQ(j[key].get<double>(), 100.0) << key;
  EXPECT_EQ(j["num_images"], 1);
  EXPECT_GE(j["per_class"].size(), 3u);  // furniture, wall and floor
  EXPECT_TRUE(j["per_class"].contains("10"));
  EXPECT_TRUE(j["per_class"].contains("11"));
  EXPECT_FALSE(j["per_class"].contains("12"));  // ceiling ignored on 3D-Front
  EXPECT_NE(r.output.find("100.00"), std::string::npos) << r.output;
  EXPECT_TRUE(fs::exists(dir_ + "/oracle.md"));
}

TEST_F(CliEvaluate, PredictionFilesAndMissingPredictions) {
  const data::Sample s = load_sample();
  eval::write_prediction(eval::prediction_path(dir_ + "/pred", s.name), {s.distance, s.semantic3d, s.instance3d},
                         /*compressed=*/false);
  RunResult r = run_cli("evaluate --gt-root " + kSampleRoot + " --pred-root " + dir_ +
                        "/pred --list test_list_3d.txt --json " + dir_ + "/r.json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_DOUBLE_EQ(read_json(dir_ + "/r.json")["prq"].get<double>(), 100.0);

  // A root that does not exist (a mistyped path): one line, not a table of zeros.
  r = run_cli("evaluate --gt-root " + kSampleRoot + " --pred-root " + dir_ + "/no_such_root --list test_list_3d.txt");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("panoptic3d: error: --pred-root " + dir_ + "/no_such_root: no such folder"), std::string::npos)
      << r.output;

  // Without a prediction file: every GT segment is a false negative, and the image is named.
  fs::create_directories(dir_ + "/none");
  r = run_cli("evaluate --gt-root " + kSampleRoot + " --pred-root " + dir_ + "/none --list test_list_3d.txt --json " +
              dir_ + "/m.json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json m = read_json(dir_ + "/m.json");
  EXPECT_DOUBLE_EQ(m["prq"].get<double>(), 0.0);
  EXPECT_EQ(m["missing_predictions"], nlohmann::json::array({s.name}));
  EXPECT_EQ(m["per_class"]["10"]["fn"], 1);
  EXPECT_NE(r.output.find("no prediction"), std::string::npos) << r.output;

  // A prediction of the wrong shape: exit 2, one line naming the file.
  const std::string bad = eval::prediction_path(dir_ + "/bad", s.name);
  const auto small = torch::zeros({8, 8, 8}, torch::kInt32);
  eval::write_prediction(bad, {small.to(torch::kFloat32), small, small});
  r = run_cli("evaluate --gt-root " + kSampleRoot + " --pred-root " + dir_ + "/bad --list test_list_3d.txt");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find(bad + ": key 'distance'"), std::string::npos) << r.output;
}

TEST_F(CliEvaluate, MeshProtocolVoxelizesLabelledPly) {
  const data::Sample s = load_sample();
  const geometry::FrustumGrid grid(sample_options().grid);
  const torch::Tensor sem = s.semantic3d.to(torch::kInt32).contiguous(), ins = s.instance3d.contiguous();
  const io::Mesh mesh = geometry::extract_panoptic_mesh(s.distance.contiguous().data_ptr<float>(), sem.data_ptr<int32_t>(),
                                                        ins.data_ptr<int32_t>(), grid, {});
  const std::string path = eval::mesh_prediction_path(dir_ + "/mesh", s.name);
  fs::create_directories(fs::path(path).parent_path());
  io::write_ply(path, mesh);
  const RunResult r = run_cli("evaluate --gt-root " + kSampleRoot + " --pred-root " + dir_ +
                              "/mesh --pred-format ply --list test_list_3d.txt --json " + dir_ + "/p.json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json j = read_json(dir_ + "/p.json");
  EXPECT_TRUE(j["missing_predictions"].empty());
  // The mesh of an unsigned distance at iso 1 is a double layer one voxel off the surface: every
  // segment is still found (RRQ 100), with a lower IoU.
  EXPECT_DOUBLE_EQ(j["rrq"].get<double>(), 100.0);
  EXPECT_GT(j["rsq"].get<double>(), 30.0);
  EXPECT_LT(j["rsq"].get<double>(), 100.0);
}

TEST_F(CliEvaluate, SixCentimetreProtocol) {
  const data::Sample s = load_sample();
  const std::string base = "evaluate --gt-root " + kSampleRoot + " --list test_list_3d.txt --voxel-size 0.06 ";

  RunResult r = run_cli(base + "--oracle --json " + dir_ + "/o.json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("evaluated at 6 cm (2x2x2 blocks"), std::string::npos) << r.output;
  nlohmann::json j = read_json(dir_ + "/o.json");
  EXPECT_DOUBLE_EQ(j["prq"].get<double>(), 100.0);
  EXPECT_DOUBLE_EQ(j["options"]["voxel_size"].get<double>(), 0.06);

  // The ground truth downsampled to 6 cm (128^3) as a prediction scores 100 (3 cm predictions:
  // MeshProtocol.VolumeFilesAtEitherResolution).
  const eval::PanopticVolume gt{s.distance, s.semantic3d, s.instance3d};
  eval::write_prediction(eval::prediction_path(dir_ + "/p6", s.name), eval::downsample_volume(gt, 2));
  r = run_cli(base + "--pred-root " + dir_ + "/p6 --json " + dir_ + "/r.json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  j = read_json(dir_ + "/r.json");
  EXPECT_DOUBLE_EQ(j["prq"].get<double>(), 100.0);
  EXPECT_TRUE(j["missing_predictions"].empty());

  // A voxel size that is no multiple of the data's 3 cm.
  r = run_cli("evaluate --gt-root " + kSampleRoot + " --list test_list_3d.txt --oracle --voxel-size 0.045");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("not a whole multiple"), std::string::npos) << r.output;
}

TEST_F(CliEvaluate, MeshProtocolErrorsAndMissingFiles) {
  const std::string name = data::Dataset(kSampleRoot, "test_list_3d.txt", sample_options()).name(0);
  // A truncated PLY: exit 2 and one line naming the file.
  const std::string corrupt = eval::mesh_prediction_path(dir_ + "/corrupt", name);
  fs::create_directories(fs::path(corrupt).parent_path());
  std::ofstream(corrupt) << "ply\nformat binary_little_endian 1.0\nelement vertex 100\nproperty float x\nend_header\n";
  RunResult r = run_cli("evaluate --gt-root " + kSampleRoot + " --pred-root " + dir_ +
                        "/corrupt --pred-format ply --list test_list_3d.txt");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  const size_t at = r.output.find("error: " + corrupt);
  ASSERT_NE(at, std::string::npos) << r.output;
  EXPECT_EQ(r.output.find('\n', at), r.output.size() - 1) << r.output;

  // No PLY for a listed image: an empty prediction, named (as for npz files).
  fs::create_directories(dir_ + "/none");
  r = run_cli("evaluate --gt-root " + kSampleRoot + " --pred-root " + dir_ +
              "/none --pred-format ply --voxel-size 0.06 --list test_list_3d.txt --json " + dir_ + "/m.json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json m = read_json(dir_ + "/m.json");
  EXPECT_EQ(m["missing_predictions"], nlohmann::json::array({name}));
  EXPECT_DOUBLE_EQ(m["prq"].get<double>(), 0.0);
  EXPECT_NE(r.output.find("prediction_0001.ply"), std::string::npos) << r.output;
}

namespace {

// The row PRQ of `method` in a paper_tables.md ("| full | 5.72 | ..."), or "" without such a row.
std::string table_prq(const std::string& md, const std::string& method) {
  const std::string head = "| " + method + " | ";
  const size_t at = md.find(head);
  if (at == std::string::npos) return "";
  const size_t from = at + head.size();
  return md.substr(from, md.find(' ', from) - from);
}

}  // namespace

// paper-tables keeps each finished row and a rerun reuses it only for the same model bytes,
// data, list and settings, so a run stopped after hours goes on where it was: the kept row of
// "full" is altered to PRQ 77 and the rerun prints 77 (it did not recompute), a different
// inference setting recomputes it, and an unreadable row file is computed again.
TEST_F(CliEvaluate, PaperTablesReuseFinishedRowsOnlyForTheSameInputs) {
  const std::string base = "paper-tables --data-root " + std::string(P3D_SAMPLES_DIR) +
                           "/front3d-furniture --list train_list_3d.txt --out " + dir_ + "/pt";
  RunResult r = run_cli(base);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(r.output.find("reused"), std::string::npos) << r.output;
  const std::string full = dir_ + "/pt/rows/full.json";
  for (const char* row : {"backprojection", "full", "full_gt_depth"})
    EXPECT_TRUE(fs::exists(dir_ + "/pt/rows/" + row + ".json")) << row;
  EXPECT_FALSE(fs::exists(dir_ + "/pt/rows/ic.json"));  // no --model-ic: no row
  nlohmann::json kept = read_json(full);
  const double prq = kept["result"]["prq"].get<double>();
  EXPECT_EQ(kept["inputs"]["list"], "train_list_3d.txt");
  EXPECT_EQ(kept["inputs"]["model_crc32"].get<std::string>().size(), 8u);
  char expected[32];
  std::snprintf(expected, sizeof(expected), "%.2f", prq);
  EXPECT_EQ(table_prq(file_text(dir_ + "/pt/paper_tables.md"), "full"), expected);

  kept["result"]["prq"] = 77.0;
  std::ofstream(full) << kept.dump(2);
  r = run_cli(base);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("full: reused " + full), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("back-projection (w/o 3D): reused"), std::string::npos) << r.output;
  EXPECT_EQ(table_prq(file_text(dir_ + "/pt/paper_tables.md"), "full"), "77.00");
  EXPECT_EQ(read_json(dir_ + "/pt/paper_tables.json")["methods"]["full"]["prq"].get<double>(), 77.0);

  // Another inference setting is another result: every row is computed again.
  r = run_cli(base + " --set model3d.prune_threshold=0.5");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(r.output.find("reused"), std::string::npos) << r.output;
  EXPECT_NE(table_prq(file_text(dir_ + "/pt/paper_tables.md"), "full"), "77.00");
  EXPECT_EQ(read_json(full)["inputs"]["settings"], nlohmann::json::array({"model3d.prune_threshold=0.5"}));

  std::ofstream(full) << "{\"inputs\": ";  // cut short
  r = run_cli(base + " --set model3d.prune_threshold=0.5");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(r.output.find("full: reused"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("full, ground-truth depth: reused"), std::string::npos) << r.output;
  EXPECT_EQ(read_json(full)["result"]["prq"].get<double>(), read_json(dir_ + "/pt/paper_tables.json")["methods"]["full"]["prq"].get<double>());
}

// `reconstruct --pred-root` with --ground-truth-depth / --ground-truth-instances writes the
// predictions behind paper-tables' oracle rows: `evaluate` of those files at the model grid's
// 6 cm gives each row's PRQ / RSQ / RRQ. Without --pred-root the flags are refused.
TEST_F(CliEvaluate, GroundTruthLiftedPredictionsScoreAsThePaperTablesOracleRows) {
  const std::string root = std::string(P3D_SAMPLES_DIR) + "/front3d-furniture";
  RunResult r = run_cli("paper-tables --data-root " + root + " --list train_list_3d.txt --oracle-instances --out " + dir_ + "/pt");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json methods = read_json(dir_ + "/pt/paper_tables.json")["methods"];
  const std::vector<std::pair<std::string, std::string>> rows{{"full", ""},
                                                              {"full_gt_depth", " --ground-truth-depth"},
                                                              {"full_gt_instances", " --ground-truth-instances"},
                                                              {"full_gt_depth_instances", " --ground-truth-depth --ground-truth-instances"}};
  std::set<double> distinct;
  for (const auto& [row, flags] : rows) {
    const std::string pred = dir_ + "/pred_" + row;
    r = run_cli("reconstruct --pred-root " + pred + " --data-root " + root + " --list train_list_3d.txt" + flags);
    ASSERT_EQ(r.exit_code, 0) << row << "\n" << r.output;
    r = run_cli("evaluate --gt-root " + root + " --pred-root " + pred + " --list train_list_3d.txt --voxel-size 0.06 --json " +
                pred + ".json");
    ASSERT_EQ(r.exit_code, 0) << row << "\n" << r.output;
    const nlohmann::json e = read_json(pred + ".json");
    for (const char* k : {"prq", "rsq", "rrq", "prq_things", "prq_stuff"})
      EXPECT_NEAR(e[k].get<double>(), methods[row][k].get<double>(), 1e-9) << row << " " << k;
    distinct.insert(e["prq"].get<double>());
  }
  EXPECT_GE(distinct.size(), 3u) << "the flags changed nothing";
  r = run_cli("reconstruct " + root + "/synth-4-00000/rgb_0000.png --out " + dir_ + "/photo --ground-truth-depth");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("--ground-truth-depth and --ground-truth-instances need --pred-root"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(dir_ + "/photo"));
}
