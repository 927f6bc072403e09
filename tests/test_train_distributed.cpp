// SPDX-License-Identifier: MIT
// Data-parallel training (src/train/data_parallel, `train --world-size`): the loss of a batch split
// across ranks is the whole batch's loss and its summed gradients the whole batch's gradients
// (float64, two ranks as threads); two `panoptic3d train` processes with batch 2 end with the
// weights of one process with batch 2, for the 2D and the 3D stage; rank 0's checkpoints resume
// on one rank and on two; a killed rank makes the other exit non-zero; a stop signal to one rank
// stops both at the same iteration with a checkpoint.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <future>
#include <thread>

#include "core/loss_terms.h"
#include "core/module_state.h"
#include "model2d/model2d.h"
#include "reconstruct/model_file.h"
#include "test_models.h"
#include "test_util.h"
#include "train/data_parallel.h"

using namespace p3d;
namespace fs = std::filesystem;

namespace {

// Ports of this process's own (ctest runs tests two at a time; test_distributed uses 20000 and up).
int test_port(int k) { return 10000 + static_cast<int>(::getpid() % 2500) * 4 + k; }

std::string temp_dir(const std::string& name) {
  const std::string d = ::testing::TempDir() + "/p3d_dp_" + name;
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

std::string write_config(const std::string& dir, const nlohmann::json& config) {
  const std::string path = dir + "/config.json";
  std::ofstream(path) << config.dump(2);
  return path;
}

// Runs `panoptic3d <args>` once per rank of a job of `ranks` processes on localhost, all at the
// same time, each with one LibTorch thread and its output in DIR/rank_<r>.log; `args_of(r)` is
// rank r's own arguments. Returns each rank's exit code and output.
std::vector<test::RunResult> run_job(const std::string& dir, int ranks, int port,
                                     const std::function<std::string(int)>& args_of) {
  std::string script;
  for (int r = 0; r < ranks; ++r)
    script += "P3D_THREADS=1 " + std::string(P3D_CLI_PATH) + " " + args_of(r) + " --world-size " +
              std::to_string(ranks) + " --rank " + std::to_string(r) + " --master 127.0.0.1:" + std::to_string(port) +
              " --timeout 60 > " + dir + "/rank_" + std::to_string(r) + ".log 2>&1 & p" + std::to_string(r) + "=$!; ";
  for (int r = 0; r < ranks; ++r) script += "wait $p" + std::to_string(r) + "; echo $?; ";
  FILE* pipe = ::popen(("sh -c '" + script + "'").c_str(), "r");
  std::vector<test::RunResult> out(static_cast<size_t>(ranks));
  for (int r = 0; r < ranks; ++r) {
    if (std::fscanf(pipe, "%d", &out[static_cast<size_t>(r)].exit_code) != 1) break;
    std::ifstream log(dir + "/rank_" + std::to_string(r) + ".log");
    out[static_cast<size_t>(r)].output.assign(std::istreambuf_iterator<char>(log), std::istreambuf_iterator<char>());
  }
  ::pclose(pipe);
  return out;
}

template <class Module>
double max_difference(const Module& a, const Module& b) {
  double m = 0;
  const auto pb = b->named_parameters();
  for (const auto& p : a->named_parameters()) m = std::max(m, (p.value() - pb[p.key()]).abs().max().template item<double>());
  return m;
}

}  // namespace

// The exact arithmetic: a batch of 4 items split 2 + 2 (in uneven term counts) over two ranks
// gives, after loss_part + reduce_gradients, the loss and the gradients of the whole batch in one
// process, in float64; a parameter no rank's loss reaches keeps no gradient.
TEST(DataParallel, SplitBatchGivesTheWholeBatchLossAndGradients) {
  torch::manual_seed(3);
  const torch::Tensor x = torch::randn({4, 5}, torch::kDouble), y = torch::randn({4}, torch::kDouble);
  const torch::Tensor w0 = torch::randn({5}, torch::kDouble);
  // Term "fit": mean over items of (x w - y)^2; term "norm": mean over the items' entries of
  // |x * w| for items 1..3 only (item 0 has none), weight 0.5.
  auto terms_of = [&](const std::vector<int64_t>& items, const torch::Tensor& w) {
    const torch::Tensor idx = torch::tensor(items, torch::kLong);
    const torch::Tensor xs = x.index_select(0, idx), ys = y.index_select(0, idx);
    LossTerms t;
    t.add("fit", (xs.matmul(w) - ys).pow(2).mean(), static_cast<double>(items.size()));
    std::vector<int64_t> rest;
    for (int64_t i : items)
      if (i > 0) rest.push_back(i);
    const torch::Tensor xr = x.index_select(0, torch::tensor(rest, torch::kLong));
    const double n = static_cast<double>(xr.numel());
    t.add("norm", n > 0 ? (xr * w).abs().mean() : torch::zeros({}, torch::kDouble), n, 0.5);
    return t;
  };
  torch::Tensor w_all = w0.clone().requires_grad_(true);
  const LossTerms all = terms_of({0, 1, 2, 3}, w_all);
  const double loss_all = all.total().item<double>();
  all.total().backward();
  const int port = test_port(0);
  auto rank_run = [&](int rank) {
    train::DistributedOptions o;
    o.world_size = 2;
    o.rank = rank;
    o.master_port = port;
    o.timeout = std::chrono::seconds(30);
    train::DataParallel dp(o);
    EXPECT_EQ(dp.slots(4), (rank == 0 ? std::vector<int64_t>{0, 2} : std::vector<int64_t>{1, 3}));
    torch::Tensor w = w0.clone().requires_grad_(true), unused = torch::zeros({2}, torch::kDouble).requires_grad_(true);
    std::map<std::string, double> logged;
    // Rank 0 holds items 0 and 2 (one "norm" item), rank 1 items 1 and 3.
    const torch::Tensor part = dp.loss_part(terms_of(dp.slots(4), w), logged);
    part.backward();
    dp.reduce_gradients({w, unused});
    EXPECT_NEAR(logged.at("total"), loss_all, 1e-12);
    EXPECT_NEAR(logged.at("norm"), all.terms.at("norm").mean.item<double>(), 1e-12);
    EXPECT_LT((w.grad() - w_all.grad()).abs().max().item<double>(), 1e-12);
    EXPECT_FALSE(unused.grad().defined());
  };
  auto other = std::async(std::launch::async, rank_run, 1);
  rank_run(0);
  other.get();
  // One process: the local loss unchanged.
  train::DataParallel one;
  std::map<std::string, double> logged;
  torch::Tensor w = w0.clone().requires_grad_(true);
  EXPECT_NEAR(one.loss_part(terms_of({0, 1, 2, 3}, w), logged).item<double>(), loss_all, 1e-15);
  EXPECT_NEAR(logged.at("total"), loss_all, 1e-15);
  // Shares of a global batch: rank, rank + N, ...; fewer items than ranks is refused.
  train::DistributedOptions three;
  three.world_size = 3;
  three.rank = 1;
  EXPECT_EQ(train::batch_slots(7, three), (std::vector<int64_t>{1, 4}));
  three.rank = 2;
  const std::string e = test::input_error_of([&] { train::batch_slots(2, three); });
  EXPECT_NE(e.find("a batch of 2 cannot be shared by 3 ranks"), std::string::npos) << e;
}

namespace {

// The weights after 3 iterations of batch 2: one process, two ranks, and runs of 2 iterations
// resumed for the third on the other number of ranks. `load` reads a run's checkpoint.
template <class Load>
void expect_ranks_train_alike(const std::string& name, const std::string& args, const Load& load, double tolerance) {
  const std::string dir = temp_dir(name);
  // Every run on one LibTorch thread, as each rank is: with OMP_WAIT_POLICY=PASSIVE in the
  // environment a one-process run would take both cores, and the weight gradients' per-thread
  // partial sums would round differently (Adam turns that into lr-sized steps on weights whose
  // gradient is near zero: 8e-5 after 3 iterations).
  const char* threads_before = std::getenv("P3D_THREADS");
  const std::string saved = threads_before != nullptr ? threads_before : "";
  ::setenv("P3D_THREADS", "1", 1);
  auto run = [&](const std::string& out, int ranks, int iterations, bool resume, int port) {
    const std::string a = args + " --out " + dir + "/" + out + " --iterations " + std::to_string(iterations) +
                          (resume ? " --resume" : "");
    if (ranks == 1) {
      const test::RunResult r = test::run_cli(a);
      EXPECT_EQ(r.exit_code, 0) << r.output;
      return;
    }
    for (const test::RunResult& r : run_job(dir, ranks, port, [&](int) { return a; }))
      EXPECT_EQ(r.exit_code, 0) << r.output;
  };
  run("one", 1, 3, false, 0);
  run("two", 2, 3, false, test_port(1));
  run("two_then_one", 2, 2, false, test_port(2));
  run("two_then_one", 1, 3, true, 0);
  run("one_then_two", 1, 2, false, 0);
  fs::copy_file(dir + "/one_then_two/checkpoint.pt", dir + "/after_2.pt");
  run("one_then_two", 2, 3, true, test_port(3));
  if (threads_before != nullptr) {
    ::setenv("P3D_THREADS", saved.c_str(), 1);
  } else {
    ::unsetenv("P3D_THREADS");
  }
  const auto one = load(dir + "/one/checkpoint.pt");
  const auto start = load(dir + "/after_2.pt");
  for (const char* other : {"two", "two_then_one", "one_then_two"}) {
    const double d = max_difference(one, load(dir + "/" + other + "/checkpoint.pt"));
    EXPECT_LT(d, tolerance) << other;
    std::cout << name << ": one rank vs " << other << ": max weight difference " << d << "\n";
  }
  // The third iteration moved the weights far more than that (the equality is not of untouched ones).
  EXPECT_GT(max_difference(one, start), 50 * tolerance);
  // Only rank 0 wrote: the log has a row per iteration, once.
  std::ifstream csv(dir + "/two/losses.csv");
  std::string line;
  int rows = -1;
  while (std::getline(csv, line)) ++rows;
  EXPECT_EQ(rows, 3);
  fs::remove_all(dir);
}

}  // namespace

TEST(DataParallel, TwoProcessesTrainThe2dStageAsOne) {
  const std::string dir = temp_dir("cfg2d");
  nlohmann::json c = test::tiny_model2d_config();
  c["train2d"]["batch_size"] = 2;
  c["train2d"]["checkpoint_every"] = 1;
  c["train2d"]["validate_every"] = 1000;
  c["train2d"]["float64"] = true;
  const std::string args = "train --stage 2d --config " + write_config(dir, c) + " --data-root " +
                           std::string(P3D_SAMPLES_DIR) + "/front3d-boxroom";
  // The checkpoints hold float64 weights (a float64 run's); compared as such.
  const auto load = [](const std::string& p) {
    model2d::Model2d m = model2d::load_model2d(p);
    m->to(torch::kDouble);
    torch::serialize::InputArchive a = open_archive(p);
    model2d::read_model_state(m, a, p);
    return m;
  };
  expect_ranks_train_alike("2d", args, load, 1e-10);
}

TEST(DataParallel, TwoProcessesTrainThe3dStageAsOne) {
  const std::string dir = temp_dir("cfg3d");
  nlohmann::json c = test::tiny_model_config();
  c["train3d"]["batch_size"] = 2;
  c["train3d"]["validate_every"] = 1000;
  c["train3d"]["float64"] = true;
  const std::string args = "train --stage 3d --config " + write_config(dir, c) + " --model2d " + test::kShippedModel2d +
                           " --data-root " + std::string(P3D_SAMPLES_DIR) + "/front3d-furniture";
  const auto load = [](const std::string& p) {
    model3d::Model3d m = reconstruct::load_panoptic_model(p).model3d;
    m->to(torch::kDouble);
    torch::serialize::InputArchive a = open_archive(p), stored;
    a.read("model3d", stored);
    read_module_state(*m, stored, p);
    return m;
  };
  // 1e-8 rather than the 2D stage's 1e-10: one process and two ranks sum each gradient in another
  // order, and on weights whose gradient is near zero Adam's step lr * g / (sqrt(v) + eps) magnifies
  // that rounding (1.9e-9 after 3 iterations with the 2D model shipped on 2026-12-22; the earlier
  // one stayed under 1e-10). A wrong split of the batch or a missing reduction moves weights by ~lr.
  expect_ranks_train_alike("3d", args, load, 1e-8);
}

namespace {

// Starts rank r of a 2-rank `panoptic3d <args>` job (one LibTorch thread, output in `log`).
pid_t start_rank(const std::string& args, int r, int port, const std::string& log) {
  const pid_t pid = ::fork();
  if (pid == 0) {
    const std::string cmd = "P3D_THREADS=1 exec " + std::string(P3D_CLI_PATH) + " " + args + " --world-size 2 --rank " +
                            std::to_string(r) + " --master 127.0.0.1:" + std::to_string(port) + " --timeout 20 > " +
                            log + " 2>&1";
    ::execl("/bin/sh", "sh", "-c", cmd.c_str(), static_cast<char*>(nullptr));
    ::_exit(127);
  }
  return pid;
}

// Waits until `csv` has `rows` lines after its header (at most a minute).
void wait_for_rows(const std::string& csv, int rows) {
  for (int i = 0; i < 600; ++i) {
    std::ifstream in(csv);
    if (std::count(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>(), '\n') > rows) return;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
}

std::string read_text(const std::string& path) {
  std::ifstream in(path);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

// The tiny 2D config at batch 2 training "forever" into DIR/run.
std::string endless_2d_args(const std::string& dir) {
  nlohmann::json c = test::tiny_model2d_config();
  c["train2d"]["batch_size"] = 2;
  c["train2d"]["checkpoint_every"] = 100000;
  c["train2d"]["validate_every"] = 100000;
  return "train --stage 2d --config " + write_config(dir, c) + " --data-root " + std::string(P3D_SAMPLES_DIR) +
         "/front3d-boxroom --out " + dir + "/run --iterations 100000";
}

}  // namespace

// A rank killed while training: the other fails with a one-line reason that names it and the
// collective, and exits non-zero; nothing hangs.
TEST(DataParallel, AKilledRankMakesTheOtherExitNamingIt) {
  const std::string dir = temp_dir("kill");
  const std::string args = endless_2d_args(dir);
  const int port = test_port(0);
  const auto t0 = std::chrono::steady_clock::now();
  const pid_t rank0 = start_rank(args, 0, port, dir + "/rank_0.log");
  const pid_t rank1 = start_rank(args, 1, port, dir + "/rank_1.log");
  wait_for_rows(dir + "/run/losses.csv", 3);
  ::kill(rank1, SIGKILL);
  int status = 0;
  ::waitpid(rank1, &status, 0);
  ASSERT_EQ(::waitpid(rank0, &status, 0), rank0);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_TRUE(WIFEXITED(status));
  EXPECT_NE(WEXITSTATUS(status), 0);
  EXPECT_LT(seconds, 60 + 20);
  const std::string out = read_text(dir + "/rank_0.log");
  EXPECT_NE(out.find("distributed: rank 0 of 2: allreduce failed (did rank 1 stop?)"), std::string::npos) << out;
  fs::remove_all(dir);
}

// SIGTERM to one rank: every rank stops after the same iteration, rank 0 writes the checkpoint of
// that iteration, both exit with 128 + 15.
TEST(DataParallel, AStopSignalToOneRankStopsEveryRankWithACheckpoint) {
  const std::string dir = temp_dir("stop");
  const std::string args = endless_2d_args(dir);
  const int port = test_port(1);
  const pid_t rank0 = start_rank(args, 0, port, dir + "/rank_0.log");
  const pid_t rank1 = start_rank(args, 1, port, dir + "/rank_1.log");
  wait_for_rows(dir + "/run/losses.csv", 3);
  ::kill(rank1, SIGTERM);
  int status0 = 0, status1 = 0;
  ASSERT_EQ(::waitpid(rank1, &status1, 0), rank1);
  ASSERT_EQ(::waitpid(rank0, &status0, 0), rank0);
  ASSERT_TRUE(WIFEXITED(status0) && WIFEXITED(status1));
  EXPECT_EQ(WEXITSTATUS(status0), 128 + SIGTERM) << read_text(dir + "/rank_0.log");
  EXPECT_EQ(WEXITSTATUS(status1), 128 + SIGTERM) << read_text(dir + "/rank_1.log");
  // Both name the same iteration; the checkpoint is of it.
  auto iterations_of = [](const std::string& out) {
    const size_t at = out.rfind("train 2d: ");
    return at == std::string::npos ? -1 : std::stoll(out.substr(at + 10));
  };
  const int64_t done0 = iterations_of(read_text(dir + "/rank_0.log"));
  EXPECT_GT(done0, 2);
  EXPECT_EQ(iterations_of(read_text(dir + "/rank_1.log")), done0);
  torch::serialize::InputArchive a = open_archive(dir + "/run/checkpoint.pt");
  torch::Tensor it;
  ASSERT_TRUE(a.try_read("iteration", it));
  EXPECT_EQ(it.item<int64_t>(), done0);
  fs::remove_all(dir);
}
