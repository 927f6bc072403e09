// SPDX-License-Identifier: MIT
#pragma once

#include <nlohmann/json.hpp>
#include <torch/types.h>

#include <string>
#include <vector>

#include "core/config.h"
#include "data/dataset.h"
#include "model2d/model2d.h"
#include "model3d/model3d.h"
#include "sparse/sparse_tensor.h"
#include "train/distributed.h"
#include "train/loop.h"

/// Training of the 3D stage on a frozen 2D stage (`panoptic3d train --stage 3d`).
namespace p3d::train {

struct Train3dOptions : TrainSchedule {
  /// Coarse to fine: the iteration at which each level joins the training (level 0 at 0).
  std::vector<int64_t> level_start{0, 10000, 15000};

  /// Reads the `train3d` section (every key required); `train_joint` has no level_start (every
  /// level trains from its first iteration).
  static Train3dOptions from_config(const Config& config, const std::string& section = "train3d");
  /// Levels computed (and trained) at an iteration.
  int64_t active_levels(int64_t iteration) const;
};

/// Joint fine-tuning of both stages (`panoptic3d train --stage joint`, config section
/// `train_joint`): the 3D losses reach the 2D stage through the lifted features θ (the depth
/// decoder and the encoder below it; voxel positions and detections are discrete choices), and the
/// 2D depth terms keep the depth metric.
struct JointOptions {
  /// Base learning rate of the 2D parameters (the schedule's learning_rate is the 3D stage's;
  /// both follow the same steps).
  double model2d_learning_rate = 1e-5;
  /// The 2D submodules fine-tuned, as parameter-name prefixes ("depth", "encoder.layer4"); the
  /// other 2D parameters stay frozen. Each must name at least one parameter.
  std::vector<std::string> model2d_trainable;
  /// Multiplies the depth terms (model2d.loss_weights) added to the 3D losses.
  double depth_loss_weight = 1;

  /// Reads `train_joint.model2d_learning_rate`, `model2d_trainable`, `depth_loss_weight`.
  static JointOptions from_config(const Config& config);
};

/// One training batch of the 3D stage.
struct Batch3d {
  sparse::SparseTensor input;                ///< lifted volumes, batch index per item
  std::vector<torch::Tensor> frustum;        ///< per level [B, X_l, Y_l, Z_l]
  std::vector<model3d::Targets3d> targets;   ///< per item
  std::vector<std::string> names;
  /// Joint training: the loaded samples and their lifting seeds; the step runs the 2D stage on
  /// them (with its current weights) and fills the fields above.
  std::vector<data::Sample> samples;
  std::vector<uint64_t> lift_seeds;
  torch::Tensor depth, gt_depth;             ///< joint: [B, h, w] predicted (with grad) and GT
};

/// The items `slots` of the batch of an iteration (all of 0 .. batch_size - 1, or a data-parallel
/// rank's share): each item's sample and random choices from (seed, iteration, slot) alone
/// (train::batch_item_rng; a sample that cannot be loaded or lifted is replaced by the item's
/// next draw, 4 tries), loaded with kAll2d | kGeometry | kSegmentation3d | kWeighting and
/// shuffled target ids; the frozen 2D stage's prediction on its image; instance channels by
/// matching the predicted masks to the ground truth (lifting::training_channels); the lifted
/// volume (duplicates chosen from the same stream); the targets of the lifted objects
/// (model3d::make_targets).
Batch3d make_batch_3d(model2d::Model2d& model2d, const model3d::Model3dOptions& options, const Config& config,
                      const data::Dataset& dataset, const std::vector<int64_t>& slots, uint64_t seed,
                      int64_t iteration);

/// Loss columns of losses.csv for a config: total, then per level occupancy_<D>, semantic_<D>,
/// instance_<D> (with instances), and distance_<D> at the finest level; joint training adds
/// depth, depth_gradient, depth_normal.
std::vector<std::string> loss_keys_3d(const model3d::Model3dOptions& options, const Config& config,
                                      bool joint = false);

/// PRQ / RSQ / RRQ (all, things, stuff; percent) of the panoptic model on `max_images` views
/// spread over `dataset` (loaded with keep_all_instances3d), at the model grid's resolution
/// (ground truth by the block rule, eval/resolution.h).
nlohmann::json evaluate_model_3d(model2d::Model2d& model2d, model3d::Model3d& model3d, const Config& config,
                                 const data::Dataset& dataset, int64_t max_images, bool progress = false);

struct Train3dResult {
  int64_t iterations_done = 0;
  std::vector<double> logged_totals;
  int stopped_by_signal = 0;
  int64_t allreduce_bytes = 0;  ///< bytes this process sent in gradient all-reduces
  double allreduce_seconds = 0;  ///< and the seconds spent in them
};

/// Trains the 3D stage of `config` on `<data_root>/<train_list>` from the 2D model file
/// `model2d_path` (frozen, eval mode) and writes into `out_dir`: checkpoint.pt (both models, the
/// config, optimizer and iteration; a panoptic model file extended, loadable by
/// reconstruct::load_panoptic_model), losses.csv, validation.jsonl, config.json. `resume`
/// continues from out_dir/checkpoint.pt (refused when its model3d config differs); `iterations`
/// > 0 overrides the config's count. SIGINT/SIGTERM stop after the current iteration with a
/// checkpoint. Every random choice derives from (seed, iteration). `init_model` (a panoptic model
/// file or checkpoint of the same model3d config; excludes `resume`) starts from its two stages at
/// its trained_iterations with a new optimizer state: the batches are those of a straight run,
/// the Adam moments start again from zero. With `init_model`, a non-empty `model2d_path` replaces
/// the file's 2D stage (e.g. by a fine-tuned one; refused unless its theta_channels, depth_size
/// and detection.num_classes equal the file's), an empty one keeps it.
/// `distributed` with world_size > 1: one rank of a data-parallel job, as train_2d; rank 0 reads
/// the model files and the checkpoint and sends them to the others.
Train3dResult train_3d(const Config& config, const std::string& model2d_path, const std::string& data_root,
                       const std::string& out_dir, bool resume, int64_t iterations = 0,
                       const std::string& init_model = "", const DistributedOptions& distributed = {});

/// Joint fine-tuning (JointOptions) with the `train_joint` schedule (every level from the
/// start), from the panoptic model file `init_model` (both stages; its schedule starts at 0 with
/// a new optimizer state) or, with `resume`, from out_dir/checkpoint.pt. Everything else as
/// train_3d: logs, checkpoints (both stages: the fine-tuned 2D stage too; trained_iterations
/// counts the joint iterations), validation, resume by equality, signals, data parallelism.
Train3dResult train_joint(const Config& config, const std::string& init_model, const std::string& data_root,
                          const std::string& out_dir, bool resume, int64_t iterations = 0,
                          const DistributedOptions& distributed = {});

}  // namespace p3d::train
