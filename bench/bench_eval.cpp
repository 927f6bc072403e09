// SPDX-License-Identifier: MIT
// PRQ evaluation of one 256^3 image (the shipped box-room sample against a perturbed copy of
// itself: shifted by one voxel, instance ids renumbered), on 2 threads. Target: <= 0.5 s.
// Baseline measured in the same run: one pass that only counts the surface voxels of both
// volumes (the memory traffic any evaluation needs). The two prediction protocols per image
// (a volume file against a labelled mesh file, at 3 cm and 6 cm) are timed in the same run.
#include <benchmark/benchmark.h>
#include <torch/torch.h>

#include <ATen/Parallel.h>

#include <cmath>
#include <functional>

#include "bench_main.h"
#include "data/dataset.h"
#include "eval/panoptic_quality.h"
#include "eval/prediction.h"
#include "eval/resolution.h"
#include "geometry/panoptic_mesh.h"
#include "geometry/voxelize.h"
#include "io/ply.h"

namespace {

const std::string kRoot = std::string(P3D_SOURCE_DIR) + "/data/samples/front3d-boxroom";

struct Fixture {
  p3d::data::Sample gt;
  p3d::eval::PanopticVolume pred;
};

const Fixture& fixture() {
  static const Fixture f = [] {
    torch::set_num_threads(2);
    p3d::data::DatasetOptions o;
    o.grid.intrinsics = p3d::geometry::Intrinsics::front3d().rescaled(160, 120);
    o.fields = p3d::data::kGeometry | p3d::data::kSegmentation3d;
    o.keep_all_instances3d = true;
    const p3d::data::Dataset ds(kRoot, std::vector<std::string>{"boxroom-1/0001"}, o);
    Fixture x;
    x.gt = ds.load(0);
    x.pred.distance = torch::roll(x.gt.distance, {1}, {0}).contiguous();
    x.pred.semantic = torch::roll(x.gt.semantic3d.to(torch::kInt32), {1}, {0}).contiguous();
    x.pred.instance = (torch::roll(x.gt.instance3d, {1}, {0}) * 7 + 3).contiguous();
    x.pred.instance.masked_fill_(torch::roll(x.gt.instance3d, {1}, {0}).eq(0), 0);
    return x;
  }();
  return f;
}

int64_t count_surface(const torch::Tensor& distance) {
  const float* d = distance.data_ptr<float>();
  return at::parallel_reduce(
      0, distance.numel(), 1 << 16, int64_t{0},
      [&](int64_t b, int64_t e, int64_t acc) {
        for (int64_t i = b; i < e; ++i) acc += std::abs(d[i]) < 1.0f;
        return acc;
      },
      std::plus<int64_t>());
}

void BM_CountSurfaceBaseline(benchmark::State& state) {
  const Fixture& f = fixture();
  int64_t n = 0;
  for (auto _ : state) {
    n = count_surface(f.gt.distance) + count_surface(f.pred.distance);
    benchmark::DoNotOptimize(n);
  }
  state.counters["surface_voxels"] = static_cast<double>(n);
}
BENCHMARK(BM_CountSurfaceBaseline)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_EvaluateImage256(benchmark::State& state) {
  const Fixture& f = fixture();
  const p3d::eval::PanopticVolume gt{f.gt.distance, f.gt.semantic3d, f.gt.instance3d};
  const auto options = p3d::eval::PanopticQualityOptions::for_dataset("front3d");
  int64_t segments = 0;
  double prq = 0;
  for (auto _ : state) {
    const p3d::eval::ImageResult r = p3d::eval::evaluate_image(gt, &f.pred, f.gt.frustum_mask, options, "bench");
    segments = r.num_gt_segments + r.num_pred_segments;
    prq = p3d::eval::summarize(r.stats, options).prq;
  }
  state.counters["segments"] = static_cast<double>(segments);
  state.counters["prq"] = prq;
}
BENCHMARK(BM_EvaluateImage256)->Unit(benchmark::kMillisecond)->UseRealTime();

// A denser synthetic image: three 2-voxel-thick walls/floor across the whole grid and 40 box
// shells (2 voxels thick) as thing instances of 9 classes, ~0.7M surface voxels per volume; the
// prediction shifts everything by one voxel and drops every 7th object.
p3d::eval::PanopticVolume dense_volume(int64_t shift, bool drop) {
  using torch::indexing::Slice;
  const int64_t n = 256;
  p3d::eval::PanopticVolume v{torch::full({n, n, n}, 3.0f), torch::zeros({n, n, n}, torch::kInt32),
                              torch::zeros({n, n, n}, torch::kInt32)};
  auto fill = [&](std::vector<torch::indexing::TensorIndex> idx, int32_t c, int32_t id) {
    v.distance.index_put_(idx, 0.0f);
    v.semantic.index_put_(idx, c);
    v.instance.index_put_(idx, id);
  };
  fill({Slice(), Slice(200 + shift, 202 + shift), Slice()}, 11, 0);
  fill({Slice(20 + shift, 22 + shift), Slice(), Slice()}, 10, 0);
  fill({Slice(), Slice(), Slice(220 + shift, 222 + shift)}, 10, 0);
  for (int k = 0; k < 40; ++k) {
    if (drop && k % 7 == 0) continue;
    const int64_t x = 30 + (k % 8) * 26 + shift, y = 40 + (k / 8) * 30, z = 60 + (k % 5) * 30;
    fill({Slice(x, x + 22), Slice(y, y + 20), Slice(z, z + 22)}, 1 + k % 9, k + 1);
    const std::vector<torch::indexing::TensorIndex> inner{Slice(x + 2, x + 20), Slice(y + 2, y + 18), Slice(z + 2, z + 20)};
    v.distance.index_put_(inner, 3.0f);
  }
  return v;
}

void BM_EvaluateDenseImage256(benchmark::State& state) {
  torch::set_num_threads(2);
  const p3d::eval::PanopticVolume gt = dense_volume(0, false), pred = dense_volume(1, true);
  const torch::Tensor mask = torch::ones({256, 256, 256}, torch::kBool);
  const auto options = p3d::eval::PanopticQualityOptions::for_dataset("front3d");
  int64_t segments = 0;
  for (auto _ : state) {
    const p3d::eval::ImageResult r = p3d::eval::evaluate_image(gt, &pred, mask, options, "dense");
    segments = r.num_gt_segments + r.num_pred_segments;
  }
  state.counters["segments"] = static_cast<double>(segments);
  state.counters["surface_voxels"] = static_cast<double>(count_surface(gt.distance) + count_surface(pred.distance));
}
BENCHMARK(BM_EvaluateDenseImage256)->Unit(benchmark::kMillisecond)->UseRealTime();

// Writing and reading one prediction file (compressed: arg 1, stored: arg 0).
void BM_WriteReadPrediction(benchmark::State& state) {
  const Fixture& f = fixture();
  const std::string path = "/tmp/p3d_bench_prediction.npz";
  for (auto _ : state) {
    p3d::eval::write_prediction(path, f.pred, state.range(0) != 0);
    const p3d::eval::PanopticVolume v = p3d::eval::read_prediction(path, {256, 256, 256});
    benchmark::DoNotOptimize(v.distance.data_ptr());
  }
  std::remove(path.c_str());
}
BENCHMARK(BM_WriteReadPrediction)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->UseRealTime();


// One image of each prediction protocol, from the prediction file to the image's statistics
// (ground-truth loading excluded, the same for both): arg = evaluation factor (1: 3 cm, 2: 6 cm).
// Voxel protocol: the perturbed prediction as a compressed npz. Mesh protocol: the marching-cubes
// mesh of the same prediction (iso 1, binary PLY), voxelized on the 3 cm grid.
struct ProtocolFiles {
  std::string npz = "/tmp/p3d_bench_protocol.npz", ply = "/tmp/p3d_bench_protocol.ply";
  p3d::geometry::FrustumGridOptions grid;
  size_t mesh_vertices = 0, mesh_faces = 0;
};

const ProtocolFiles& protocol_files() {
  static const ProtocolFiles files = [] {
    const Fixture& f = fixture();
    ProtocolFiles p;
    p.grid.intrinsics = p3d::geometry::Intrinsics::front3d().rescaled(160, 120);
    p3d::eval::write_prediction(p.npz, f.pred, true);
    const torch::Tensor sem = f.pred.semantic.contiguous(), ins = f.pred.instance.contiguous();
    const p3d::io::Mesh mesh = p3d::geometry::extract_panoptic_mesh(
        f.pred.distance.data_ptr<float>(), sem.data_ptr<int32_t>(), ins.data_ptr<int32_t>(),
        p3d::geometry::FrustumGrid(p.grid));
    p3d::io::write_ply(p.ply, mesh);
    p.mesh_vertices = mesh.positions.size();
    p.mesh_faces = mesh.faces.size();
    return p;
  }();
  return files;
}

void run_protocol(benchmark::State& state, p3d::eval::PredictionFormat format) {
  const Fixture& f = fixture();
  const ProtocolFiles& files = protocol_files();
  const int factor = static_cast<int>(state.range(0));
  const p3d::geometry::FrustumGrid grid(files.grid);
  const auto options = p3d::eval::PanopticQualityOptions::for_dataset("front3d");
  const std::string& path = format == p3d::eval::PredictionFormat::kPly ? files.ply : files.npz;
  double prq = 0;
  for (auto _ : state) {
    const p3d::eval::PanopticVolume gt =
        p3d::eval::downsample_volume({f.gt.distance, f.gt.semantic3d, f.gt.instance3d}, factor);
    const torch::Tensor mask = p3d::eval::downsample_mask(f.gt.frustum_mask, factor);
    const p3d::eval::PanopticVolume pred = p3d::eval::read_prediction_for_evaluation(path, format, grid, factor);
    const p3d::eval::ImageResult r = p3d::eval::evaluate_image(gt, &pred, mask, options, "bench");
    prq = p3d::eval::summarize(r.stats, options).prq;
  }
  state.counters["prq"] = prq;
  if (format == p3d::eval::PredictionFormat::kPly) {
    state.counters["mesh_vertices"] = static_cast<double>(files.mesh_vertices);
    state.counters["mesh_faces"] = static_cast<double>(files.mesh_faces);
  }
}

void BM_VoxelProtocolImage(benchmark::State& state) { run_protocol(state, p3d::eval::PredictionFormat::kNpz); }
BENCHMARK(BM_VoxelProtocolImage)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_MeshProtocolImage(benchmark::State& state) { run_protocol(state, p3d::eval::PredictionFormat::kPly); }
BENCHMARK(BM_MeshProtocolImage)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();

// The alternative the 6 cm mesh protocol does not take: voxelizing the mesh directly on the 6 cm
// grid (against the same downsampled ground truth). Its prq counter, set beside
// BM_MeshProtocolImage/2's, shows what the block rule buys: the same rule on both sides.
void BM_MeshDirectAt6cmImage(benchmark::State& state) {
  const Fixture& f = fixture();
  const ProtocolFiles& files = protocol_files();
  const p3d::geometry::FrustumGrid coarse = p3d::geometry::FrustumGrid(files.grid).downsampled(2);
  const auto options = p3d::eval::PanopticQualityOptions::for_dataset("front3d");
  const auto& d = coarse.grid_dims();
  double prq = 0;
  for (auto _ : state) {
    const p3d::eval::PanopticVolume gt =
        p3d::eval::downsample_volume({f.gt.distance, f.gt.semantic3d, f.gt.instance3d}, 2);
    const torch::Tensor mask = p3d::eval::downsample_mask(f.gt.frustum_mask, 2);
    p3d::geometry::VoxelizedMesh v = p3d::geometry::voxelize_mesh(p3d::io::read_ply(files.ply), coarse);
    const p3d::eval::PanopticVolume pred{torch::from_blob(v.distance.data(), {d[0], d[1], d[2]}, torch::kFloat32),
                                         torch::from_blob(v.semantic.data(), {d[0], d[1], d[2]}, torch::kInt32),
                                         torch::from_blob(v.instance.data(), {d[0], d[1], d[2]}, torch::kInt32)};
    prq = p3d::eval::summarize(p3d::eval::evaluate_image(gt, &pred, mask, options, "bench").stats, options).prq;
  }
  state.counters["prq"] = prq;
}
BENCHMARK(BM_MeshDirectAt6cmImage)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace

P3D_BENCHMARK_MAIN()
