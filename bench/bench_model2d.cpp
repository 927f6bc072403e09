// SPDX-License-Identifier: MIT
// The 2D stage per 320x240 image, next to a plain ResNet-18 encoder forward measured in the same
// run; each at 1 and 2 LibTorch threads (the argument). Untrained weights: the score threshold is
// set to 0 and max_detections kept, so that the mask head and pasting run on the config's full
// number of detections (the worst case).
//
// BM_Model2d{Cpu,Paper}: the whole stage (Model2d::predict: resize, encoder, depth decoder + θ,
// RPN, box head, per-class NMS, mask head, pasting). BM_Cpu<Stage>: the cpu config's stages one
// by one on the same image (post-processing = BM_CpuDetect - RPN - box head - mask head).
// BM_Train2dCpuIteration: one training iteration of the cpu config at its batch size (forward,
// losses, backward, Adam step) on copies of the shipped furniture sample, without data loading;
// also with the mask head's fine features, for their cost against the plain iteration.
// BM_RoiAlign: RoIAlign forward + backward at a cpu training iteration's size (4 images' C4 maps
// of 256 channels, 256 RoIs, 14x14 bins) on each SIMD target (sparse::simd_targets(), forced in
// turn with set_simd_target; the last, scalar, is the baseline of the same run).
//
// Run it as `OMP_WAIT_POLICY=PASSIVE ./build/bench_model2d`: with OpenMP's default (spinning)
// wait policy the threads:2 rows measure idle workers spinning against each other whenever the
// machine is shared (core/runtime.h).
#include <benchmark/benchmark.h>
#include <torch/torch.h>

#include <cstdlib>

#include "core/config.h"
#include "core/runtime.h"
#include "data/dataset.h"
#include "model2d/detection_ops.h"
#include "model2d/model2d.h"
#include "sparse/ops.h"
#include "train/trainer2d.h"

using namespace p3d;

namespace {

model2d::Model2dOptions options_of(const char* config) {
  model2d::Model2dOptions o = model2d::Model2dOptions::from_config(Config::load(config));
  o.detection.score_threshold = 0.0;
  return o;
}

const torch::Tensor& image_320x240() {
  static const torch::Tensor image = [] {
    torch::manual_seed(1);
    return torch::randn({1, 3, 240, 320});
  }();
  return image;
}

void BM_ResNet18Forward(benchmark::State& state) {
  at::set_num_threads(static_cast<int>(state.range(0)));
  torch::manual_seed(0);
  torch::NoGradGuard no_grad;
  model2d::ResNet18 net;
  net->eval();
  net->forward(image_320x240());  // warm-up
  for (auto _ : state) benchmark::DoNotOptimize(net->forward(image_320x240()).layer4);
}

void bench_model(benchmark::State& state, const char* config) {
  at::set_num_threads(static_cast<int>(state.range(0)));
  torch::manual_seed(0);
  model2d::Model2d m(options_of(config));
  m->eval();
  m->predict(image_320x240());  // warm-up
  int64_t dets = 0;
  for (auto _ : state) {
    auto p = m->predict(image_320x240());
    dets = p[0].detections.boxes.size(0);
    benchmark::DoNotOptimize(p[0].masks);
  }
  state.counters["detections"] = static_cast<double>(dets);
}

void BM_Model2dPaper(benchmark::State& state) { bench_model(state, "paper"); }
void BM_Model2dCpu(benchmark::State& state) { bench_model(state, "cpu"); }

/// The cpu model and the inputs of each of its stages on the benchmark image.
struct CpuStages {
  model2d::Model2d model{nullptr};
  torch::Tensor input;                 // model input
  model2d::EncoderFeatures features;
  std::array<int64_t, 2> size{};       // model input {height, width}
  torch::Tensor proposals, detections;  // RoIs [R, 5]
  model2d::Detections dets;

  static CpuStages& get() {
    static CpuStages s = [] {
      torch::NoGradGuard no_grad;
      CpuStages c;
      torch::manual_seed(0);
      c.model = model2d::Model2d(options_of("cpu"));
      c.model->eval();
      const auto& o = c.model->options;
      c.size = {o.input_height, o.input_width};
      c.input = torch::nn::functional::interpolate(image_320x240(), torch::nn::functional::InterpolateFuncOptions()
                                                                      .size(std::vector<int64_t>{c.size[0], c.size[1]})
                                                                      .mode(torch::kBilinear)
                                                                      .align_corners(false)
                                                                      .antialias(true));
      c.features = c.model->encoder->forward(c.input);
      const auto rpn = c.model->detection->rpn(c.features.layer3, c.size, false);
      c.proposals = torch::cat({torch::zeros({rpn.proposals[0].size(0), 1}), rpn.proposals[0]}, 1);
      c.dets = c.model->detection->detect(c.features.layer3, c.size)[0];
      c.detections = torch::cat({torch::zeros({c.dets.boxes.size(0), 1}), c.dets.boxes}, 1);
      return c;
    }();
    return s;
  }
};

template <typename F>
void bench_stage(benchmark::State& state, F&& stage) {
  at::set_num_threads(static_cast<int>(state.range(0)));
  CpuStages& s = CpuStages::get();
  torch::NoGradGuard no_grad;
  stage(s);  // warm-up
  for (auto _ : state) stage(s);
}

void BM_CpuEncoder(benchmark::State& st) {
  bench_stage(st, [](CpuStages& s) { benchmark::DoNotOptimize(s.model->encoder->forward(s.input).layer4); });
}
void BM_CpuDepthDecoder(benchmark::State& st) {
  bench_stage(st, [](CpuStages& s) { benchmark::DoNotOptimize(s.model->depth->forward(s.features).depth); });
}
void BM_CpuRpn(benchmark::State& st) {
  bench_stage(st, [](CpuStages& s) { benchmark::DoNotOptimize(s.model->detection->rpn(s.features.layer3, s.size, false)); });
  st.counters["proposals"] = static_cast<double>(CpuStages::get().proposals.size(0));
}
void BM_CpuBoxHead(benchmark::State& st) {
  bench_stage(st, [](CpuStages& s) { benchmark::DoNotOptimize(s.model->detection->box_head(s.features.layer3, s.proposals)); });
}
void BM_CpuMaskHead(benchmark::State& st) {
  bench_stage(st, [](CpuStages& s) { benchmark::DoNotOptimize(s.model->detection->mask_head(s.features.layer3, s.detections)); });
  st.counters["detections"] = static_cast<double>(CpuStages::get().detections.size(0));
}
void BM_CpuDetect(benchmark::State& st) {
  bench_stage(st, [](CpuStages& s) { benchmark::DoNotOptimize(s.model->detection->detect(s.features.layer3, s.size)); });
}
void BM_CpuPasteMasks(benchmark::State& st) {
  bench_stage(st, [](CpuStages& s) {
    benchmark::DoNotOptimize(model2d::paste_masks(s.dets.mask_probs, s.dets.boxes, 240, 320, 2.0));
  });
}

void BM_Train2dCpuIteration(benchmark::State& state) {
  at::set_num_threads(static_cast<int>(state.range(0)));
  const Config config = Config::load("cpu");
  data::DatasetOptions dopts = data::DatasetOptions::from_config(config, data::DatasetKind::kFront3d);
  dopts.fields = data::kAll2d;
  const data::Dataset set(std::string(P3D_SOURCE_DIR) + "/data/samples/front3d-furniture", "train_list_3d.txt", dopts);
  std::mt19937 rng(0);
  const auto sample = set.try_load(0, &rng);
  if (!sample) {
    state.SkipWithError("the shipped sample data/samples/front3d-furniture could not be loaded");
    return;
  }
  const train::Train2dOptions to = train::Train2dOptions::from_config(config);
  const std::vector<const data::Sample*> samples(static_cast<size_t>(to.batch_size), &*sample);
  std::vector<bool> flip;
  for (int64_t b = 0; b < to.batch_size; ++b) flip.push_back(b % 2 == 1);
  const model2d::Batch2d batch = train::make_batch(samples, flip);
  torch::manual_seed(0);
  model2d::Model2dOptions mo = model2d::Model2dOptions::from_config(config);
  const bool fine_masks = state.range(2) != 0;
  if (fine_masks) mo.mask_fine_layers = {1, 2};  // configs/cpu_continue2d_fine_masks.json's
  model2d::Model2d m(mo);
  m->train();
  torch::optim::Adam optimizer(m->parameters(), torch::optim::AdamOptions(to.learning_rate));
  const bool bf16 = state.range(1) != 0;
  auto iteration = [&] {
    optimizer.zero_grad();
    const torch::Tensor total = m->losses(batch, bf16)["total"];
    total.backward();
    optimizer.step();
    return total.item<double>();
  };
  iteration();  // warm-up
  for (auto _ : state) benchmark::DoNotOptimize(iteration());
  state.counters["batch"] = static_cast<double>(to.batch_size);
  state.counters["instances"] = static_cast<double>(sample->instances2d.size());
  state.SetLabel(std::string(bf16 ? "bfloat16 autocast" : "float32") + (fine_masks ? ", fine mask features" : ""));
}

void BM_RoiAlign(benchmark::State& state) {
  at::set_num_threads(1);
  const std::vector<std::string> targets = sparse::simd_targets();
  const auto t = static_cast<size_t>(state.range(0));
  if (t >= targets.size()) return state.SkipWithError("this CPU runs fewer SIMD targets");
  sparse::set_simd_target(targets[t]);
  torch::manual_seed(0);
  const auto input = torch::randn({4, 256, 8, 10}).contiguous(torch::MemoryFormat::ChannelsLast).requires_grad_(true);
  // 64 RoIs per image inside its 160x120 model input (C4 stride 16).
  const auto xy = torch::rand({256, 2}) * torch::tensor({120.f, 80.f});
  const auto wh = 8 + torch::rand({256, 2}) * torch::tensor({40.f, 40.f});
  const auto batch = torch::arange(256, torch::kLong).div(64, "floor").to(torch::kFloat).unsqueeze(1);
  const auto rois = torch::cat({batch, xy, xy + wh}, 1);
  const auto grad = torch::randn({256, 256, 14, 14});
  auto pass = [&] {
    const auto out = model2d::roi_align(input, rois, 14, 1.0 / 16, 2);
    out.backward(grad.contiguous(torch::MemoryFormat::ChannelsLast));
    input.mutable_grad().reset();
  };
  pass();  // warm-up
  for (auto _ : state) pass();
  sparse::set_simd_target("");
  state.SetLabel(targets[t]);
}

}  // namespace

#define P3D_THREADS_ARGS ArgName("threads")->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)
BENCHMARK(BM_ResNet18Forward)->P3D_THREADS_ARGS->MinTime(2.0);
BENCHMARK(BM_Model2dPaper)->P3D_THREADS_ARGS->MinTime(3.0);
BENCHMARK(BM_Model2dCpu)->P3D_THREADS_ARGS->MinTime(3.0);
BENCHMARK(BM_CpuEncoder)->P3D_THREADS_ARGS;
BENCHMARK(BM_CpuDepthDecoder)->P3D_THREADS_ARGS;
BENCHMARK(BM_CpuRpn)->P3D_THREADS_ARGS;
BENCHMARK(BM_CpuBoxHead)->P3D_THREADS_ARGS;
BENCHMARK(BM_CpuMaskHead)->P3D_THREADS_ARGS;
BENCHMARK(BM_CpuDetect)->P3D_THREADS_ARGS;
BENCHMARK(BM_CpuPasteMasks)->P3D_THREADS_ARGS;
// threads x {float32, bfloat16 autocast of the encoder and depth decoder (train2d.bfloat16_autocast)},
// and float32 with the mask head's fine features (model2d.detection.mask_fine_layers [1, 2]).
BENCHMARK(BM_Train2dCpuIteration)
    ->ArgNames({"threads", "bf16", "fine_masks"})
    ->ArgsProduct({{1, 2}, {0, 1}, {0}})
    ->Args({1, 0, 1})
    ->Args({2, 0, 1})
    ->Unit(benchmark::kMillisecond)
    ->MinTime(5.0);
// Target index into sparse::simd_targets() (best first; indices past this CPU's last skip with a
// message): e.g. avx512, avx2, sse4, scalar on an AVX-512 x86-64 CPU (avx512_dl first where the
// CPU has it).
BENCHMARK(BM_RoiAlign)->ArgName("target")->DenseRange(0, 4)->Unit(benchmark::kMillisecond);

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
