// SPDX-License-Identifier: MIT
#include <dlfcn.h>
#include <torch/torch.h>

#include <algorithm>
#include <chrono>

#include "core/blas_check.h"
#include "core/log.h"

namespace p3d {

std::string blas_description() {
  // LibTorch links libblas.so.3, which Debian's alternatives point at OpenBLAS when
  // libopenblas0-pthread is installed; only OpenBLAS exports openblas_get_config.
  using ConfigFn = const char* (*)();
  auto fn = reinterpret_cast<ConfigFn>(::dlsym(RTLD_DEFAULT, "openblas_get_config"));
  if (fn != nullptr) return fn();  // "OpenBLAS 0.3.21 ... Haswell MAX_THREADS=64"
  return "generic reference BLAS";
}

bool blas_is_optimized() { return ::dlsym(RTLD_DEFAULT, "openblas_get_config") != nullptr; }

void warn_if_reference_blas() {
  static bool warned = false;
  if (warned || blas_is_optimized()) return;
  warned = true;
  log_warning(
      "LibTorch is using the generic reference BLAS: matrix products run ~30x slower. Install "
      "libopenblas0-pthread (scripts/setup.sh does).");
}

double measure_gemm_gflops(int n) {
  torch::NoGradGuard no_grad;
  const auto a = torch::randn({n, n});
  const auto b = torch::randn({n, n});
  auto c = torch::mm(a, b);  // warm-up
  double best = 1e30;
  for (int r = 0; r < 3; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    c = torch::mm(a, b);
    best = std::min(best, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  return 2.0 * n * n * static_cast<double>(n) / best / 1e9;
}

}  // namespace p3d
