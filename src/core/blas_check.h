// SPDX-License-Identifier: MIT
#pragma once

#include <string>

namespace p3d {

/// Which BLAS LibTorch's GEMMs run on in this process: "OpenBLAS <config>" when the OpenBLAS
/// library is loaded (libopenblas0-pthread installed), otherwise "generic reference BLAS".
std::string blas_description();
/// True when OpenBLAS is loaded.
bool blas_is_optimized();
/// Logs a one-line warning (once per process) when LibTorch would use the generic reference BLAS,
/// which is ~30x slower on GEMM (5.6 vs 180 GFLOP/s measured on 2 cores).
void warn_if_reference_blas();
/// Measured throughput of torch::mm on n x n float32 matrices, GFLOP/s (best of a few runs).
double measure_gemm_gflops(int n = 1024);

}  // namespace p3d
