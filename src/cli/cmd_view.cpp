// SPDX-License-Identifier: MIT
#include <iostream>

#include "cli/commands.h"
#include "core/atomic_file.h"
#include "viewer/viewer.h"

namespace p3d::cli {
namespace {

Command add_view(CLI::App& app) {
  auto* cmd = app.add_subcommand("view", "Write a self-contained HTML viewer (three.js, offline) of the PLY files in a folder");
  struct Args {
    std::string dir, out;
    int port = 0;
  };
  auto args = std::make_shared<Args>();
  cmd->add_option("DIR", args->dir, "Folder with .ply files (e.g. the --out of inspect)")->required();
  cmd->add_option("--out", args->out, "HTML file to write (default: DIR/viewer.html)");
  cmd->add_option("--serve", args->port, "Also serve it at http://127.0.0.1:PORT/ (until interrupted)");
  return {cmd, [args]() {
    const std::string out = args->out.empty() ? args->dir + "/viewer.html" : args->out;
    const std::string html = viewer::build_viewer_html(args->dir);
    write_file_atomic(out, html);
    std::cout << "viewer: " << out << "\n";
    if (args->port > 0) {
      std::cout << "serving at http://127.0.0.1:" << args->port << "/ (Ctrl-C to stop)" << std::endl;
      viewer::serve_html(html, args->port);
    }
    return 0;
  }};
}

}  // namespace

P3D_REGISTER_COMMAND("view", add_view);

}  // namespace p3d::cli
