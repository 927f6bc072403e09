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

Train3dOptions Train3dOptions::from_config(const Config& c, const std::string& section) {
  Train3dOptions o;
  o.read(c, section);
  const auto levels = static_cast<size_t>(c.get_int("model3d.levels"));
  if (section != "train3d") {
    o.level_start.assign(levels, 0);
    return o;
  }
  o.level_start = c.get_int_list("train3d.level_start", levels);
  P3D_CHECK_INPUT(o.level_start[0] == 0 && std::is_sorted(o.level_start.begin(), o.level_start.end()), c.source(),
                  ": train3d.level_start must start at 0 and not decrease");
  return o;
}

JointOptions JointOptions::from_config(const Config& c) {
  JointOptions o;
  o.model2d_learning_rate = c.get_double("train_joint.model2d_learning_rate");
  const char* key = "train_joint.model2d_trainable";
  P3D_CHECK_INPUT(c.has(key), c.source(), ": missing '", key, "'");
  const nlohmann::json& names = c.json()["train_joint"]["model2d_trainable"];
  P3D_CHECK_INPUT(names.is_array(), c.source(), ": '", key, "' must be a list of names, got ", names.dump());
  for (const auto& n : names) {
    P3D_CHECK_INPUT(n.is_string() && !n.get<std::string>().empty(), c.source(), ": '", key,
                    "' must hold parameter-name prefixes, got ", n.dump());
    o.model2d_trainable.push_back(n.get<std::string>());
  }
  o.depth_loss_weight = c.get_double("train_joint.depth_loss_weight");
  P3D_CHECK_INPUT(o.model2d_learning_rate >= 0 && o.depth_loss_weight >= 0, c.source(),
                  ": train_joint.model2d_learning_rate and depth_loss_weight must be >= 0");
  return o;
}

namespace {

// One sample's part of a batch: the 2D stage's prediction (its depth and θ with their graph when
// `keep_graph`), instance channels by matching its masks to the ground truth, the lifted volume
// (duplicates chosen by `lift_seed`) and the targets of the lifted objects.
struct LiftedSample {
  lifting::LiftedVolume volume;
  std::vector<torch::Tensor> pyramid;
  model3d::Targets3d targets;
  torch::Tensor depth;  // [h, w]
};

LiftedSample lift_sample(model2d::Model2d& model2d, const model3d::Model3dOptions& o, const Config& config,
                         const data::Sample& s, uint64_t lift_seed, bool keep_graph) {
  const model2d::Prediction2d p = model2d->predict(s.color.unsqueeze(0), keep_graph).at(0);
  std::vector<int32_t> gt_ids;
  for (const auto& inst : s.instances2d) gt_ids.push_back(inst.id);
  const auto channels = lifting::training_channels(p.masks, s.instance_masks2d, gt_ids, o.instance_match_iou);
  std::vector<int32_t> lifted_ids;
  for (int64_t c : channels)
    if (c > 0) lifted_ids.push_back(static_cast<int32_t>(c));
  const torch::Tensor frustum = model3d::model_frustum_mask(s.frustum_mask, o);
  const auto grid = reconstruct::model_grid(config, s.depth_intrinsics);
  LiftedSample r;
  r.volume = reconstruct::lift_prediction(p, channels, o, grid, frustum, lift_seed);
  r.pyramid = model3d::frustum_pyramid(frustum, o);
  r.targets = model3d::make_targets(s, o, lifted_ids);
  r.depth = p.depth;
  return r;
}

// Draws the sample of one batch item from its stream `rng`: up to 4 draws, each a sample index,
// the sample's own random choices and a lifting seed; a sample that cannot be loaded, or that
// `take(sample, lift_seed)` refuses, is replaced by the next draw.
template <class Take>
void draw_item(const data::Dataset& dataset, std::uniform_int_distribution<size_t>& pick, std::mt19937& rng,
               const Take& take) {
  for (int tries = 0; tries < 4; ++tries) {
    std::optional<data::Sample> s = dataset.try_load(pick(rng), &rng);
    if (!s) continue;
    const uint64_t lift_seed = rng();
    if (take(*s, lift_seed)) return;
  }
}

}  // namespace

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
    draw_item(dataset, pick, rng, [&](const data::Sample& s, uint64_t lift_seed) {
      LiftedSample item;
      {
        torch::NoGradGuard no_grad;
        item = lift_sample(model2d, o, config, s, lift_seed, false);
      }
      if (item.volume.coords.size(0) == 0) return false;  // no depth inside the frustum: nothing to learn from
      lifted.push_back(std::move(item.volume));
      pyramids.push_back(std::move(item.pyramid));
      batch.targets.push_back(std::move(item.targets));
      batch.names.push_back(s.name);
      return true;
    });
  }
  P3D_CHECK_INPUT(!lifted.empty(), dataset.root(), ": no training sample could be loaded and lifted");
  batch.input = lifting::to_sparse(lifted);
  batch.frustum = model3d::stack_pyramids(pyramids);
  return batch;
}

std::vector<std::string> loss_keys_3d(const model3d::Model3dOptions& o, const Config& config, bool joint) {
  const int64_t dim = config.get_int_list("grid.dims", 3)[0] / o.grid_factor;
  std::vector<std::string> keys{"total"};
  for (int64_t l = 0; l < o.levels; ++l) {
    const std::string d = std::to_string(dim / o.stride(l));
    keys.push_back("occupancy_" + d);
    keys.push_back("semantic_" + d);
    if (o.use_instances) keys.push_back("instance_" + d);
    if (l == o.levels - 1) keys.push_back("distance_" + d);
  }
  if (joint)
    for (const char* k : {"depth", "depth_gradient", "depth_normal"}) keys.push_back(k);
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

// Joint training's batch as the loader thread makes it: the samples of the iteration's items and
// their lifting seeds, drawn as make_batch_3d draws them (a sample that cannot be loaded is
// replaced by the item's next draw). The 2D stage is not run here: its weights change every step.
Batch3d load_joint_batch(const data::Dataset& dataset, const std::vector<int64_t>& slots, uint64_t seed,
                         int64_t iteration) {
  std::uniform_int_distribution<size_t> pick(0, dataset.size() - 1);
  Batch3d batch;
  for (const int64_t slot : slots) {
    std::mt19937 rng = batch_item_rng(seed, iteration, slot);
    draw_item(dataset, pick, rng, [&](data::Sample& s, uint64_t lift_seed) {
      batch.lift_seeds.push_back(lift_seed);
      batch.names.push_back(s.name);
      batch.samples.push_back(std::move(s));
      return true;
    });
  }
  P3D_CHECK_INPUT(!batch.samples.empty(), dataset.root(), ": no training sample could be loaded");
  return batch;
}

// The step's part of a joint batch: the 2D stage with its graph on every sample, lifted. A sample
// whose depth misses the frustum lifts nothing and still counts (the 3D stage sees an empty input).
void lift_joint_batch(Batch3d& batch, model2d::Model2d& model2d, const model3d::Model3dOptions& o,
                      const Config& config) {
  std::vector<lifting::LiftedVolume> lifted;
  std::vector<std::vector<torch::Tensor>> pyramids;
  std::vector<torch::Tensor> depth, gt_depth;
  for (size_t i = 0; i < batch.samples.size(); ++i) {
    LiftedSample item = lift_sample(model2d, o, config, batch.samples[i], batch.lift_seeds[i], true);
    lifted.push_back(std::move(item.volume));
    pyramids.push_back(std::move(item.pyramid));
    batch.targets.push_back(std::move(item.targets));
    depth.push_back(item.depth);
    gt_depth.push_back(batch.samples[i].depth);
  }
  batch.input = lifting::to_sparse(lifted);
  batch.frustum = model3d::stack_pyramids(pyramids);
  batch.depth = torch::stack(depth);
  batch.gt_depth = torch::stack(gt_depth);
}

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

namespace {

// train_3d, and train_joint when `joint` is given.
Train3dResult train_panoptic(const Config& run_config, const std::string& model2d_path, const std::string& data_root,
                             const std::string& out_dir, bool resume, int64_t iterations,
                             const std::string& init_model, const DistributedOptions& distributed,
                             const std::optional<JointOptions>& joint) {
  const std::string name = joint ? "train-joint" : "train-3d";
  const Train3dOptions to = Train3dOptions::from_config(run_config, joint ? "train_joint" : "train3d");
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
  // for other data) and the inference settings (reconstruct::inference_setting_keys: e.g. a
  // shipped model's lift_score_threshold chosen on the validation list) are not part of the
  // network: --init takes the run's; --resume replays the run exactly and needs them unchanged too.
  const auto network_keys = [](nlohmann::json m, bool losses_too) {
    if (losses_too) return m;
    m.erase("loss_weights");
    m.erase("semantic_class_weights");
    const std::string prefix = "model3d.";
    for (const std::string& k : reconstruct::inference_setting_keys())
      if (k.rfind(prefix, 0) == 0) m.erase(k.substr(prefix.size()));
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
  P3D_CHECK_INPUT(!(resume && !init_model.empty()), name, ": --resume and --init exclude each other");
  P3D_CHECK_INPUT(!joint || resume || !init_model.empty(), name,
                  ": joint training starts from a panoptic model (--init FILE) or resumes its run (--resume)");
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
    model.model3d->options.set_inference_settings(run_options);
    if (!model2d_path.empty()) {
      // Another 2D stage under the file's 3D stage (e.g. a fine-tuned one): what the 3D stage
      // lifts must keep its form, the rest of the 2D config (input size, anchors) may differ.
      nlohmann::json file2d;
      torch::serialize::InputArchive archive2d = dp.open_archive_from_root(model2d_path);
      model2d::Model2d replacement = model2d::read_model2d(archive2d, model2d_path, &file2d);
      std::string keys;
      const nlohmann::json &have = model.config["model2d"], &want = file2d["model2d"];
      for (const std::string key : {"theta_channels", "depth_size", "detection.num_classes"}) {
        std::string pointer = "/" + key;
        std::replace(pointer.begin(), pointer.end(), '.', '/');
        const nlohmann::json::json_pointer p(pointer);
        if (!have.contains(p) || !want.contains(p) || have[p] != want[p]) keys += (keys.empty() ? "" : ", ") + key;
      }
      P3D_CHECK_INPUT(keys.empty(), model2d_path, ": its 2D stage does not fit the 3D stage of ", init_model,
                      " (model2d differs in: ", keys, ")");
      model.model2d = std::move(replacement);
      model.config["model2d"] = file2d["model2d"];
    }
    const std::string stages = model2d_path.empty() ? "both stages" : "the 3D stage, the 2D stage from " + model2d_path;
    if (joint) {
      log_info("initialized from " + init_model + " (" + std::to_string(model.trained_iterations) +
               " iterations): " + stages + ", fine-tuned jointly from iteration 0 of train_joint");
    } else {
      start = model.trained_iterations;
      log_info("initialized from " + init_model + ": " + stages + ", the schedule continues at iteration " +
               std::to_string(start) + " with a new optimizer state");
    }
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
  data::DatasetOptions dopts = data::DatasetOptions::from_config(config);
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
  // Joint: the 2D parameters named by train_joint.model2d_trainable, in a group of their own.
  std::vector<torch::Tensor> parameters2d;
  if (joint) {
    const auto named = model.model2d->named_parameters();
    for (const std::string& prefix : joint->model2d_trainable) {
      bool found = false;
      for (const auto& p : named)
        found = found || p.key() == prefix || p.key().rfind(prefix + ".", 0) == 0;
      P3D_CHECK_INPUT(found, run_config.source(), ": train_joint.model2d_trainable: '", prefix,
                      "' names no parameter of the 2D stage (its submodules: encoder, depth, detection)");
    }
    for (const auto& p : named)
      for (const std::string& prefix : joint->model2d_trainable)
        if (p.key() == prefix || p.key().rfind(prefix + ".", 0) == 0) {
          parameters2d.push_back(p.value());
          break;
        }
  }
  std::vector<torch::optim::OptimizerParamGroup> groups{torch::optim::OptimizerParamGroup(model.model3d->parameters())};
  if (!parameters2d.empty())
    groups.emplace_back(parameters2d, std::make_unique<torch::optim::AdamOptions>(
                                          torch::optim::AdamOptions(joint->model2d_learning_rate).weight_decay(to.weight_decay)));
  torch::optim::Adam optimizer(std::move(groups),
                               torch::optim::AdamOptions(to.learning_rate).weight_decay(to.weight_decay));
  const std::vector<std::string> keys = loss_keys_3d(o, config, joint.has_value());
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

  // The paper trains the 3D stage on a fixed 2D stage; joint training fine-tunes the named 2D
  // parameters, with the 2D stage's norms still frozen (eval mode).
  model.model2d->eval();
  for (auto& p : model.model2d->parameters()) p.set_requires_grad(false);
  for (auto& p : parameters2d) p.set_requires_grad(true);
  model.model3d->train();

  auto prepare = [&](int64_t it) {
    if (joint) return load_joint_batch(train_set, slots, to.seed, it);  // the 2D stage runs in the step
    Batch3d batch = make_batch_3d(model.model2d, o, config, train_set, slots, to.seed, it);
    if (dtype != torch::kFloat) batch.input = batch.input.with_features(batch.input.features().to(dtype));
    return batch;
  };
  std::vector<torch::Tensor> parameters = model.model3d->parameters();
  parameters.insert(parameters.end(), parameters2d.begin(), parameters2d.end());
  auto step = [&](Batch3d& batch, int64_t it) {
    torch::manual_seed(to.seed * 7919u + static_cast<uint64_t>(it));
    const double lr = to.lr_at(it);
    set_learning_rate(optimizer, lr);
    if (optimizer.param_groups().size() > 1)
      static_cast<torch::optim::AdamOptions&>(optimizer.param_groups()[1].options())
          .lr(lr * joint->model2d_learning_rate / to.learning_rate);
    optimizer.zero_grad();
    if (joint) {
      lift_joint_batch(batch, model.model2d, o, config);
      if (dtype != torch::kFloat) batch.input = batch.input.with_features(batch.input.features().to(dtype));
    }
    const model3d::Output3d out = model.model3d->forward(batch.input, batch.frustum, to.active_levels(it));
    LossTerms terms = model.model3d->loss_terms(out, batch.targets);
    if (joint)
      for (auto& [k, t] : model.model2d->depth_loss_terms(batch.depth, batch.gt_depth).terms)
        terms.add(k, t.mean.to(dtype), t.count, t.weight * joint->depth_loss_weight);
    std::map<std::string, double> values;
    const torch::Tensor loss = dp.loss_part(terms, values);
    P3D_CHECK_INPUT(std::isfinite(values.at("total")), name, ": loss is not finite at iteration ", it, " (",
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
  LoopOptions lo = loop_options(name, to, out_dir, start, total_iterations, keys);
  lo.writes = dp.is_root();
  lo.agree_stop = [&dp](int signal) { return dp.agree_stop(signal); };
  const LoopResult r = run_training_loop<Batch3d>(lo, prepare, step, checkpoint, validate);
  return {r.iterations_done, r.logged_totals, r.stopped_by_signal, dp.allreduce_bytes(), dp.allreduce_seconds()};
}

}  // namespace

Train3dResult train_3d(const Config& config, const std::string& model2d_path, const std::string& data_root,
                       const std::string& out_dir, bool resume, int64_t iterations, const std::string& init_model,
                       const DistributedOptions& distributed) {
  return train_panoptic(config, model2d_path, data_root, out_dir, resume, iterations, init_model, distributed,
                        std::nullopt);
}

Train3dResult train_joint(const Config& config, const std::string& init_model, const std::string& data_root,
                          const std::string& out_dir, bool resume, int64_t iterations,
                          const DistributedOptions& distributed) {
  return train_panoptic(config, "", data_root, out_dir, resume, iterations, init_model, distributed,
                        JointOptions::from_config(config));
}

}  // namespace p3d::train
