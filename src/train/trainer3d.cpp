// SPDX-License-Identifier: MIT
#include "train/trainer3d.h"

#include <torch/optim/adam.h>
#include <torch/serialize/archive.h>

#include <algorithm>
#include <filesystem>
#include <optional>
#include <random>

#include "core/atomic_file.h"
#include "core/error.h"
#include "core/log.h"
#include "core/module_state.h"
#include "eval/metrics_2d.h"
#include "eval/panoptic_quality.h"
#include "eval/resolution.h"
#include "lifting/lifting.h"
#include "model3d/targets.h"
#include "reconstruct/evaluate_dataset.h"
#include "reconstruct/model_file.h"
#include "reconstruct/reconstruct.h"
#include "train/checkpoint.h"
#include "train/data_parallel.h"
#include "train/loop.h"

namespace p3d::train {

namespace fs = std::filesystem;

Train3dOptions Train3dOptions::from_config(const Config& c) {
  Train3dOptions o;
  o.read(c, "train3d");
  o.level_start = c.get_int_list("train3d.level_start", static_cast<size_t>(c.get_int("model3d.levels")));
  P3D_CHECK_INPUT(o.level_start[0] == 0 && std::is_sorted(o.level_start.begin(), o.level_start.end()), c.source(),
                  ": train3d.level_start must start at 0 and not decrease");
  return o;
}

int64_t Train3dOptions::active_levels(int64_t iteration) const {
  int64_t n = 0;
  for (int64_t s : level_start)
    if (iteration >= s) ++n;
  return n;
}

Batch3d make_batch_3d(model2d::Model2d& model2d, const model3d::Model3dOptions& o, const Config& config,
                      const data::Dataset& dataset, const std::vector<int64_t>& slots, uint64_t seed,
                      int64_t iteration) {
  std::uniform_int_distribution<size_t> pick(0, dataset.size() - 1);
  std::vector<lifting::LiftedVolume> lifted;
  std::vector<std::vector<torch::Tensor>> pyramids;
  Batch3d batch;
  for (const int64_t slot : slots) {
    // Each item from (seed, iteration, item) alone: the batch does not depend on how many ranks
    // share it, and a resumed run replays it.
    std::mt19937 rng = batch_item_rng(seed, iteration, slot);
    for (int tries = 0; tries < 4; ++tries) {
      std::optional<data::Sample> s = dataset.try_load(pick(rng), &rng);
      if (!s) continue;
      model2d::Prediction2d p;
      {
        torch::NoGradGuard no_grad;
        p = model2d->predict(s->color.unsqueeze(0)).at(0);
      }
      std::vector<int32_t> gt_ids;
      for (const auto& inst : s->instances2d) gt_ids.push_back(inst.id);
      const auto channels = lifting::training_channels(p.masks, s->instance_masks2d, gt_ids, o.instance_match_iou);
      std::vector<int32_t> lifted_ids;
      for (int64_t c : channels)
        if (c > 0) lifted_ids.push_back(static_cast<int32_t>(c));
      const torch::Tensor frustum = model3d::model_frustum_mask(s->frustum_mask, o);
      const auto grid = reconstruct::model_grid(config, s->depth_intrinsics);
      lifting::LiftedVolume v = reconstruct::lift_prediction(p, channels, o, grid, frustum, rng());
      if (v.coords.size(0) == 0) continue;  // no depth inside the frustum: nothing to learn from
      lifted.push_back(std::move(v));
      pyramids.push_back(model3d::frustum_pyramid(frustum, o));
      batch.targets.push_back(model3d::make_targets(*s, o, lifted_ids));
      batch.names.push_back(s->name);
      break;
    }
  }
  P3D_CHECK_INPUT(!lifted.empty(), dataset.root(), ": no training sample could be loaded and lifted");
  batch.input = lifting::to_sparse(lifted);
  batch.frustum = model3d::stack_pyramids(pyramids);
  return batch;
}

std::vector<std::string> loss_keys_3d(const model3d::Model3dOptions& o, const Config& config) {
  const int64_t dim = config.get_int_list("grid.dims", 3)[0] / o.grid_factor;
  std::vector<std::string> keys{"total"};
  for (int64_t l = 0; l < o.levels; ++l) {
    const std::string d = std::to_string(dim / o.stride(l));
    keys.push_back("occupancy_" + d);
    keys.push_back("semantic_" + d);
    if (o.use_instances) keys.push_back("instance_" + d);
    if (l == o.levels - 1) keys.push_back("distance_" + d);
  }
  return keys;
}

nlohmann::json evaluate_model_3d(model2d::Model2d& model2d, model3d::Model3d& model3d, const Config& config,
                                 const data::Dataset& dataset, int64_t max_images, bool progress) {
  const bool was_training = model3d->is_training();
  reconstruct::Reconstructor rec(model2d, model3d, config);
  const eval::PanopticAccumulator acc = reconstruct::evaluate_on_dataset(
      rec, dataset, eval::evenly_spaced(dataset.size(), max_images), {}, progress ? "evaluate-3d" : "");
  if (was_training) model3d->train();
  nlohmann::json m = reconstruct::summary_json(acc);
  m["voxel_size"] = config.get_double("grid.voxel_size") * static_cast<double>(model3d->options.grid_factor);
  return m;
}

namespace {

// Weights in the training dtype: a float64 run resumes exactly.
void save_checkpoint(reconstruct::PanopticModel model, torch::optim::Adam& optimizer, int64_t iteration,
                     const std::string& path, torch::Dtype dtype) {
  model.trained_iterations = iteration;
  torch::serialize::OutputArchive archive;
  reconstruct::write_panoptic_model(model, archive, dtype);
  write_training_state(archive, optimizer, iteration);
  write_file_atomic(path, [&](std::ostream& out) { archive.save_to(out); });
}

}  // namespace

Train3dResult train_3d(const Config& run_config, const std::string& model2d_path, const std::string& data_root,
                       const std::string& out_dir, bool resume, int64_t iterations, const std::string& init_model,
                       const DistributedOptions& distributed) {
  const Train3dOptions to = Train3dOptions::from_config(run_config);
  const int64_t total_iterations = iterations > 0 ? iterations : to.iterations;
  const std::vector<int64_t> slots = batch_slots(to.batch_size, distributed);  // before waiting for the others
  DataParallel dp(distributed);
  dp.check_same_config(run_config.json());
  if (dp.is_root()) make_directories(out_dir);
  const std::string ckpt = (fs::path(out_dir) / "checkpoint.pt").string();
  const std::string csv = (fs::path(out_dir) / "losses.csv").string();

  // The 2D stage comes from its file with the config it was trained with; the run's config takes
  // that model2d section, so the checkpoint describes both stages exactly. Every file is read by
  // rank 0 and reaches the other ranks as bytes.
  reconstruct::PanopticModel model;
  int64_t start = 0;
  std::optional<torch::serialize::InputArchive> resumed;
  // The loss settings (loss_weights, semantic_class_weights, e.g. recomputed by `class-weights`
  // for other data) are not part of the network: --init takes the run's; --resume replays the
  // run exactly and needs them unchanged too.
  const auto network_keys = [](nlohmann::json m, bool losses_too) {
    if (!losses_too) {
      m.erase("loss_weights");
      m.erase("semantic_class_weights");
    }
    return m;
  };
  auto check_same_model3d = [&](const std::string& path, const std::string& hint, bool losses_too) {
    const nlohmann::json have = network_keys(model.config["model3d"], losses_too);
    const nlohmann::json want = network_keys(run_config.json()["model3d"], losses_too);
    if (have == want) return;
    std::string keys;
    for (const auto& [k, v] : want.items())
      if (!have.contains(k) || have[k] != v) keys += (keys.empty() ? "" : ", ") + k;
    throw InputError(path + ": trained with another model3d config (differs in: " + keys + "); " + hint);
  };
  P3D_CHECK_INPUT(!(resume && !init_model.empty()), "train-3d: --resume and --init exclude each other");
  if (resume) {
    P3D_CHECK_INPUT(!dp.is_root() || fs::exists(ckpt), ckpt, ": --resume given but there is no checkpoint");
    resumed.emplace(dp.open_archive_from_root(ckpt));
    model = reconstruct::read_panoptic_model(*resumed, ckpt);
    check_same_model3d(ckpt, "resume with the run's " + (fs::path(out_dir) / "config.json").string(), true);
  } else if (!init_model.empty()) {
    // Both stages and the iteration count from a model file; the optimizer starts afresh.
    torch::serialize::InputArchive archive = dp.open_archive_from_root(init_model);
    model = reconstruct::read_panoptic_model(archive, init_model);
    check_same_model3d(init_model, "start it with the config it was trained with", false);
    nlohmann::json config2d = model.config["model2d"];
    model.config = run_config.json();
    model.config["model2d"] = std::move(config2d);
    const model3d::Model3dOptions run_options =
        model3d::Model3dOptions::from_config(Config::from_json(model.config, run_config.source()));
    model.model3d->options.weights = run_options.weights;
    model.model3d->options.semantic_class_weights = run_options.semantic_class_weights;
    start = model.trained_iterations;
    log_info("initialized from " + init_model + ": both stages, the schedule continues at iteration " +
             std::to_string(start) + " with a new optimizer state");
  } else {
    nlohmann::json config2d;
    torch::serialize::InputArchive archive = dp.open_archive_from_root(model2d_path);
    model.model2d = model2d::read_model2d(archive, model2d_path, &config2d);
    model.config = run_config.json();
    model.config["model2d"] = config2d["model2d"];
    torch::manual_seed(to.seed);
    model.model3d = model3d::Model3d(model3d::Model3dOptions::from_config(Config::from_json(model.config, run_config.source())));
  }
  const Config config = Config::from_json(model.config, run_config.source());
  // The data are checked before anything of the run folder is rewritten: a refused start leaves
  // an earlier run's losses.csv and config.json as they were.
  data::DatasetOptions dopts = data::DatasetOptions::from_config(config, data::DatasetKind::kFront3d);
  dopts.fields = data::kAll2d | data::kGeometry | data::kSegmentation3d | data::kWeighting;
  dopts.shuffle_instance_ids = true;
  const data::Dataset train_set(data_root, to.train_list, dopts);
  P3D_CHECK_INPUT(train_set.size() > 0, data_root, "/", to.train_list, ": no samples");
  std::optional<data::Dataset> val_set;
  if (dp.is_root() && fs::exists(fs::path(data_root) / to.val_list)) {
    val_set.emplace(data_root, to.val_list, reconstruct::evaluation_dataset_options(dopts));
  }
  // float64 (train3d.float64): the 3D stage and its inputs; the frozen 2D stage stays float32.
  const torch::Dtype dtype = to.float64 ? torch::kDouble : torch::kFloat;
  model.model3d->to(dtype);
  if (resumed && dtype != torch::kFloat) {
    // read_panoptic_model filled float32 modules: the run's float64 weights again, unrounded.
    torch::serialize::InputArchive stored3d;
    resumed->read("model3d", stored3d);
    read_module_state(*model.model3d, stored3d, ckpt);
  }
  const model3d::Model3dOptions& o = model.model3d->options;
  torch::optim::Adam optimizer(model.model3d->parameters(),
                               torch::optim::AdamOptions(to.learning_rate).weight_decay(to.weight_decay));
  const std::vector<std::string> keys = loss_keys_3d(o, config);
  if (resumed) {
    start = read_training_state(*resumed, optimizer, ckpt);
    if (dp.is_root()) truncate_csv(csv, start);
    log_info("resumed from " + ckpt + " at iteration " + std::to_string(start));
  } else if (dp.is_root()) {
    write_csv_header(csv, keys);
  }
  if (dp.is_root()) write_file_atomic((fs::path(out_dir) / "config.json").string(), model.config.dump(2) + "\n");
  dp.broadcast_module(*model.model2d);  // every rank starts from rank 0's weights
  dp.broadcast_module(*model.model3d);

  model.model2d->eval();  // frozen: the paper trains the 3D stage on a fixed 2D stage
  for (auto& p : model.model2d->parameters()) p.set_requires_grad(false);
  model.model3d->train();

  auto prepare = [&](int64_t it) {
    Batch3d batch = make_batch_3d(model.model2d, o, config, train_set, slots, to.seed, it);
    if (dtype != torch::kFloat) batch.input = batch.input.with_features(batch.input.features().to(dtype));
    return batch;
  };
  const std::vector<torch::Tensor> parameters = model.model3d->parameters();
  auto step = [&](Batch3d& batch, int64_t it) {
    torch::manual_seed(to.seed * 7919u + static_cast<uint64_t>(it));
    const double lr = to.lr_at(it);
    set_learning_rate(optimizer, lr);
    optimizer.zero_grad();
    const model3d::Output3d out = model.model3d->forward(batch.input, batch.frustum, to.active_levels(it));
    std::map<std::string, double> values;
    const torch::Tensor loss = dp.loss_part(model.model3d->loss_terms(out, batch.targets), values);
    P3D_CHECK_INPUT(std::isfinite(values.at("total")), "train-3d: loss is not finite at iteration ", it, " (",
                    batch.names.empty() ? "" : batch.names[0], ")");
    if (loss.requires_grad()) loss.backward();
    dp.reduce_gradients(parameters);
    optimizer.step();
    values["lr"] = lr;
    return values;
  };
  auto checkpoint = [&](int64_t done) { save_checkpoint(model, optimizer, done, ckpt, dtype); };
  auto validate = [&](int64_t done) -> std::optional<nlohmann::json> {
    if (!val_set || val_set->size() == 0 || to.validation_images == 0) return std::nullopt;
    model3d::Model3d evaluated = float32_copy(model.model3d);  // inference runs in float32
    nlohmann::json m = evaluate_model_3d(model.model2d, evaluated, config, *val_set, to.validation_images);
    m["active_levels"] = to.active_levels(done - 1);
    log_info("validation @" + std::to_string(done) + ": " + m.dump());
    return m;
  };
  LoopOptions lo = loop_options("train-3d", to, out_dir, start, total_iterations, keys);
  lo.writes = dp.is_root();
  lo.agree_stop = [&dp](int signal) { return dp.agree_stop(signal); };
  const LoopResult r = run_training_loop<Batch3d>(lo, prepare, step, checkpoint, validate);
  return {r.iterations_done, r.logged_totals, r.stopped_by_signal, dp.allreduce_bytes(), dp.allreduce_seconds()};
}

}  // namespace p3d::train
