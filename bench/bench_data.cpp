// SPDX-License-Identifier: MIT
// Data-path throughput: how long reading one preprocessed sample takes, against baselines measured
// in the same run (memcpy of the same bytes; the raw inflate of the same archive member).
#include <benchmark/benchmark.h>
#include <torch/torch.h>

#include <cstring>
#include <filesystem>

#include "bench_main.h"
#include "data/dataset.h"
#include "io/npz.h"
#include "core/config.h"

#include <random>

namespace {

const std::string kRoot = std::string(P3D_SOURCE_DIR) + "/data/samples/front3d-boxroom";
const std::string kGeometry = kRoot + "/boxroom-1/geometry_0001.npz";

// Baseline: copying the 64 MiB that one geometry volume holds.
void BM_MemcpyVolume(benchmark::State& state) {
  std::vector<uint8_t> src(256ull * 256 * 256 * 4, 1), dst(src.size());
  for (auto _ : state) {
    std::memcpy(dst.data(), src.data(), src.size());
    benchmark::DoNotOptimize(dst.data());
  }
  state.SetBytesProcessed(static_cast<int64_t>(state.iterations() * src.size()));
}
BENCHMARK(BM_MemcpyVolume)->Unit(benchmark::kMillisecond);

// One compressed 256^3 float32 member (numpy savez_compressed layout).
void BM_ReadCompressedVolume(benchmark::State& state) {
  for (auto _ : state) {
    p3d::io::NdArray a = p3d::io::read_npz_array(kGeometry, "data");
    benchmark::DoNotOptimize(a.data.data());
  }
  state.SetBytesProcessed(static_cast<int64_t>(state.iterations() * 256ull * 256 * 256 * 4));
}
BENCHMARK(BM_ReadCompressedVolume)->Unit(benchmark::kMillisecond);

// The same volume stored uncompressed (savez).
void BM_ReadStoredVolume(benchmark::State& state) {
  const std::string path = "/tmp/p3d_bench_stored.npz";
  p3d::io::write_npz(path, {{"data", p3d::io::read_npz_array(kGeometry, "data")}}, false);
  for (auto _ : state) {
    p3d::io::NdArray a = p3d::io::read_npz_array(path, "data");
    benchmark::DoNotOptimize(a.data.data());
  }
  state.SetBytesProcessed(static_cast<int64_t>(state.iterations() * 256ull * 256 * 256 * 4));
  std::filesystem::remove(path);
}
BENCHMARK(BM_ReadStoredVolume)->Unit(benchmark::kMillisecond);

// A whole sample as the 3D training loop needs it (all fields, with the 128^3 / 64^3 hierarchy)
// and as the 2D stage needs it (colour, depth, 2D instances only).
void BM_LoadSample(benchmark::State& state) {
  p3d::data::DatasetOptions options;
  options.grid.intrinsics = p3d::geometry::Intrinsics::front3d().rescaled(160, 120);
  options.fields = state.range(0) ? p3d::data::kAll : p3d::data::kAll2d;
  torch::set_num_threads(2);
  const p3d::data::Dataset ds(kRoot, std::vector<std::string>{"boxroom-1/0001"}, options);
  for (auto _ : state) {
    auto s = ds.load(0);
    benchmark::DoNotOptimize(s.color.data_ptr());
  }
  state.SetLabel(state.range(0) ? "all fields" : "2D fields");
}
BENCHMARK(BM_LoadSample)->Arg(1)->Arg(0)->Unit(benchmark::kMillisecond);

// A sample as the 3D trainer loads it (train::train_3d: the 2D fields, geometry, 3D segmentation
// and weighting, instance ids shuffled) from the shipped synthetic furniture sample.
void BM_LoadTrainingSample3d(benchmark::State& state) {
  const p3d::Config config = p3d::Config::load("cpu");
  p3d::data::DatasetOptions options = p3d::data::DatasetOptions::from_config(config, p3d::data::DatasetKind::kFront3d);
  options.fields = p3d::data::kAll2d | p3d::data::kGeometry | p3d::data::kSegmentation3d | p3d::data::kWeighting;
  options.shuffle_instance_ids = true;
  torch::set_num_threads(static_cast<int>(state.range(0)));
  const p3d::data::Dataset ds(std::string(P3D_SOURCE_DIR) + "/data/samples/front3d-furniture", "train_list_3d.txt", options);
  std::mt19937 rng(0);
  for (auto _ : state) {
    auto s = ds.try_load(0, &rng);
    benchmark::DoNotOptimize(s->geometry.data_ptr());
  }
}
BENCHMARK(BM_LoadTrainingSample3d)->ArgName("threads")->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond);

void BM_ComputeFrustumMask(benchmark::State& state) {
  p3d::geometry::FrustumGridOptions o;
  o.intrinsics = p3d::geometry::Intrinsics::front3d().rescaled(160, 120);
  const p3d::geometry::FrustumGrid grid(o);
  for (auto _ : state) {
    auto m = grid.compute_frustum_mask();
    benchmark::DoNotOptimize(m.data());
  }
}
BENCHMARK(BM_ComputeFrustumMask)->Unit(benchmark::kMillisecond);

}  // namespace

P3D_BENCHMARK_MAIN()
