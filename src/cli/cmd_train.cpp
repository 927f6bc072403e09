// SPDX-License-Identifier: MIT
#include <iostream>

#include "cli/commands.h"
#include "core/blas_check.h"
#include "core/config.h"
#include "core/error.h"
#include "train/trainer2d.h"
#include "train/report.h"
#include "train/trainer3d.h"

namespace p3d::cli {

namespace {

Command add_train(CLI::App& app) {
  auto* cmd = app.add_subcommand("train", "Train a stage of the model (2d: ResNet-18 + depth + Mask R-CNN; 3d: lifting + sparse 3D network on a frozen 2D model)");
  struct Args {
    std::string stage, config = "paper", data_root, out_dir, model2d = std::string(P3D_SOURCE_DIR) + "/models/model2d_cpu.pt",
                init;
    bool resume = false;
    int64_t iterations = 0;
  };
  auto args = std::make_shared<Args>();
  cmd->add_option("--stage", args->stage, "Stage to train")->required()->check(CLI::IsMember({"2d", "3d"}));
  cmd->add_option("--config", args->config, "Config name (configs/<name>.json) or path")->capture_default_str();
  cmd->add_option("--data-root", args->data_root, "Dataset root holding <scene_id>/ folders and the file lists")->required();
  cmd->add_option("--out", args->out_dir, "Run folder: checkpoint.pt, losses.csv, validation.jsonl")->required();
  cmd->add_option("--model2d", args->model2d, "3d: the frozen 2D model file (default: the shipped one)")->capture_default_str();
  auto* model2d = cmd->get_option("--model2d");
  auto* resume = cmd->add_flag("--resume", args->resume, "Continue from RUN_DIR/checkpoint.pt");
  cmd->add_option("--init", args->init,
                  "3d: start from a panoptic model file (both stages) and continue the schedule at the iterations "
                  "it was trained for, with a new optimizer state (e.g. the shipped model on new data)")
      ->check(CLI::ExistingFile)
      ->excludes(resume)
      ->excludes(model2d);
  cmd->add_option("--iterations", args->iterations, "Override the config's iteration count (0: keep)");
  return {cmd, [args]() {
    warn_if_reference_blas();
    const Config config = Config::load(args->config);
    P3D_CHECK_INPUT(args->init.empty() || args->stage == "3d", "train: --init is for --stage 3d");
    train::set_run_command(command_line());  // written to command.txt when the loop starts
    if (args->stage == "3d") {
      const auto r = train::train_3d(config, args->model2d, args->data_root, args->out_dir, args->resume, args->iterations,
                                     args->init);
      std::cout << "train 3d: " << r.iterations_done << " iterations; checkpoint " << args->out_dir << "/checkpoint.pt";
      if (!r.logged_totals.empty()) std::cout << "; last logged total loss " << r.logged_totals.back();
      std::cout << "\n";
      return r.stopped_by_signal ? 128 + r.stopped_by_signal : 0;
    }
    const auto r = train::train_2d(config, args->data_root, args->out_dir, args->resume, args->iterations);
    std::cout << "train 2d: " << r.iterations_done << " iterations; checkpoint " << args->out_dir << "/checkpoint.pt";
    if (!r.logged_totals.empty()) std::cout << "; last logged total loss " << r.logged_totals.back();
    std::cout << "\n";
    return r.stopped_by_signal ? 128 + r.stopped_by_signal : 0;  // the shell's code for a signalled run
  }};
}

}  // namespace

P3D_REGISTER_COMMAND("train", add_train);

}  // namespace p3d::cli
