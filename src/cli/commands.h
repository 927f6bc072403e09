// SPDX-License-Identifier: MIT
#pragma once

#include <CLI/CLI.hpp>
#include <functional>
#include <string>
#include <utility>
#include <vector>

namespace p3d::cli {

/// Each subcommand registers itself on the app and returns itself with the action to run when
/// it was selected (the action returns the exit code).
struct Command {
  CLI::App* app = nullptr;
  std::function<int()> run;
};

using CommandFactory = Command (*)(CLI::App& app);

/// This process's command line, each argument shell-quoted where needed (run folders record it).
const std::string& command_line();

/// All registered subcommands, sorted by name (so --help lists them alphabetically).
std::vector<std::pair<std::string, CommandFactory>>& command_registry();

/// Registers a subcommand from its own translation unit (src/cli/cmd_<name>.cpp), so adding a
/// command touches no shared file. The CLI sources are compiled into the executable itself,
/// not the library, so the static registrations are never dropped by the linker.
struct RegisterCommand {
  RegisterCommand(const char* name, CommandFactory factory);
};

#define P3D_REGISTER_COMMAND(name, factory) \
  static const ::p3d::cli::RegisterCommand p3d_register_command_##factory(name, factory)

}  // namespace p3d::cli
