// SPDX-License-Identifier: MIT
#include <cstdio>
#include <iostream>

#include "cli/commands.h"
#include "core/blas_check.h"

namespace p3d::cli {

namespace {

Command add_doctor(CLI::App& app) {
  auto* cmd = app.add_subcommand("doctor", "Check the installation: BLAS behind LibTorch and its GEMM throughput");
  return {cmd, []() {
    const bool ok = blas_is_optimized();
    std::cout << "panoptic3d " << P3D_VERSION << "\n";
    std::cout << "blas: " << blas_description() << "\n";
    char line[64];
    std::snprintf(line, sizeof(line), "gemm 1024x1024 float32: %.1f GFLOP/s\n", measure_gemm_gflops(1024));
    std::cout << line;
    if (!ok) warn_if_reference_blas();
    return ok ? 0 : 1;
  }};
}

}  // namespace

P3D_REGISTER_COMMAND("doctor", add_doctor);

}  // namespace p3d::cli
