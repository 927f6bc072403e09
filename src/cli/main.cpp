// SPDX-License-Identifier: MIT
// panoptic3d: command-line entry point. Parses, validates, calls library code, and turns every
// failure into one line on stderr: exit 2 for bad usage or input, 1 for internal errors.
#include <c10/util/Exception.h>

#include <iostream>
#include <vector>

#include "cli/commands.h"
#include "core/error.h"

namespace {
std::string first_line(const std::string& s) { return s.substr(0, s.find('\n')); }
}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"panoptic3d: panoptic 3D scene reconstruction from a single RGB image", "panoptic3d"};
  app.set_version_flag("--version", std::string("panoptic3d ") + P3D_VERSION);
  app.require_subcommand(1);
  const std::vector<p3d::cli::Command> commands{p3d::cli::add_inspect(app), p3d::cli::add_make_sample(app),
                                                p3d::cli::add_doctor(app)};
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);  // --help, --version
    std::cerr << "panoptic3d: error: " << first_line(e.what()) << " (see --help)\n";
    return 2;
  }
  try {
    for (const auto& command : commands)
      if (command.app->parsed()) return command.run();
    return 2;
  } catch (const p3d::InputError& e) {
    std::cerr << "panoptic3d: error: " << first_line(e.what()) << "\n";
    return 2;
  } catch (const p3d::UsageError& e) {
    std::cerr << "panoptic3d: error: " << first_line(e.what()) << " (see --help)\n";
    return 2;
  } catch (const c10::Error& e) {
    std::cerr << "panoptic3d: internal error: " << first_line(e.what_without_backtrace()) << "\n";
    return 1;
  } catch (const std::exception& e) {
    std::cerr << "panoptic3d: internal error: " << first_line(e.what()) << "\n";
    return 1;
  }
}
