// SPDX-License-Identifier: MIT
// The whole 2D stage (encoder, depth decoder + θ, Mask R-CNN inference with pasted masks) per
// 320x240 image, next to a plain ResNet-18 encoder forward measured in the same run. Untrained
// weights: the score threshold is set to 0 and max_detections kept, so that the mask head and
// pasting run on the config's full number of detections (the worst case).
#include <benchmark/benchmark.h>
#include <torch/torch.h>

#include "core/config.h"
#include "model/model2d.h"

using namespace p3d;

namespace {

model::Model2dOptions options_of(const char* config) {
  model::Model2dOptions o = model::Model2dOptions::from_config(Config::load(config));
  o.detection.score_threshold = 0.0;
  return o;
}

void BM_ResNet18Forward(benchmark::State& state) {
  torch::manual_seed(0);
  torch::NoGradGuard no_grad;
  model::ResNet18 net;
  net->eval();
  const auto image = torch::randn({1, 3, 240, 320});
  net->forward(image);  // warm-up
  for (auto _ : state) benchmark::DoNotOptimize(net->forward(image).layer4);
}

void bench_model(benchmark::State& state, const char* config) {
  torch::manual_seed(0);
  model::Model2d m(options_of(config));
  m->eval();
  const auto image = torch::randn({1, 3, 240, 320});
  m->predict(image);  // warm-up
  int64_t dets = 0;
  for (auto _ : state) {
    auto p = m->predict(image);
    dets = p[0].detections.boxes.size(0);
    benchmark::DoNotOptimize(p[0].masks);
  }
  state.counters["detections"] = static_cast<double>(dets);
}

void BM_Model2dPaper(benchmark::State& state) { bench_model(state, "paper"); }
void BM_Model2dCpu(benchmark::State& state) { bench_model(state, "cpu"); }

}  // namespace

BENCHMARK(BM_ResNet18Forward)->Unit(benchmark::kMillisecond)->MinTime(2.0);
BENCHMARK(BM_Model2dPaper)->Unit(benchmark::kMillisecond)->MinTime(3.0);
BENCHMARK(BM_Model2dCpu)->Unit(benchmark::kMillisecond)->MinTime(3.0);
BENCHMARK_MAIN();
