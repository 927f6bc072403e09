// SPDX-License-Identifier: MIT
// The 3D stage per image, stage by stage, at 1 and 2 LibTorch threads (the argument).
//
// Input: the shipped furniture sample (a 320x240 view of a synthetic room), its 2D prediction by
// the shipped 2D model (cpu config) or, for the paper config, by an untrained 2D model of that
// config. The 3D weights are untrained, so the sparse structure is taken from the ground truth
// (Model3d::forward's `keep`: the targets' occupancy decides which voxels seed the next level, as
// a trained model's predictions would): the voxel counts are those of the real scene, not of a
// random network (which keeps about half of everything).
//
// BM_Lifting: back-projection + channels. BM_Forward{Cpu,Paper}/levels: the 3D network computing
// its first `levels` levels (1: encoders + frustum U-Net + coarsest heads; each further level adds
// its generative upsampling and heads), no grad. BM_Fusion: densify + panoptic fusion.
// BM_Mesh: marching cubes + labels. BM_Inference{Cpu,Paper}: the whole reconstruction of one
// image (2D stage, lifting, 3D, fusion, mesh). BM_TrainIterationCpu: one 3D training iteration
// (2D frozen: its prediction, lifting, forward, losses, backward, Adam step), target loading
// excluded. BM_SparseConvModel: one 3x3x3 sparse convolution of C -> C channels on a voxel set of
// the finest level (forward), beside BM_GemmSquare (torch::mm 1024^2) in the same run, to give the
// efficiency of the model's own convolutions (counter GFLOPs: active pairs x 2 C^2).
//
// Run as `OMP_WAIT_POLICY=PASSIVE ./build/bench_model3d` (see bench_model2d).
#include <benchmark/benchmark.h>
#include <sys/resource.h>
#include <torch/torch.h>

#include <cstdlib>

#include "core/config.h"
#include "core/runtime.h"
#include "data/dataset.h"
#include "geometry/panoptic_mesh.h"
#include "lifting/lifting.h"
#include "model2d/model2d.h"
#include "model3d/model3d.h"
#include "model3d/targets.h"
#include "reconstruct/reconstruct.h"
#include "sparse/ops.h"

using namespace p3d;

namespace {

const std::string kSample = std::string(P3D_SOURCE_DIR) + "/data/samples/front3d-furniture";
const std::string kModel2d = std::string(P3D_SOURCE_DIR) + "/models/model2d_cpu.pt";

/// Everything one config needs, built once.
struct Setup {
  Config config = Config::load("cpu");
  model3d::Model3dOptions options;
  data::Sample sample;
  model2d::Model2d model2d{nullptr};
  model2d::Prediction2d prediction;
  std::vector<int64_t> channels;
  torch::Tensor frustum;  // model grid
  std::vector<torch::Tensor> pyramid, keep;
  model3d::Targets3d targets;
  lifting::LiftedVolume lifted;

  explicit Setup(const std::string& name) : config(Config::load(name)) {
    torch::manual_seed(0);
    options = model3d::Model3dOptions::from_config(config);
    data::DatasetOptions d = data::DatasetOptions::from_config(config, data::DatasetKind::kFront3d);
    d.fields = data::kAll2d | data::kGeometry | data::kSegmentation3d | data::kWeighting;
    sample = data::Dataset(kSample, "train_list_3d.txt", d).load(0);
    if (name == "cpu") {
      model2d = model2d::load_model2d(kModel2d);
    } else {
      model2d = model2d::Model2d(model2d::Model2dOptions::from_config(config));
    }
    model2d->eval();
    prediction = model2d->predict(sample.color.unsqueeze(0)).at(0);
    channels = lifting::inference_channels(prediction.detections.scores, options.lift_score_threshold, options.max_instances);
    frustum = model3d::model_frustum_mask(sample.frustum_mask, options);
    pyramid = model3d::frustum_pyramid(frustum, options);
    std::vector<int32_t> ids;
    for (const auto& i : sample.instances2d) ids.push_back(i.id);
    targets = model3d::make_targets(sample, options, ids);
    for (const auto& l : targets.levels) keep.push_back(l.occupancy.unsqueeze(0));
    lifted = lift();
  }
  lifting::LiftedVolume lift() const {
    return reconstruct::lift_prediction(prediction, channels, options,
                                        reconstruct::model_grid(config, sample.depth_intrinsics), frustum, 0);
  }
};

Setup& setup(const std::string& name) {
  static std::map<std::string, std::unique_ptr<Setup>> setups;
  auto& s = setups[name];
  if (!s) s = std::make_unique<Setup>(name);
  return *s;
}

void set_threads(benchmark::State& state) { at::set_num_threads(static_cast<int>(state.range(0))); }

void add_level_counters(benchmark::State& state, const model3d::Output3d& out) {
  for (size_t l = 0; l < out.levels.size(); ++l)
    state.counters["voxels_l" + std::to_string(l)] = static_cast<double>(out.levels[l].occupancy.size());
}

double peak_rss_gib() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return static_cast<double>(u.ru_maxrss) / (1024.0 * 1024.0);
}

// Page faults of the process so far: first touches of memory the kernel zeroes (its cost on this
// VM: ~12-20 us per 4 KiB page, see core/runtime.cpp).
double minor_faults() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return static_cast<double>(u.ru_minflt);
}

void BM_Lifting(benchmark::State& state) {
  set_threads(state);
  Setup& s = setup("cpu");
  for (auto _ : state) benchmark::DoNotOptimize(s.lift().features);
  state.counters["lifted_voxels"] = static_cast<double>(s.lifted.coords.size(0));
}

void bench_forward(benchmark::State& state, const char* config) {
  set_threads(state);
  const bool bf16 = state.range(2) != 0;
  if (bf16 && !sparse::bf16_inference_available())
    return state.SkipWithError("this CPU (or SIMD target) has no AVX512_BF16 dot products");
  Setup& s = setup(config);
  torch::NoGradGuard no_grad;
  torch::manual_seed(0);  // the same untrained weights in every case: the same labels, the same work
  model3d::Model3dOptions options = s.options;
  options.bf16_inference = bf16;
  model3d::Model3d m(options);
  m->eval();
  const auto input = lifting::to_sparse({s.lifted});
  const int64_t levels = state.range(1);
  model3d::Output3d out = m(input, s.pyramid, levels, s.keep);  // warm-up
  const double faults = minor_faults();
  for (auto _ : state) {
    out = {};  // as for one image after another: the previous output (and its kernel maps) gone
    out = m(lifting::to_sparse({s.lifted}), s.pyramid, levels, s.keep);
    benchmark::DoNotOptimize(out.levels.back().occupancy.features());
  }
  state.counters["page_faults"] = benchmark::Counter(minor_faults() - faults, benchmark::Counter::kAvgIterations);
  add_level_counters(state, out);
  state.counters["peak_rss_GiB"] = peak_rss_gib();
}
void BM_ForwardCpu(benchmark::State& state) { bench_forward(state, "cpu"); }
void BM_ForwardPaper(benchmark::State& state) { bench_forward(state, "paper"); }

void BM_Fusion(benchmark::State& state) {
  set_threads(state);
  Setup& s = setup("cpu");
  torch::NoGradGuard no_grad;
  torch::manual_seed(0);  // the same untrained weights in every case: the same labels, the same work
  model3d::Model3d m(s.options);
  m->eval();
  const auto out = m(lifting::to_sparse({s.lifted}), s.pyramid, 0, s.keep);
  for (auto _ : state)
    benchmark::DoNotOptimize(reconstruct::panoptic_from_output(out, s.options, s.frustum, s.channels).volume.semantic);
}

void BM_Mesh(benchmark::State& state) {
  set_threads(state);
  Setup& s = setup("cpu");
  // The ground truth at the model grid (a real scene's surface, the mesh a trained model makes).
  const torch::Tensor dist = s.targets.distance.contiguous();
  const torch::Tensor sem = s.targets.levels.back().semantic.to(torch::kInt32).contiguous();
  const torch::Tensor ins = s.targets.levels.back().instance.to(torch::kInt32).contiguous();
  const auto grid = reconstruct::model_grid(s.config, s.sample.depth_intrinsics);
  size_t faces = 0;
  for (auto _ : state) {
    const auto mesh = geometry::extract_panoptic_mesh(dist.data_ptr<float>(), sem.data_ptr<int32_t>(),
                                                      ins.data_ptr<int32_t>(), grid);
    faces = mesh.faces.size();
    benchmark::DoNotOptimize(faces);
  }
  state.counters["triangles"] = static_cast<double>(faces);
}

void bench_inference(benchmark::State& state, const char* config, bool bf16 = false) {
  set_threads(state);
  if (bf16 && !sparse::bf16_inference_available())
    return state.SkipWithError("this CPU (or SIMD target) has no AVX512_BF16 dot products");
  Setup& s = setup(config);
  torch::NoGradGuard no_grad;
  torch::manual_seed(0);  // the same untrained weights in every case: the same labels, the same work
  model3d::Model3dOptions options = s.options;
  options.bf16_inference = bf16;
  model3d::Model3d m(options);
  m->eval();
  const auto grid = reconstruct::model_grid(s.config, s.sample.depth_intrinsics);
  auto run = [&] {
    const auto p = s.model2d->predict(s.sample.color.unsqueeze(0)).at(0);
    const auto ch = lifting::inference_channels(p.detections.scores, s.options.lift_score_threshold, s.options.max_instances);
    const auto lifted = reconstruct::lift_prediction(p, ch, s.options, grid, s.frustum, 0);
    const auto out = m(lifting::to_sparse({lifted}), s.pyramid, 0, s.keep);
    const auto pan = reconstruct::panoptic_from_output(out, s.options, s.frustum, ch);
    const auto& v = pan.volume;
    return geometry::extract_panoptic_mesh(v.distance.contiguous().data_ptr<float>(),
                                           v.semantic.contiguous().data_ptr<int32_t>(),
                                           v.instance.contiguous().data_ptr<int32_t>(), grid)
        .faces.size();
  };
  run();
  const double faults = minor_faults();
  size_t faces = 0;
  for (auto _ : state) benchmark::DoNotOptimize(faces = run());
  state.counters["page_faults"] = benchmark::Counter(minor_faults() - faults, benchmark::Counter::kAvgIterations);
  state.counters["triangles"] = static_cast<double>(faces);
  state.counters["peak_rss_GiB"] = peak_rss_gib();
}
void BM_InferenceCpu(benchmark::State& state) { bench_inference(state, "cpu"); }
void BM_InferenceCpuBf16(benchmark::State& state) { bench_inference(state, "cpu", true); }
void BM_InferencePaper(benchmark::State& state) { bench_inference(state, "paper"); }
void BM_InferencePaperBf16(benchmark::State& state) { bench_inference(state, "paper", true); }

void BM_TrainIterationCpu(benchmark::State& state) {
  set_threads(state);
  Setup& s = setup("cpu");
  model3d::Model3d m(s.options);
  m->train();
  torch::optim::Adam adam(m->parameters(), torch::optim::AdamOptions(1e-4));
  const auto grid = reconstruct::model_grid(s.config, s.sample.depth_intrinsics);
  std::vector<int32_t> ids;
  for (const auto& i : s.sample.instances2d) ids.push_back(i.id);
  model3d::Output3d last;
  auto iteration = [&] {
    model2d::Prediction2d p;
    {
      torch::NoGradGuard no_grad;
      p = s.model2d->predict(s.sample.color.unsqueeze(0)).at(0);
    }
    const auto ch = lifting::training_channels(p.masks, s.sample.instance_masks2d, ids, s.options.instance_match_iou);
    const auto lifted = reconstruct::lift_prediction(p, ch, s.options, grid, s.frustum, 0);
    adam.zero_grad();
    last = m(lifting::to_sparse({lifted}), s.pyramid, 0, s.keep);
    const torch::Tensor total = m->losses(last, {s.targets}).at("total");
    total.backward();
    adam.step();
    return total.item<double>();
  };
  iteration();
  for (auto _ : state) benchmark::DoNotOptimize(iteration());
  add_level_counters(state, last);
}

// The voxel sets the finest level really convolves: the generated set (every child of the kept
// middle-level voxels inside the frustum: the occupancy block runs there) and the kept set (the
// occupied voxels: distance, semantic and instance blocks), of the forward with the ground
// truth's structure. Cached per config.
struct ModelSets {
  torch::Tensor generated, kept;  // [n, 4] coordinates
};
const ModelSets& model_sets(const std::string& config) {
  static std::map<std::string, ModelSets> cache;
  auto it = cache.find(config);
  if (it != cache.end()) return it->second;
  Setup& s = setup(config);
  torch::NoGradGuard no_grad;
  torch::manual_seed(0);  // the same untrained weights in every case: the same labels, the same work
  model3d::Model3d m(s.options);
  m->eval();
  const auto out = m(lifting::to_sparse({s.lifted}), s.pyramid, 0, s.keep);
  const auto& finest = out.levels.back();
  return cache[config] = {finest.occupancy.coordinates().clone(), finest.semantic.coordinates().clone()};
}

// BM_SparseConvModel/config/set/C/bf16: one 3x3x3 convolution C -> C on a model set (0 generated,
// 1 kept) of the cpu (0) or paper (1) config, in float (bf16 0) or with bf16 products (1); counter GFLOPs: active pairs x 2 C^2 per second,
// fill: active pairs / (27 x voxels).
void BM_SparseConvModel(benchmark::State& state) {
  at::set_num_threads(2);
  const ModelSets& sets = model_sets(state.range(0) == 0 ? "cpu" : "paper");
  const torch::Tensor& coords = state.range(1) == 0 ? sets.generated : sets.kept;
  const int64_t C = state.range(2);
  const auto x = sparse::SparseTensor::from_coordinates(coords, torch::randn({coords.size(0), C}));
  const torch::Tensor w = torch::randn({27, C, C});
  if (state.range(3) != 0 && !sparse::bf16_inference_available())
    return state.SkipWithError("this CPU (or SIMD target) has no AVX512_BF16 dot products");
  sparse::Bf16InferenceGuard bf16(state.range(3) != 0);
  auto y = sparse::conv3d(x, w, {}, sparse::ConvOptions(3));
  const auto map = x.manager()->kernel_map(x.coordinate_set(), y.coordinate_set(), 3, false);
  const int64_t pairs = map->pairs();
  for (auto _ : state) benchmark::DoNotOptimize(sparse::conv3d(x, w, {}, sparse::ConvOptions(3)).features());
  const double flops = 2.0 * static_cast<double>(pairs) * static_cast<double>(C * C);
  state.counters["GFLOPs"] = benchmark::Counter(flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["voxels"] = static_cast<double>(coords.size(0));
  state.counters["fill"] = static_cast<double>(pairs) / (27.0 * static_cast<double>(coords.size(0)));
}

void BM_GemmSquare(benchmark::State& state) {
  at::set_num_threads(2);
  const torch::Tensor a = torch::randn({1024, 1024}), b = torch::randn({1024, 1024});
  for (auto _ : state) benchmark::DoNotOptimize(torch::mm(a, b));
  state.counters["GFLOPs"] = benchmark::Counter(2.0 * 1024 * 1024 * 1024 * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
}

}  // namespace

#define P3D_THREADS_ARGS ArgName("threads")->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)
BENCHMARK(BM_GemmSquare)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_SparseConvModel)->ArgNames({"paper", "kept", "C", "bf16"})->ArgsProduct({{0, 1}, {0, 1}, {8, 16, 32, 64}, {0, 1}})->Unit(benchmark::kMillisecond);
BENCHMARK(BM_Lifting)->P3D_THREADS_ARGS;
BENCHMARK(BM_ForwardCpu)->ArgNames({"threads", "levels", "bf16"})->ArgsProduct({{1, 2}, {1, 2, 3}, {0, 1}})->Unit(benchmark::kMillisecond);
BENCHMARK(BM_Fusion)->P3D_THREADS_ARGS;
BENCHMARK(BM_Mesh)->P3D_THREADS_ARGS;
BENCHMARK(BM_InferenceCpu)->P3D_THREADS_ARGS->MinTime(3.0);
BENCHMARK(BM_InferenceCpuBf16)->P3D_THREADS_ARGS->MinTime(3.0);
BENCHMARK(BM_TrainIterationCpu)->P3D_THREADS_ARGS->MinTime(5.0);
BENCHMARK(BM_ForwardPaper)->ArgNames({"threads", "levels", "bf16"})->ArgsProduct({{2}, {1, 2, 3}, {0, 1}})->Unit(benchmark::kMillisecond);
BENCHMARK(BM_InferencePaper)->ArgName("threads")->Arg(2)->Unit(benchmark::kMillisecond)->MinTime(10.0);
BENCHMARK(BM_InferencePaperBf16)->ArgName("threads")->Arg(2)->Unit(benchmark::kMillisecond)->MinTime(10.0);

int main(int argc, char** argv) {
  configure_tensor_runtime();
  const char* policy = std::getenv("OMP_WAIT_POLICY");
  benchmark::AddCustomContext("OMP_WAIT_POLICY", policy ? policy : "(unset: OpenMP workers spin)");
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
