// SPDX-License-Identifier: MIT
#include "core/resources.h"

#include <cstdlib>
#include <filesystem>

namespace p3d {

namespace {

std::string find_resource_dir() {
  namespace fs = std::filesystem;
  if (const char* env = std::getenv("P3D_DATA_DIR"); env != nullptr && *env != '\0') return env;
  // The executable's own location decides, not the source tree's existence: an installed program
  // must not read a source tree that was edited after it was installed, and a program of the
  // build tree must not read an older installation.
  std::error_code ec;
  const fs::path exe = fs::read_symlink("/proc/self/exe", ec);
  if (!ec) {
    const fs::path installed = exe.parent_path().parent_path() / "share" / "panoptic3d";
    if (fs::is_directory(installed / "configs", ec)) return installed.string();
  }
  return P3D_SOURCE_DIR;
}

}  // namespace

const std::string& resource_dir() {
  static const std::string dir = find_resource_dir();
  return dir;
}

std::string resource_path(const std::string& relative) { return resource_dir() + "/" + relative; }

}  // namespace p3d
