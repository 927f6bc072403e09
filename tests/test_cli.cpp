// SPDX-License-Identifier: MIT
// The CLI as a user meets it: exit codes, one-line errors naming the file at fault, and the
// inspect summary of the shipped sample.
#include <gtest/gtest.h>
#include <sched.h>

#include "model2d/autocast.h"
#include "sparse/ops.h"
#include "test_util.h"

#include <array>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>

namespace fs = std::filesystem;

namespace {

using p3d::test::RunResult;
using p3d::test::run_cli;
using p3d::test::file_text;

int count_lines(const std::string& s) {
  int n = 0;
  for (char c : s) n += c == '\n';
  return n;
}

const std::string kSampleRoot = std::string(P3D_SAMPLES_DIR) + "/front3d-boxroom";

}  // namespace

TEST(Cli, VersionAndHelp) {
  const RunResult v = run_cli("--version");
  EXPECT_EQ(v.exit_code, 0);
  EXPECT_NE(v.output.find("panoptic3d 0."), std::string::npos) << v.output;
  for (const char* cmd : {"inspect", "make-sample", "doctor"}) {
    const RunResult h = run_cli(std::string(cmd) + " --help");
    EXPECT_EQ(h.exit_code, 0) << cmd;
    EXPECT_NE(h.output.find("Usage"), std::string::npos) << cmd;
  }
}

// doctor names the sparse convolution's SIMD target, which P3D_SIMD_TARGET picks; a name the
// CPU does not run is a one-line input error.
TEST(Cli, DoctorNamesTheSimdTargetOfTheEnvironment) {
  const std::string fallback = p3d::sparse::simd_targets().back();
  ::setenv("P3D_SIMD_TARGET", fallback.c_str(), 1);
  RunResult r = run_cli("doctor");
  EXPECT_NE(r.output.find("sparse conv SIMD target: " + fallback + " (this CPU and build: "),
            std::string::npos)
      << r.output;
  // The line scripts/ablation_2d.sh reads (whether cpu_bf16 can train here).
  EXPECT_NE(r.output.find(std::string("\nbfloat16 convolutions (LibTorch oneDNN): ") +
                          (p3d::model2d::bfloat16_convolutions_available() ? "yes\n" : "no\n")),
            std::string::npos)
      << r.output;
  ::setenv("P3D_SIMD_TARGET", "avx9", 1);
  r = run_cli("doctor");
  ::unsetenv("P3D_SIMD_TARGET");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("panoptic3d: error: sparse: P3D_SIMD_TARGET 'avx9' is not a SIMD target"),
            std::string::npos)
      << r.output;
}

TEST(Cli, DoctorSaysHowManyThreadsTheWaitPolicyGives) {
  // The variables that choose (core/runtime.h), saved and cleared; restored at the end.
  std::vector<std::pair<std::string, std::optional<std::string>>> saved;
  for (const char* v : {"OMP_WAIT_POLICY", "P3D_THREADS", "OMP_NUM_THREADS"}) {
    const char* value = std::getenv(v);
    saved.emplace_back(v, value ? std::optional<std::string>(value) : std::nullopt);
    ::unsetenv(v);
  }
  cpu_set_t set;
  CPU_ZERO(&set);
  ASSERT_EQ(sched_getaffinity(0, sizeof(set), &set), 0);
  // libgomp reads the policy when it is loaded, so only the environment the process starts with counts.
  RunResult r = run_cli("doctor");
  EXPECT_NE(r.output.find("\ntensor threads: 1 (OpenMP wait policy unset;"), std::string::npos) << r.output;
  ::setenv("OMP_WAIT_POLICY", "passive", 1);
  r = run_cli("doctor");
  EXPECT_NE(r.output.find("\ntensor threads: " + std::to_string(CPU_COUNT(&set)) + " (OpenMP wait policy passive;"),
            std::string::npos)
      << r.output;
  ::setenv("P3D_THREADS", "1", 1);
  r = run_cli("doctor");
  EXPECT_NE(r.output.find("\ntensor threads: 1 (OpenMP wait policy passive;"), std::string::npos) << r.output;
  for (const auto& [name, value] : saved) {
    if (value) ::setenv(name.c_str(), value->c_str(), 1);
    else ::unsetenv(name.c_str());
  }
}

TEST(Cli, BadUsageIsOneLineAndExitCode2) {
  for (const char* args : {"", "no-such-command", "inspect --sample a/b", "inspect --data-root x --sample a/b --json j --out o --dataset nope"}) {
    const RunResult r = run_cli(args);
    EXPECT_EQ(r.exit_code, 2) << args << ": " << r.output;
    EXPECT_EQ(count_lines(r.output), 1) << args << ": " << r.output;
    EXPECT_EQ(r.output.rfind("panoptic3d: error: ", 0), 0u) << r.output;
  }
}

TEST(Cli, MissingAndCorruptInputsNameTheFile) {
  const std::string tmp = ::testing::TempDir() + "/p3d_cli_" + std::to_string(::getpid());
  fs::remove_all(tmp);
  fs::create_directories(tmp);
  RunResult r = run_cli("inspect --data-root " + tmp + "/absent --sample s/0001 --json " + tmp + "/a.json --out " + tmp);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find(tmp + "/absent"), std::string::npos) << r.output;

  // A copy of the shipped sample with a truncated geometry file.
  const std::string root = tmp + "/root";
  fs::copy(kSampleRoot, root, fs::copy_options::recursive);
  const std::string geometry = root + "/boxroom-1/geometry_0001.npz";
  fs::resize_file(geometry, fs::file_size(geometry) / 2);
  {
    std::ofstream keep(tmp + "/summary.json");
    keep << "previous";
  }
  r = run_cli("inspect --data-root " + root + " --sample boxroom-1/0001 --json " + tmp + "/summary.json --out " + tmp);
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_EQ(count_lines(r.output), 1) << r.output;
  EXPECT_NE(r.output.find("geometry_0001.npz"), std::string::npos) << r.output;
  // Nothing already written is lost.
  EXPECT_EQ(file_text(tmp + "/summary.json"), "previous");

  r = run_cli("inspect --data-root " + root + " --sample boxroom-1/0001 --json " + tmp + "/x.json --out " + tmp +
              " --config " + tmp + "/nope.json");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("nope.json"), std::string::npos) << r.output;
  fs::remove_all(tmp);
}

TEST(Cli, InspectOfTheShippedSample) {
  const std::string out = ::testing::TempDir() + "/p3d_inspect_" + std::to_string(::getpid());
  fs::remove_all(out);
  const RunResult r = run_cli("inspect --data-root " + kSampleRoot + " --sample boxroom-1/0001 --json " + out +
                              "/summary.json --out " + out);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::ifstream in(out + "/summary.json");
  const nlohmann::json j = nlohmann::json::parse(in);
  EXPECT_EQ(j["image_width"], 320);
  EXPECT_EQ(j["image_height"], 240);
  EXPECT_GT(j["depth_min"].get<double>(), 0.4);
  EXPECT_LT(j["depth_max"].get<double>(), 8.0);
  EXPECT_GE(j["num_instances_2d"].get<int>(), 2);
  EXPECT_EQ(j["instances_2d"].size(), j["num_instances_2d"].get<size_t>());
  for (const auto& inst : j["instances_2d"]) {
    EXPECT_GE(inst["pixels"].get<int>(), 200);
    EXPECT_GE(inst["semantic"].get<int>(), 1);
    EXPECT_LE(inst["semantic"].get<int>(), 9);
  }
  int64_t total = 0;
  for (const auto& [cls, n] : j["surface_semantic_counts"].items()) total += n.get<int64_t>();
  EXPECT_EQ(total, j["surface_voxels"].get<int64_t>());
  EXPECT_GT(j["surface_semantic_counts"]["10"].get<int64_t>(), 0);  // walls
  EXPECT_GT(j["surface_semantic_counts"]["11"].get<int64_t>(), 0);  // floor
  // The generator's distances and the reader's back-projection agree (DESIGN: 99% on real data).
  EXPECT_GT(j["backprojection_hit_rate"].get<double>(), 0.97);
  // Depth, 2D labels and 3D labels agree in the 3D-Front orientation (0.996 on this sample).
  EXPECT_GT(j["backprojection_label_agreement"].get<double>(), 0.98);
  EXPECT_GT(j["backprojection_labelled_pixels"].get<int64_t>(), j["backprojected_pixels"].get<int64_t>() * 9 / 10);
  EXPECT_GT(j["frustum_voxels"].get<int64_t>(), 2000000);
  for (const char* f : {"gt_semantic.ply", "gt_instance.ply", "depth_points.ply"})
    EXPECT_GT(fs::file_size(out + "/" + f), 1000u) << f;
  fs::remove_all(out);
}
