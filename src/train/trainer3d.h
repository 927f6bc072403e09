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

  /// Reads the `train3d` section (every key required).
  static Train3dOptions from_config(const Config& config);
  /// Levels computed (and trained) at an iteration.
  int64_t active_levels(int64_t iteration) const;
};

/// One training batch of the 3D stage.
struct Batch3d {
  sparse::SparseTensor input;                ///< lifted volumes, batch index per item
  std::vector<torch::Tensor> frustum;        ///< per level [B, X_l, Y_l, Z_l]
  std::vector<model3d::Targets3d> targets;   ///< per item
  std::vector<std::string> names;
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
/// instance_<D> (with instances), and distance_<D> at the finest level.
std::vector<std::string> loss_keys_3d(const model3d::Model3dOptions& options, const Config& config);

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
/// file or checkpoint of the same model3d config; excludes `resume`, replaces `model2d_path`)
/// starts from its two stages at its trained_iterations with a new optimizer state: the batches
/// are those of a straight run, the Adam moments start again from zero.
/// `distributed` with world_size > 1: one rank of a data-parallel job, as train_2d; rank 0 reads
/// the model files and the checkpoint and sends them to the others.
Train3dResult train_3d(const Config& config, const std::string& model2d_path, const std::string& data_root,
                       const std::string& out_dir, bool resume, int64_t iterations = 0,
                       const std::string& init_model = "", const DistributedOptions& distributed = {});

}  // namespace p3d::train
