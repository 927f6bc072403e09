// SPDX-License-Identifier: MIT
// main() of the benchmarks that need no set-up of their own: the process runtime the CLI
// installs (core/runtime.h: the caching allocator; LibTorch's thread count left as it is, the
// benchmarks set threads per case), then Google Benchmark.
#pragma once

#include <ATen/Parallel.h>
#include <benchmark/benchmark.h>

#include "core/runtime.h"

#define P3D_BENCHMARK_MAIN()                                               \
  int main(int argc, char** argv) {                                        \
    p3d::configure_tensor_runtime(at::get_num_threads());                  \
    ::benchmark::Initialize(&argc, argv);                                  \
    if (::benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;    \
    ::benchmark::RunSpecifiedBenchmarks();                                 \
    ::benchmark::Shutdown();                                               \
    return 0;                                                              \
  }
