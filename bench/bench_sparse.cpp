// SPDX-License-Identifier: MIT
// Sparse convolution throughput on a realistic surface band (all voxels within 3 voxels of the
// surfaces of a few boxes and planes in a 256^3 grid), against baselines measured in the same run:
//   - a plain torch::mm in the shape of the convolution written as one GEMM ([N, 27 C] x [27 C, C],
//     the gathered neighbours times the stacked weights) and a square GEMM of the same FLOPs;
//   - dense conv3d on the whole 256^3 grid for the same layer (run once, it takes seconds).
// Also the kernel-map build time and memory, and the time per voxel from 10k to 1M voxels.
// Args of BM_SparseConv3x3: channels / backward / algorithm (0 auto, 1 fused, 2 per-offset) /
// backend (0 auto, 1 BLAS, 2 SIMD). The SIMD kernels run on the CPU's best target, or on the one
// named by P3D_SIMD_TARGET (e.g. P3D_SIMD_TARGET=avx2 for the AVX2 code on an AVX-512 machine);
// each case's label names the target it ran.
//
// Counters: N voxels, pairs (active (in, out, offset) triples), GFLOPs = useful FLOPs
// 2 * pairs * C_in * C_out (x3 for forward+backward: output, input and weight gradients) per second,
// of_gemm / of_square_mm = that rate over the GEMM baselines' rates (their FLOPs over their
// time), x_dense = dense time / this time.
#include <benchmark/benchmark.h>
#include <torch/torch.h>

#include <chrono>
#include <cmath>
#include <map>

#include "bench_main.h"
#include "core/blas_check.h"
#include "sparse/ops.h"

namespace {

using namespace p3d::sparse;

constexpr int64_t kGrid = 256;
constexpr double kBand = 3.0;

// Unsigned distance from voxel centres to the surface of an axis-aligned box [lo, hi].
torch::Tensor box_distance(const torch::Tensor& x, const torch::Tensor& y, const torch::Tensor& z,
                           std::array<double, 3> lo, std::array<double, 3> hi) {
  const torch::Tensor* p[3] = {&x, &y, &z};
  torch::Tensor outside = torch::zeros_like(x), inside = torch::full_like(x, 1e9);
  for (int a = 0; a < 3; ++a) {
    torch::Tensor d = torch::maximum(lo[a] - *p[a], *p[a] - hi[a]);  // > 0 outside on this axis
    outside = outside + torch::clamp_min(d, 0).pow(2);
    inside = torch::minimum(inside, -d);
  }
  torch::Tensor is_inside = outside == 0;
  return torch::where(is_inside, inside.clamp_min(0), outside.sqrt());
}

// The band scene: a floor, two walls (clipped planes) and three boxes of furniture size.
torch::Tensor surface_band_coords() {
  auto r = torch::arange(kGrid, torch::kFloat) + 0.5f;
  auto grids = torch::meshgrid({r, r, r}, "ij");
  const auto &x = grids[0], &y = grids[1], &z = grids[2];
  torch::Tensor d = torch::full_like(x, 1e9);
  // floor (y = 200) and two walls, each a zero-thickness box = a clipped plane
  d = torch::minimum(d, box_distance(x, y, z, {60, 200, 60}, {160, 200, 160}));
  d = torch::minimum(d, box_distance(x, y, z, {60, 120, 160}, {160, 200, 160}));
  d = torch::minimum(d, box_distance(x, y, z, {60, 140, 60}, {60, 200, 160}));
  // furniture
  d = torch::minimum(d, box_distance(x, y, z, {80, 170, 80}, {105, 200, 110}));
  d = torch::minimum(d, box_distance(x, y, z, {120, 180, 120}, {145, 200, 150}));
  torch::Tensor idx = (d <= kBand).nonzero();
  return torch::cat({torch::zeros({idx.size(0), 1}, torch::kLong), idx}, 1).to(torch::kInt);
}

const torch::Tensor& band_coords() {
  static const torch::Tensor c = surface_band_coords();
  return c;
}

// Best-of-n seconds of f().
template <class F>
double best_seconds(F&& f, int reps) {
  double best = 1e30;
  for (int i = 0; i < reps; ++i) {
    auto t0 = std::chrono::steady_clock::now();
    f();
    best = std::min(best, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  return best;
}

std::map<int64_t, double>& dense_seconds() {  // by channels
  static std::map<int64_t, double> m;
  return m;
}

void BM_DenseConv3d256(benchmark::State& state) {
  const int64_t c = state.range(0);
  torch::NoGradGuard guard;
  auto x = torch::randn({1, c, kGrid, kGrid, kGrid});
  auto w = torch::randn({c, c, 3, 3, 3});
  for (auto _ : state) {
    auto t0 = std::chrono::steady_clock::now();
    auto y = torch::conv3d(x, w, {}, 1, 1);
    benchmark::DoNotOptimize(y.data_ptr<float>());
    dense_seconds()[c] = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  }
  state.counters["GFLOPs"] = 2.0 * 27 * c * c * kGrid * kGrid * kGrid / dense_seconds()[c] * 1e-9;
}

// args: channels, backward (0/1), algorithm (0 auto, 1 fused, 2 per-offset),
// backend (0 auto, 1 BLAS, 2 SIMD)
void BM_SparseConv3x3(benchmark::State& state) {
  const int64_t c = state.range(0);
  const bool backward = state.range(1) != 0;
  const auto algo = static_cast<ConvAlgorithm>(state.range(2));
  const auto backend = static_cast<ConvBackend>(state.range(3));
  if (backend != ConvBackend::kBlas) state.SetLabel("simd " + simd_target());
  torch::manual_seed(0);
  const torch::Tensor& coords = band_coords();
  SparseTensor x = SparseTensor::from_coordinates(coords, torch::randn({coords.size(0), c}));
  auto w = torch::randn({27, c, c}) * 0.1;
  auto f = x.features();
  if (backward) {
    f.requires_grad_(true);
    w.requires_grad_(true);
  }
  auto map = x.manager()->kernel_map(x.coordinate_set(), x.coordinate_set(), 3, false);
  auto run = [&] {
    auto y = conv_features(f, w, map, algo, backend);
    if (backward) {
      y.backward(torch::ones_like(y));
      f.mutable_grad().reset();
      w.mutable_grad().reset();
    }
    benchmark::DoNotOptimize(y.data_ptr<float>());
  };
  // Baselines: the convolution written as one plain GEMM, [N, 27 C] x [27 C, C] (forward; the
  // input gradient has the same shape and the weight gradient is [27 C, N] x [N, C]), and a
  // square GEMM of the same FLOPs. Interleaved with the measured op, best time of each: on a
  // shared machine the minimum is the least disturbed sample, and interleaving exposes all to
  // the same load.
  const int64_t n = x.size(), kc = 27 * c;
  const double flops = 2.0 * map->pairs() * c * c * (backward ? 3 : 1);
  const double gemm_flops = 2.0 * n * kc * c * (backward ? 3 : 1);
  const int64_t sq = static_cast<int64_t>(std::cbrt(flops / 2.0));
  // [N, 27 C] is 660 MiB at C = 32: made once per C (constant values: GEMM time does not depend
  // on them), huge-page backed by the caching allocator like the engine's own large buffers.
  static std::map<int64_t, torch::Tensor> gathered;
  if (!gathered.count(c)) gathered[c] = torch::full({n, kc}, 0.5, torch::kFloat);
  const torch::Tensor& ga = gathered[c];
  auto gb = torch::randn({kc, c}), gc = torch::empty({n, c}), gw = torch::empty({kc, c});
  auto sa = torch::randn({sq, sq}), sb = torch::randn({sq, sq}), sc = torch::empty({sq, sq});
  auto run_gemm = [&] {
    torch::mm_out(gc, ga, gb);
    if (backward) {
      torch::mm_out(gc, ga, gb);
      torch::mm_out(gw, ga.t(), gc);
    }
  };
  run();  // warm-up
  double best = 1e30, best_gemm = 1e30, best_square = 1e30;
  for (auto _ : state) {
    auto t0 = std::chrono::steady_clock::now();
    run();
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    best = std::min(best, s);
    state.SetIterationTime(s);
    best_gemm = std::min(best_gemm, best_seconds(run_gemm, 1));
    best_square = std::min(best_square, best_seconds([&] { torch::mm_out(sc, sa, sb); }, 1));
  }
  const double gflops = flops / best * 1e-9;
  const double gemm = gemm_flops / best_gemm * 1e-9;
  const double square = 2.0 * sq * sq * sq / best_square * 1e-9;
  state.counters["best_ms"] = best * 1e3;
  state.counters["N"] = static_cast<double>(n);
  state.counters["pairs"] = static_cast<double>(map->pairs());
  state.counters["GFLOPs"] = gflops;
  state.counters["gemm_ms"] = best_gemm * 1e3;
  state.counters["gemm_GFLOPs"] = gemm;
  state.counters["square_mm_GFLOPs"] = square;
  state.counters["of_gemm"] = gflops / gemm;
  state.counters["of_square_mm"] = gflops / square;
  if (!backward && dense_seconds().count(c)) state.counters["x_dense"] = dense_seconds()[c] / best;
}

// Kernel-map build (3x3x3 stride 1 and stride 2) on the band: a fresh coordinate set each time
// (made outside the timed part: it belongs to the input tensor), the strided output set (stride
// 2) and the map timed. hash_MiB: the set's hash table, built on demand (not by kernel maps).
void BM_KernelMapBuild(benchmark::State& state) {
  const int64_t stride = state.range(0);
  const torch::Tensor& coords = band_coords();
  int64_t bytes = 0, n_out = 0;
  double best = 1e30;
  for (auto _ : state) {
    CoordinateSetPtr in = make_coordinate_set(coords, 1);
    auto t0 = std::chrono::steady_clock::now();
    CoordinateManager manager;
    CoordinateSetPtr out = stride == 1 ? in : manager.downsample(in, stride);
    KernelMapPtr map = manager.kernel_map(in, out, 3, false);
    benchmark::DoNotOptimize(map.get());
    best = std::min(best, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    bytes = map->memory_bytes();
    n_out = out->size();
  }
  state.counters["best_ms"] = best * 1e3;
  state.counters["N"] = static_cast<double>(coords.size(0));
  state.counters["N_out"] = static_cast<double>(n_out);
  state.counters["map_MiB"] = bytes / 1048576.0;
  state.counters["hash_MiB"] = make_coordinate_set(coords, 1)->hash().memory_bytes() / 1048576.0;
}

// n voxels of plane bands: patches of 7 layers x 48 x 48 (a plane's |distance| <= 3 band) one
// after another along x with gaps, the first n in scan order (x, y, z). Every patch has the
// same neighbourhood structure and the rows between x-neighbours stay 7 * 48 whatever n, so the
// pairs per voxel and the cache footprint of a row's neighbourhood are constant from 10k to 1M
// voxels, and time per voxel measures how the engine itself scales. (Locality does depend on
// that distance: with the same patches side by side along z, 20k rows apart at 1M voxels, the
// convolution took 1.5x as long per voxel; see docs/sparse.md.)
torch::Tensor plane_patches(int64_t n) {
  constexpr int64_t kLayers = 7, kSide = 48, kPitch = 64, kPerPatch = kLayers * kSide * kSide;
  auto i = torch::arange(n, torch::kLong);
  auto patch = torch::div(i, kPerPatch, "floor");
  auto r = i - patch * kPerPatch;
  auto x = torch::div(r, kLayers * kSide, "floor");
  auto y = torch::div(r - x * kLayers * kSide, kSide, "floor");
  return torch::stack({torch::zeros_like(i), patch * kPitch + x, y, r % kSide}, 1).to(torch::kInt);
}

// Forward 3x3x3, C = 32: coordinate set + kernel map + conv, time per voxel (and per pair) vs N;
// the map build and the convolution also on their own.
void BM_Scaling(benchmark::State& state) {
  const int64_t n = state.range(0), c = 32;
  torch::NoGradGuard guard;
  torch::manual_seed(0);
  torch::Tensor coords = plane_patches(n);
  auto f = torch::randn({n, c}), w = torch::randn({27, c, c});
  double best = 1e30, best_map = 1e30, best_conv = 1e30;
  int64_t pairs = 0;
  for (auto _ : state) {
    auto t0 = std::chrono::steady_clock::now();
    SparseTensor x = SparseTensor::from_coordinates(coords, f);
    auto t1 = std::chrono::steady_clock::now();
    KernelMapPtr map = x.manager()->kernel_map(x.coordinate_set(), x.coordinate_set(), 3, false);
    auto t2 = std::chrono::steady_clock::now();
    SparseTensor y = conv3d(x, w, {}, ConvOptions(3));
    benchmark::DoNotOptimize(y.features().data_ptr<float>());
    auto t3 = std::chrono::steady_clock::now();
    const double s = std::chrono::duration<double>(t3 - t0).count();
    best = std::min(best, s);
    best_map = std::min(best_map, std::chrono::duration<double>(t2 - t1).count());
    best_conv = std::min(best_conv, std::chrono::duration<double>(t3 - t2).count());
    pairs = map->pairs();
    state.SetIterationTime(s);
  }
  state.SetLabel("simd " + simd_target());
  state.counters["N"] = static_cast<double>(n);
  state.counters["pairs_per_voxel"] = static_cast<double>(pairs) / n;
  state.counters["best_ms"] = best * 1e3;
  state.counters["map_ms"] = best_map * 1e3;
  state.counters["conv_ms"] = best_conv * 1e3;
  state.counters["ns_per_voxel"] = best / n * 1e9;
  state.counters["ns_per_pair"] = best / pairs * 1e9;
}

// relu(instance_norm(x) + residual) at inference on the band's voxels (the shape of a finest-level
// BasicBlock's second norm): arg 1 = the fused pass of sparse::instance_norm_relu, arg 0 = the same
// formula as ATen ops (column mean, centring, variance, scale, affine, residual, ReLU: what the
// op computes when a gradient is recorded), in the same run.
void BM_InstanceNormRelu(benchmark::State& state) {
  const int64_t c = state.range(0);
  const bool fused = state.range(1) != 0;
  torch::manual_seed(0);
  const torch::Tensor& coords = band_coords();
  const SparseTensor x = SparseTensor::from_coordinates(coords, torch::randn({coords.size(0), c}));
  const torch::Tensor w = torch::rand({c}) + 0.5, b = torch::randn({c}), res = torch::randn({coords.size(0), c});
  torch::NoGradGuard no_grad;
  for (auto _ : state) {
    torch::Tensor y;
    if (fused) {
      y = instance_norm_relu(x, w, b, 1e-5, res).features();
    } else {
      const torch::Tensor& f = x.features();
      const torch::Tensor centred = f - f.mean(0, true);
      y = torch::relu(centred * torch::rsqrt((centred * centred).mean(0, true) + 1e-5) * w + b + res);
    }
    benchmark::DoNotOptimize(y.data_ptr<float>());
  }
  state.counters["voxels"] = static_cast<double>(coords.size(0));
  state.counters["GB/s"] = benchmark::Counter(4.0 * 3 * static_cast<double>(coords.size(0) * c) * 1e-9,
                                              benchmark::Counter::kIsIterationInvariantRate);
}

// The GEMM shapes of the BLAS backend's fused row blocks ([rows, 27 C] x [27 C, C], C = 32 and
// 16) and the square reference.
void BM_GemmShape(benchmark::State& state) {
  const int64_t m = state.range(0), k = state.range(1), n = state.range(2);
  auto a = torch::randn({m, k}), b = torch::randn({k, n});
  auto c = torch::empty({m, n});
  for (auto _ : state) {
    torch::mm_out(c, a, b);
    benchmark::DoNotOptimize(c.data_ptr<float>());
  }
  state.counters["GFLOPs"] = benchmark::Counter(2.0 * m * k * n * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
}

void Setup(const benchmark::State&) {
  torch::set_num_threads(2);
  p3d::warn_if_reference_blas();
}

}  // namespace

BENCHMARK(BM_DenseConv3d256)->Arg(16)->Arg(32)->Iterations(1)->Unit(benchmark::kMillisecond)->Setup(Setup);
BENCHMARK(BM_SparseConv3x3)
    ->ArgsProduct({{16, 32}, {0, 1}, {0}, {0, 1}})
    ->ArgsProduct({{32}, {0, 1}, {1, 2}, {1, 2}})
    ->UseManualTime()
    ->MinTime(2.0)
    ->Unit(benchmark::kMillisecond)
    ->Setup(Setup);
BENCHMARK(BM_InstanceNormRelu)->ArgNames({"C", "fused"})->ArgsProduct({{16, 64}, {0, 1}})->Unit(benchmark::kMillisecond)->Setup(Setup);
BENCHMARK(BM_GemmShape)
    ->Args({606, 864, 32})->Args({1212, 432, 16})->Args({1024, 1024, 1024})
    ->UseRealTime()
    ->Setup(Setup);
BENCHMARK(BM_KernelMapBuild)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->Setup(Setup);
BENCHMARK(BM_Scaling)
    ->Arg(10000)->Arg(30000)->Arg(100000)->Arg(300000)->Arg(1000000)
    ->UseManualTime()
    ->MinTime(2.0)
    ->Unit(benchmark::kMillisecond)
    ->Setup(Setup);

P3D_BENCHMARK_MAIN()
