// SPDX-License-Identifier: MIT
#pragma once

#include <CLI/CLI.hpp>
#include <functional>

namespace p3d::cli {

/// Each subcommand registers itself on the app and returns itself with the action to run when
/// it was selected (the action returns the exit code).
struct Command {
  CLI::App* app = nullptr;
  std::function<int()> run;
};

Command add_inspect(CLI::App& app);
Command add_make_sample(CLI::App& app);
Command add_doctor(CLI::App& app);

}  // namespace p3d::cli
