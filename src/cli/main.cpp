// SPDX-License-Identifier: MIT
// panoptic3d: command-line entry point. Parses, validates, calls library code, and turns every
// failure into one line on stderr: exit 2 for bad usage or input, 1 for internal errors.
#include <c10/util/Exception.h>

#include <algorithm>
#include <iostream>
#include <vector>

#include "cli/commands.h"
#include "core/error.h"
#include "core/runtime.h"

namespace {
std::string g_command_line;

std::string shell_quoted(const std::string& a) {
  if (!a.empty() && a.find_first_not_of("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-./=:,+@%") ==
                        std::string::npos)
    return a;
  std::string q = "'";
  for (char c : a) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}
}  // namespace

namespace p3d::cli {

std::vector<std::pair<std::string, CommandFactory>>& command_registry() {
  static std::vector<std::pair<std::string, CommandFactory>> registry;
  return registry;
}

const std::string& command_line() { return g_command_line; }

RegisterCommand::RegisterCommand(const char* name, CommandFactory factory) {
  auto& r = command_registry();
  r.emplace_back(name, factory);
  std::sort(r.begin(), r.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
}

}  // namespace p3d::cli

int main(int argc, char** argv) {
  for (int i = 0; i < argc; ++i) g_command_line += (i ? " " : "") + shell_quoted(argv[i]);
  CLI::App app{"panoptic3d: panoptic 3D scene reconstruction from a single RGB image", "panoptic3d"};
  app.set_version_flag("--version", std::string("panoptic3d ") + P3D_VERSION);
  app.require_subcommand(1);
  std::vector<p3d::cli::Command> commands;
  for (const auto& [name, factory] : p3d::cli::command_registry()) commands.push_back(factory(app));
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);  // --help, --version
    std::cerr << "panoptic3d: error: " << p3d::printable_line(e.what()) << " (see --help)\n";
    return 2;
  }
  try {
    p3d::configure_tensor_runtime();
    for (const auto& command : commands)
      if (command.app->parsed()) return command.run();
    return 2;
  } catch (const p3d::InputError& e) {
    std::cerr << "panoptic3d: error: " << p3d::printable_line(e.what()) << "\n";
    return 2;
  } catch (const p3d::UsageError& e) {
    std::cerr << "panoptic3d: error: " << p3d::printable_line(e.what()) << " (see --help)\n";
    return 2;
  } catch (const c10::Error& e) {
    std::cerr << "panoptic3d: internal error: " << p3d::printable_line(e.what_without_backtrace()) << "\n";
    return 1;
  } catch (const std::exception& e) {
    std::cerr << "panoptic3d: internal error: " << p3d::printable_line(e.what()) << "\n";
    return 1;
  }
}
