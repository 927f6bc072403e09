// SPDX-License-Identifier: MIT
#include <iostream>

#include "cli/commands.h"
#include "train/report.h"

namespace p3d::cli {
namespace {

Command add_report(CLI::App& app) {
  auto* cmd = app.add_subcommand(
      "report", "Write a self-contained HTML report (uPlot, offline) of training runs: losses, learning rate, validation metrics");
  struct Args {
    std::vector<std::string> runs;
    std::string out;
  };
  auto args = std::make_shared<Args>();
  cmd->add_option("RUN_DIR", args->runs, "Run folder(s) of train (losses.csv, validation.jsonl); several: curves overlaid")
      ->required();
  cmd->add_option("--out", args->out, "HTML file to write (default: the first RUN_DIR/report.html)");
  return {cmd, [args]() {
    const std::string out = args->out.empty() ? args->runs.front() + "/report.html" : args->out;
    train::write_report(args->runs, out);
    std::cout << "report: " << out << "\n";
    return 0;
  }};
}

}  // namespace

P3D_REGISTER_COMMAND("report", add_report);

}  // namespace p3d::cli
