// SPDX-License-Identifier: MIT
#include <chrono>
#include <filesystem>
#include <iostream>

#include "cli/commands.h"
#include "cli/options.h"
#include "core/blas_check.h"
#include "core/config.h"
#include "core/error.h"
#include "core/resources.h"
#include "train/trainer2d.h"
#include "train/report.h"
#include "train/trainer3d.h"

namespace p3d::cli {

namespace {

Command add_train(CLI::App& app) {
  auto* cmd = app.add_subcommand("train", "Train a stage of the model (2d: ResNet-18 + depth + Mask R-CNN; 3d: lifting + sparse 3D network on a frozen 2D model; joint: both fine-tuned together)");
  struct Args {
    std::string stage, config = "paper", data_root, out_dir, model2d = resource_path("models/model2d_cpu.pt"),
                init;
    bool resume = false;
    int64_t iterations = 0;
    int world_size = 0, rank = -1;
    std::string master, dataset;
    double timeout_s = 1800;
  };
  auto args = std::make_shared<Args>();
  cmd->add_option("--stage", args->stage, "Stage to train")->required()->check(CLI::IsMember({"2d", "3d", "joint"}));
  cmd->add_option("--config", args->config, "Config name (configs/<name>.json) or path")->capture_default_str();
  cmd->add_option("--data-root", args->data_root, "Dataset root holding <scene_id>/ folders and the file lists")->required();
  cmd->add_option("--out", args->out_dir, "Run folder: checkpoint.pt, losses.csv, validation.jsonl")->required();
  add_dataset_option(cmd, args->dataset,
                     "the config's data.dataset, else front3d; written into the run's config, and --resume of a 3D "
                     "or joint run keeps the run's");
  cmd->add_option("--model2d", args->model2d, "3d: the frozen 2D model file (default: the shipped one)")->capture_default_str();
  auto* model2d = cmd->get_option("--model2d");
  auto* resume = cmd->add_flag("--resume", args->resume, "Continue from RUN_DIR/checkpoint.pt");
  cmd->add_option("--init", args->init,
                  "3d: start from a panoptic model file (both stages; with --model2d its 2D stage replaced by that "
                  "file's) and continue the schedule at the iterations it was trained for, with a new optimizer state "
                  "(e.g. the shipped model on new data, or on a fine-tuned 2D stage); joint: the "
                  "panoptic model fine-tuned (default: the shipped one) from iteration 0 of train_joint; 2d: a 2D model "
                  "file or checkpoint fine-tuned from iteration 0 of train2d (its input size and anchors may differ "
                  "from the config's, not its weights' shapes)")
      ->check(CLI::ExistingFile)
      ->excludes(resume);
  cmd->add_option("--iterations", args->iterations, "Override the config's iteration count (0: keep)");
  cmd->add_option("--world-size", args->world_size,
                  "Data-parallel processes in the job (default: $WORLD_SIZE, else 1); batch_size is the global batch")
      ->check(CLI::Range(1, 65536));
  cmd->add_option("--rank", args->rank, "This process, 0 .. world size - 1; rank 0 writes the run folder (default: $RANK)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--master", args->master,
                  "HOST:PORT of rank 0, where the ranks meet (default: $MASTER_ADDR:$MASTER_PORT, else 127.0.0.1:29500)");
  cmd->add_option("--timeout", args->timeout_s,
                  "Seconds a rank waits for the others before it fails (longer than rank 0's validation)")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  return {cmd, [args, model2d]() {
    warn_if_reference_blas();
    train::DistributedOptions dist = train::DistributedOptions::from_environment();
    if (args->world_size > 0) dist.world_size = args->world_size;
    if (args->rank >= 0) dist.rank = args->rank;
    if (!args->master.empty()) dist.set_master(args->master);
    dist.check();
    dist.timeout = std::chrono::milliseconds(static_cast<int64_t>(args->timeout_s * 1000));
    Config config = Config::load(args->config);
    if (!args->dataset.empty()) {
      nlohmann::json j = config.json();
      j["data"]["dataset"] = args->dataset;
      config = Config::from_json(std::move(j), config.source());
    }
    P3D_CHECK_INPUT(args->stage != "joint" || model2d->count() == 0,
                    "train --stage joint: both stages come from the panoptic model (--init); --model2d is for --stage 3d");
    P3D_CHECK_INPUT(args->stage != "2d" || model2d->count() == 0,
                    "train --stage 2d: --model2d is for --stage 3d (a 2D model to fine-tune is --init)");
    train::set_run_command(command_line());  // written to command.txt when the loop starts
    // One line for the run: iterations, where the checkpoint is (rank 0) and what a rank of a
    // data-parallel job sent to the others.
    auto report = [&](const char* stage, int64_t done, const std::vector<double>& totals, int64_t bytes, double seconds,
                      int signal) {
      std::cout << "train " << stage << ": " << done << " iterations";
      if (dist.world_size > 1) std::cout << " (rank " << dist.rank << " of " << dist.world_size << ")";
      // (a run asked for no iterations beyond its start writes none)
      const std::string ckpt = args->out_dir + "/checkpoint.pt";
      if (dist.rank == 0 && std::filesystem::exists(ckpt)) std::cout << "; checkpoint " << ckpt;
      if (!totals.empty()) std::cout << "; last logged total loss " << totals.back();
      if (bytes > 0) std::cout << "; gradient all-reduce " << bytes << " bytes sent in " << seconds << " s";
      std::cout << "\n";
      return signal ? 128 + signal : 0;  // the shell's code for a signalled run
    };
    if (args->stage == "3d") {
      // With --init the 2D stage is the file's unless --model2d names another.
      const std::string model2d_path = args->init.empty() || model2d->count() > 0 ? args->model2d : "";
      const auto r = train::train_3d(config, model2d_path, args->data_root, args->out_dir, args->resume,
                                     args->iterations, args->init, dist);
      return report("3d", r.iterations_done, r.logged_totals, r.allreduce_bytes, r.allreduce_seconds, r.stopped_by_signal);
    }
    if (args->stage == "joint") {
      const std::string init =
          args->resume || !args->init.empty() ? args->init : resource_path("models/panoptic_cpu.pt");
      const auto r = train::train_joint(config, init, args->data_root, args->out_dir, args->resume, args->iterations, dist);
      return report("joint", r.iterations_done, r.logged_totals, r.allreduce_bytes, r.allreduce_seconds,
                    r.stopped_by_signal);
    }
    const auto r =
        train::train_2d(config, args->data_root, args->out_dir, args->resume, args->iterations, dist, args->init);
    return report("2d", r.iterations_done, r.logged_totals, r.allreduce_bytes, r.allreduce_seconds, r.stopped_by_signal);
  }};
}

}  // namespace

P3D_REGISTER_COMMAND("train", add_train);

}  // namespace p3d::cli
