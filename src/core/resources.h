// SPDX-License-Identifier: MIT
// Where the project's own files (configs/, models/) are read from at run time.
#pragma once

#include <string>

namespace p3d {

/// The folder holding configs/ and models/: $P3D_DATA_DIR when set; for an installed program
/// (`cmake --install`: the executable in <prefix>/bin) <prefix>/share/panoptic3d when it holds a
/// configs/ folder; else the source tree the program was built from. Found once per process.
const std::string& resource_dir();

/// resource_dir() + "/" + relative, e.g. resource_path("models/panoptic_cpu.pt").
std::string resource_path(const std::string& relative);

}  // namespace p3d
