// SPDX-License-Identifier: MIT
#include <cstdio>
#include <cstdlib>
#include <iostream>

#include "model2d/autocast.h"
#include "cli/commands.h"
#include "core/blas_check.h"
#include "core/runtime.h"
#include "core/error.h"
#include "sparse/ops.h"

namespace p3d::cli {

namespace {

Command add_doctor(CLI::App& app) {
  auto* cmd = app.add_subcommand("doctor", "Check the installation: BLAS behind LibTorch and its GEMM throughput, the sparse convolution's SIMD target");
  return {cmd, []() {
    const bool ok = blas_is_optimized();
    std::cout << "panoptic3d " << P3D_VERSION << "\n";
    std::cout << "blas: " << blas_description() << "\n";
    char line[64];
    std::snprintf(line, sizeof(line), "gemm 1024x1024 float32: %.1f GFLOP/s\n", measure_gemm_gflops(1024));
    std::cout << line;
    std::string simd;
    try {
      simd = sparse::simd_target();
    } catch (const c10::Error& e) {
      throw InputError(e.what_without_backtrace());  // a bad P3D_SIMD_TARGET
    }
    std::string all;
    for (const std::string& t : sparse::simd_targets()) all += (all.empty() ? "" : ", ") + t;
    std::cout << "sparse conv SIMD target: " << simd << " (this CPU and build: " << all << ")\n";
    // train2d.bfloat16_autocast needs them (configs/cpu_bf16.json; scripts/ablation_2d.sh reads this line).
    std::cout << "bfloat16 convolutions (LibTorch oneDNN): "
              << (model2d::bfloat16_convolutions_available() ? "yes" : "no") << "\n";
    const char* policy = std::getenv("OMP_WAIT_POLICY");
    std::cout << "tensor threads: " << tensor_threads() << " (OpenMP wait policy " << (policy ? policy : "unset")
              << "; P3D_THREADS=N overrides)\n";
    if (policy == nullptr && std::getenv("P3D_THREADS") == nullptr && std::getenv("OMP_NUM_THREADS") == nullptr)
      std::cout << "  (OMP_WAIT_POLICY=PASSIVE in the environment gives every CPU, without spinning workers)\n";
    if (!ok) warn_if_reference_blas();
    return ok ? 0 : 1;
  }};
}

}  // namespace

P3D_REGISTER_COMMAND("doctor", add_doctor);

}  // namespace p3d::cli
