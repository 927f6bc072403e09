// SPDX-License-Identifier: MIT
#include "train/trainer2d.h"

#include <torch/optim/adam.h>
#include <torch/serialize/archive.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <optional>
#include <sstream>

#include "core/atomic_file.h"
#include "core/error.h"
#include "core/log.h"
#include "core/module_state.h"
#include "eval/metrics_2d.h"
#include "model2d/autocast.h"
#include "train/checkpoint.h"
#include "train/data_parallel.h"
#include "train/loop.h"

namespace p3d::train {

namespace fs = std::filesystem;

Train2dOptions Train2dOptions::from_config(const Config& c) {
  Train2dOptions o;
  o.read(c, "train2d");
  o.brightness = c.get_double("train2d.augment.brightness");
  o.contrast = c.get_double("train2d.augment.contrast");
  o.saturation = c.get_double("train2d.augment.saturation");
  o.flip_probability = c.get_double("train2d.augment.flip_probability");
  // Optional (older run folders lack them): blur and sensor noise.
  auto optional = [&](const std::string& key, double fallback) {
    return c.has("train2d.augment." + key) ? c.get_double("train2d.augment." + key) : fallback;
  };
  o.blur_probability = optional("blur_probability", 0.0);
  o.max_blur_sigma = optional("max_blur_sigma", 0.0);
  o.max_noise_sigma = optional("max_noise_sigma", 0.0);
  o.bfloat16_autocast = c.has("train2d.bfloat16_autocast") && c.get_bool("train2d.bfloat16_autocast");
  P3D_CHECK_INPUT(!(o.bfloat16_autocast && o.float64), c.source(),
                  ": train2d.bfloat16_autocast and train2d.float64 exclude each other");
  P3D_CHECK_INPUT(o.blur_probability >= 0 && o.blur_probability <= 1 && o.max_blur_sigma >= 0 && o.max_blur_sigma <= 10 &&
                      o.max_noise_sigma >= 0 && o.max_noise_sigma <= 1,
                  c.source(), ": train2d.augment: blur_probability must be in [0, 1], max_blur_sigma in [0, 10], "
                  "max_noise_sigma in [0, 1]");
  return o;
}

namespace {
const torch::Tensor& imagenet_mean() {
  static const torch::Tensor m = torch::tensor({0.485f, 0.456f, 0.406f}).view({3, 1, 1});
  return m;
}
const torch::Tensor& imagenet_std() {
  static const torch::Tensor s = torch::tensor({0.229f, 0.224f, 0.225f}).view({3, 1, 1});
  return s;
}
}  // namespace

torch::Tensor color_jitter(const torch::Tensor& color, double brightness, double contrast, double saturation,
                           std::mt19937& rng) {
  auto factor = [&rng](double x) { return std::uniform_real_distribution<double>(1 - x, 1 + x)(rng); };
  const double fb = factor(brightness), fc = factor(contrast), fs = factor(saturation);
  torch::Tensor x = color * imagenet_std() + imagenet_mean();
  x = (x * fb).clamp(0, 1);
  const torch::Tensor w = torch::tensor({0.299f, 0.587f, 0.114f}).view({3, 1, 1});
  const torch::Tensor mean_grey = (x * w).sum(0).mean();
  x = ((x - mean_grey) * fc + mean_grey).clamp(0, 1);
  const torch::Tensor grey = (x * w).sum(0, /*keepdim=*/true);
  x = ((x - grey) * fs + grey).clamp(0, 1);
  return (x - imagenet_mean()) / imagenet_std();
}

torch::Tensor blur_and_noise(const torch::Tensor& color, double blur_probability, double max_blur_sigma,
                             double max_noise_sigma, std::mt19937& rng) {
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  // Draw every number whether or not it is used, so the stream does not depend on the outcome.
  const bool blur = unit(rng) < blur_probability;
  const double sigma = max_blur_sigma * unit(rng);
  const double noise = max_noise_sigma * unit(rng);
  const uint64_t noise_seed = (static_cast<uint64_t>(rng()) << 32) | rng();
  if ((!blur || sigma < 0.05) && noise <= 0) return color;
  torch::Tensor x = color * imagenet_std() + imagenet_mean();
  if (blur && sigma >= 0.05) {
    // Separable Gaussian, radius ceil(3 sigma), borders replicated (no darkening at the edges).
    const int64_t r = static_cast<int64_t>(std::ceil(3.0 * sigma));
    std::vector<float> taps;
    double sum = 0;
    for (int64_t i = -r; i <= r; ++i) sum += std::exp(-0.5 * i * i / (sigma * sigma));
    for (int64_t i = -r; i <= r; ++i) taps.push_back(static_cast<float>(std::exp(-0.5 * i * i / (sigma * sigma)) / sum));
    const torch::Tensor k = torch::tensor(taps).to(x.dtype());
    torch::Tensor y = torch::replication_pad2d(x.unsqueeze(1), {r, r, r, r});  // [3, 1, H+2r, W+2r]
    y = torch::conv2d(y, k.view({1, 1, 1, -1}));
    y = torch::conv2d(y, k.view({1, 1, -1, 1}));
    x = y.squeeze(1);
  }
  if (noise > 0) {
    // Gaussian sensor noise per pixel and channel, from its own stream.
    std::mt19937 noise_rng(static_cast<uint32_t>(noise_seed ^ (noise_seed >> 32)));
    std::normal_distribution<float> n(0.0f, static_cast<float>(noise));
    torch::Tensor eps = torch::empty(x.sizes(), torch::kFloat);
    float* e = eps.data_ptr<float>();
    for (int64_t i = 0; i < eps.numel(); ++i) e[i] = n(noise_rng);
    x = x + eps.to(x.dtype());
  }
  return (x.clamp(0, 1) - imagenet_mean()) / imagenet_std();
}

model2d::Batch2d make_batch(const std::vector<const data::Sample*>& samples, const std::vector<bool>& flip) {
  model2d::Batch2d batch;
  std::vector<torch::Tensor> images, depths;
  for (size_t b = 0; b < samples.size(); ++b) {
    const data::Sample& s = *samples[b];
    TORCH_CHECK(s.color.defined() && s.depth.defined(), "make_batch: sample ", s.name, " lacks color or depth");
    const bool f = !flip.empty() && flip[b];
    const int64_t W = s.color.size(2), H = s.color.size(1);
    images.push_back(f ? s.color.flip({2}) : s.color);
    depths.push_back(f ? s.depth.flip({1}) : s.depth);
    model2d::InstanceTargets t;
    const auto K = static_cast<int64_t>(s.instances2d.size());
    t.boxes = torch::zeros({K, 4});
    t.labels = torch::zeros({K}, torch::kLong);
    auto bx = t.boxes.accessor<float, 2>();
    for (int64_t k = 0; k < K; ++k) {
      const auto& box = s.instances2d[k].box;
      const float x1 = box[0], x2 = box[2] + 1;
      bx[k][0] = f ? static_cast<float>(W) - x2 : x1;
      bx[k][2] = f ? static_cast<float>(W) - x1 : x2;
      bx[k][1] = box[1];
      bx[k][3] = box[3] + 1;
      t.labels[k] = s.instances2d[k].semantic;
    }
    t.masks = K > 0 ? s.instance_masks2d.to(torch::kFloat) : torch::zeros({0, H, W});
    if (f) t.masks = t.masks.flip({2});
    batch.instances.push_back(t);
  }
  batch.images = torch::stack(images);
  batch.depth = torch::stack(depths);
  return batch;
}

namespace {

const std::vector<std::string> kLossKeys = {"total",         "depth",   "depth_gradient", "depth_normal", "rpn_objectness",
                                            "rpn_box",       "roi_class", "roi_box",      "mask"};

// The top-level keys of `config` that `stored` lacks or holds with another value, comma-separated.
std::string differing_keys(const nlohmann::json& stored, const nlohmann::json& config) {
  std::string keys;
  for (const auto& [k, v] : config.items())
    if (!stored.contains(k) || stored[k] != v) keys += (keys.empty() ? "" : ", ") + k;
  return keys;
}

// Weights in the training dtype: a float64 run resumes exactly.
void save_checkpoint(model2d::Model2d& model, torch::optim::Adam& optimizer, const nlohmann::json& config,
                     int64_t iteration, const std::string& path, torch::Dtype dtype) {
  torch::serialize::OutputArchive archive;
  model2d::write_model_state(model, archive, dtype);
  archive.write("config_json", c10::IValue(config.dump()));
  write_training_state(archive, optimizer, iteration);
  write_file_atomic(path, [&](std::ostream& out) { archive.save_to(out); });
}

}  // namespace

Train2dResult train_2d(const Config& config, const std::string& data_root, const std::string& out_dir, bool resume,
                       int64_t iterations, const DistributedOptions& distributed, const std::string& init) {
  TORCH_CHECK(init.empty() || !resume, "train_2d: init and resume exclude each other");
  const Train2dOptions to = Train2dOptions::from_config(config);
  const int64_t total_iterations = iterations > 0 ? iterations : to.iterations;
  // Before anything of the run folder is touched.
  if (to.bfloat16_autocast) {
    P3D_CHECK_INPUT(model2d::bfloat16_convolutions_available(), config.source(),
                    ": train2d.bfloat16_autocast needs bfloat16 convolutions, which LibTorch's oneDNN has only on "
                    "AVX-512 CPUs; this one cannot run them: train with it off");
    log_info(__builtin_cpu_supports("avx512bf16")
                 ? "train-2d: encoder, depth decoder and RoI heads under bfloat16 autocast (AVX512_BF16)"
                 : "train-2d: encoder, depth decoder and RoI heads under bfloat16 autocast; this CPU has no "
                   "AVX512_BF16, so oneDNN emulates its products with AVX-512 (slower than native)");
  }
  const std::vector<int64_t> slots = batch_slots(to.batch_size, distributed);  // before waiting for the others
  DataParallel dp(distributed);
  dp.check_same_config(config.json());
  data::DatasetOptions dopts = data::DatasetOptions::from_config(config);
  dopts.fields = data::kAll2d;
  const data::Dataset train_set(data_root, to.train_list, dopts);
  P3D_CHECK_INPUT(train_set.size() > 0, data_root, "/", to.train_list, ": no samples");
  std::optional<data::Dataset> val_set;
  if (dp.is_root() && fs::exists(fs::path(data_root) / to.val_list)) val_set.emplace(data_root, to.val_list, dopts);
  if (dp.is_root()) make_directories(out_dir);
  const std::string ckpt = (fs::path(out_dir) / "checkpoint.pt").string();
  const std::string csv = (fs::path(out_dir) / "losses.csv").string();

  torch::manual_seed(to.seed);
  nlohmann::json config_json = config.json();
  model2d::Model2d model(model2d::Model2dOptions::from_config(config));
  const torch::Dtype dtype = to.float64 ? torch::kDouble : torch::kFloat;
  model->to(dtype);
  torch::optim::Adam optimizer(model->parameters(), torch::optim::AdamOptions(to.learning_rate).weight_decay(to.weight_decay));
  int64_t start = 0;
  if (resume) {
    P3D_CHECK_INPUT(!dp.is_root() || fs::exists(ckpt), ckpt, ": --resume given but there is no checkpoint");
    torch::serialize::InputArchive archive = dp.open_archive_from_root(ckpt);
    // The weights only fit the architecture they were trained with.
    const nlohmann::json stored_model = model2d::read_model_config(archive, ckpt).value("model2d", nlohmann::json());
    if (stored_model != config_json["model2d"]) {
      const std::string keys = differing_keys(stored_model, config_json["model2d"]);
      throw InputError(ckpt + ": trained with another model2d config (differs in: " + keys + "); resume with the run's " +
                       (fs::path(out_dir) / "config.json").string());
    }
    model2d::read_model_state(model, archive, ckpt);
    start = read_training_state(archive, optimizer, ckpt);
    if (dp.is_root()) truncate_csv(csv, start);
    log_info("resumed from " + ckpt + " at iteration " + std::to_string(start));
  } else {
    if (!init.empty()) {
      torch::serialize::InputArchive archive = dp.open_archive_from_root(init);
      const nlohmann::json stored_model = model2d::read_model_config(archive, init).value("model2d", nlohmann::json());
      const std::string keys = differing_keys(stored_model, config_json["model2d"]);
      // Names a weight that does not fit; modules the config adds at a zero start may be absent.
      const std::vector<std::string> absent = model2d::read_model_state(model, archive, init, model->zero_started_modules());
      std::string kept;
      for (const auto& a : absent) kept += (kept.empty() ? "" : ", ") + a;
      log_info("initialised from " + init + " (iteration 0 of this schedule, new optimizer state" +
               (keys.empty() ? std::string() : "; its model2d config differs in: " + keys) +
               (kept.empty() ? std::string() : "; not in it, so started at zero: " + kept) + ")");
    }
    if (dp.is_root()) write_csv_header(csv, kLossKeys);
  }
  dp.broadcast_module(*model);  // every rank starts from rank 0's weights
  if (dp.is_root()) write_file_atomic((fs::path(out_dir) / "config.json").string(), config_json.dump(2) + "\n");
  model->train();

  // This rank's items of the batch of an iteration, each from (seed, iteration, item) alone:
  // every random choice of its sample and augmentation, so resuming replays it and the batch
  // does not depend on how many ranks share it.
  auto prepare_batch = [&](int64_t it) {
    std::vector<data::Sample> samples;
    std::vector<uint64_t> sampling_seeds;
    std::vector<bool> flip;
    std::uniform_int_distribution<size_t> pick(0, train_set.size() - 1);
    std::bernoulli_distribution coin(to.flip_probability);
    for (const int64_t slot : slots) {
      std::mt19937 rng = batch_item_rng(to.seed, it, slot);
      for (int tries = 0; tries < 4; ++tries) {
        std::optional<data::Sample> s = train_set.try_load(pick(rng), &rng);
        if (!s) continue;
        s->color = color_jitter(s->color, to.brightness, to.contrast, to.saturation, rng);
        s->color = blur_and_noise(s->color, to.blur_probability, to.max_blur_sigma, to.max_noise_sigma, rng);
        flip.push_back(coin(rng));
        sampling_seeds.push_back((static_cast<uint64_t>(rng()) << 32) | rng());
        samples.push_back(std::move(*s));
        break;
      }
    }
    P3D_CHECK_INPUT(!samples.empty(), data_root, ": no training sample could be loaded");
    std::vector<const data::Sample*> ptrs;
    for (auto& s : samples) ptrs.push_back(&s);
    model2d::Batch2d batch = make_batch(ptrs, flip);
    for (size_t b = 0; b < samples.size(); ++b) batch.instances[b].sampling_seed = sampling_seeds[b];
    batch.images = batch.images.to(dtype);
    batch.depth = batch.depth.to(dtype);
    return batch;
  };
  const std::vector<torch::Tensor> parameters = model->parameters();
  auto step = [&](model2d::Batch2d& batch, int64_t it) {
    torch::manual_seed(to.seed * 7919u + static_cast<uint64_t>(it));
    const double lr = to.lr_at(it);
    set_learning_rate(optimizer, lr);
    optimizer.zero_grad();
    std::map<std::string, double> values;
    const torch::Tensor loss = dp.loss_part(model->loss_terms(batch, to.bfloat16_autocast), values);
    P3D_CHECK_INPUT(std::isfinite(values.at("total")), "train-2d: loss is not finite at iteration ", it);
    loss.backward();
    dp.reduce_gradients(parameters);
    optimizer.step();
    values["lr"] = lr;
    return values;
  };
  auto checkpoint = [&](int64_t done) { save_checkpoint(model, optimizer, config_json, done, ckpt, dtype); };
  auto validate = [&](int64_t done) -> std::optional<nlohmann::json> {
    if (!val_set) return std::nullopt;
    nlohmann::json m = eval::evaluate_model_2d(*float32_copy(model), *val_set, to.validation_images, /*progress=*/false);
    nlohmann::json summary = m;  // the per-class and per-size tables stay in the file
    summary.erase("per_class");
    summary.erase("by_size");
    log_info("validation @" + std::to_string(done) + ": " + summary.dump());
    return m;
  };
  LoopOptions lo = loop_options("train-2d", to, out_dir, start, total_iterations, kLossKeys);
  lo.writes = dp.is_root();
  lo.agree_stop = [&dp](int signal) { return dp.agree_stop(signal); };
  const LoopResult r = run_training_loop<model2d::Batch2d>(lo, prepare_batch, step, checkpoint, validate);
  Train2dResult result;
  result.iterations_done = r.iterations_done;
  result.logged_totals = r.logged_totals;
  result.stopped_by_signal = r.stopped_by_signal;
  result.allreduce_bytes = dp.allreduce_bytes();
  result.allreduce_seconds = dp.allreduce_seconds();
  return result;
}

}  // namespace p3d::train
