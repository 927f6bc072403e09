// SPDX-License-Identifier: MIT
// Synthetic data generation (`panoptic3d synth`): the stages of one view of a furniture room and
// one whole room, against the analytic box-room volumes measured in the same run as baseline.
// Target (issue 3): >= 1 kept view with its full 256^3 ground truth every 5 s on 2 cores; the
// "kept views / s" counter of BM_SynthRoom is that number.
#include <benchmark/benchmark.h>

#include <filesystem>
#include <optional>

#include "bench_main.h"
#include "synth/box_scene.h"
#include "synth/furniture_room.h"
#include "synth/path_tracer.h"

namespace {

using namespace p3d;
using namespace p3d::synth;

const FurnitureLibrary& library() {
  static const FurnitureLibrary lib(SynthOptions().catalogs, SynthOptions().class_table);
  return lib;
}

geometry::FrustumGrid grid_of(const SynthOptions& o) {
  geometry::FrustumGridOptions go = o.grid;
  go.intrinsics = o.intrinsics.rescaled(160, 120);
  return geometry::FrustumGrid(go);
}

struct Fixture {
  SynthOptions opt;
  FurnitureRoom room;
  std::optional<TriangleBvh> bvh;
  geometry::Mat4 c2w{};
  explicit Fixture(int threads) {
    opt.threads = threads;
    room = generate_room(library(), opt, 1, 0, ModelSplit::kShared);
    bvh.emplace(room.scene);
    const auto& c = room.cells[0];
    c2w = look_transform({c[0] + 0.3, opt.camera_height, c[1] + 0.3}, 0.8, 0.1);
  }
};

// Baseline: exact box-room volumes of the analytic generator (make-sample).
void BM_BoxRoomVolumes(benchmark::State& state) {
  const BoxScene scene = random_box_scene(1);
  SynthOptions o;
  const geometry::FrustumGrid grid = grid_of(o);
  const geometry::Mat4 c2w = look_transform({1.0, 0.75, 1.0}, 0.6, 0.1);
  for (auto _ : state) benchmark::DoNotOptimize(compute_volumes(scene, grid, c2w, 12.0).distance.data());
}
BENCHMARK(BM_BoxRoomVolumes)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_RenderView(benchmark::State& state) {
  Fixture f(static_cast<int>(state.range(0)));
  for (auto _ : state)
    benchmark::DoNotOptimize(render_triangle_view(f.room.scene, *f.bvh, f.opt.intrinsics, f.c2w, f.opt.threads).rgb.data.data());
  state.counters["triangles"] = static_cast<double>(f.room.scene.num_triangles());
}
BENCHMARK(BM_RenderView)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();

// The path tracer (RGB of a kept view) with the own BVH vs Embree as its ray caster; arg 0:
// threads, arg 1: 0 own, 1 Embree. Rays counts camera, shadow and bounce rays.
void BM_PathTraceView(benchmark::State& state) {
  Fixture f(static_cast<int>(state.range(0)));
  const std::unique_ptr<RayCaster> caster =
      state.range(1) ? RayCaster::embree(f.room.scene) : RayCaster::own(f.room.scene);
  PathTraceOptions po = f.opt.render;
  po.threads = f.opt.threads;
  for (auto _ : state)
    benchmark::DoNotOptimize(path_trace_view(f.room.scene, f.room.lights, *caster, f.opt.intrinsics, f.c2w, po, 1).data.data());
  state.counters["triangles"] = static_cast<double>(f.room.scene.num_triangles());
  state.counters["lights"] = static_cast<double>(f.room.lights.size());
}
BENCHMARK(BM_PathTraceView)->Args({1, 0})->Args({1, 1})->Args({2, 0})->Args({2, 1})->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_TriangleVolumes(benchmark::State& state) {
  Fixture f(static_cast<int>(state.range(0)));
  const geometry::FrustumGrid grid = grid_of(f.opt);
  VolumeOptions vo;
  vo.threads = f.opt.threads;
  for (auto _ : state) benchmark::DoNotOptimize(compute_triangle_volumes(f.room.scene, grid, f.c2w, vo).distance.data());
}
BENCHMARK(BM_TriangleVolumes)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();

// Whole rooms (layout, meshes, 10 camera positions, rules, GT, files), 2 threads.
void BM_SynthRoom(benchmark::State& state) {
  SynthOptions opt;
  opt.threads = 2;
  const std::string root = std::filesystem::temp_directory_path().string() + "/p3d_bench_synth";
  int64_t kept = 0, room = 0;
  for (auto _ : state) {
    std::filesystem::remove_all(root);
    kept += generate_rooms(root, library(), opt, 1, room, room + 1).views_kept;
    ++room;
  }
  std::filesystem::remove_all(root);
  state.counters["kept views/s"] = benchmark::Counter(static_cast<double>(kept), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_SynthRoom)->Unit(benchmark::kSecond)->UseRealTime()->Iterations(3);

}  // namespace

P3D_BENCHMARK_MAIN()
