// SPDX-License-Identifier: MIT
// What a trainer needs to train data-parallel on several processes (train/distributed.h): each
// rank computes some items of every global batch, the whole batch's loss is reassembled exactly
// from the ranks' loss terms (core/loss_terms.h), gradients are summed over the ranks, and the
// files only rank 0 has (checkpoints, the 2D model) reach the others as bytes. With one process
// every call is free and the trainers behave as without it.
#pragma once

#include <nlohmann/json.hpp>
#include <torch/nn/module.h>
#include <torch/serialize/archive.h>
#include <torch/types.h>

#include <map>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "core/loss_terms.h"
#include "train/distributed.h"

namespace p3d::train {

/// The random stream of item `slot` of the global batch of `iteration`: a batch is the same
/// whatever the number of processes that share it, and a resumed run replays it.
std::mt19937 batch_item_rng(uint64_t seed, int64_t iteration, int64_t slot);

/// The items of a global batch of `batch_size` that rank `options.rank` computes: rank, rank + N,
/// ... (InputError when the batch has fewer items than there are ranks).
std::vector<int64_t> batch_slots(int64_t batch_size, const DistributedOptions& options);

class DataParallel {
 public:
  explicit DataParallel(const DistributedOptions& options = {});
  ~DataParallel();

  int rank() const { return options_.rank; }
  int world_size() const { return options_.world_size; }
  /// Rank 0 writes the run folder (checkpoints, logs, validation).
  bool is_root() const { return options_.rank == 0; }

  /// This rank's items of a global batch (batch_slots).
  std::vector<int64_t> slots(int64_t batch_size) const { return batch_slots(batch_size, options_); }

  /// Root reads the file at `path`; every rank gets its bytes as an archive. A failure on root
  /// (missing, unreadable) is thrown on every rank, naming the file.
  torch::serialize::InputArchive open_archive_from_root(const std::string& path);
  /// InputError on every rank whose `config` differs from root's, naming the differing keys.
  void check_same_config(const nlohmann::json& config);
  /// Root's parameters and buffers on every rank.
  void broadcast_module(const torch::nn::Module& module);

  /// The loss this rank backpropagates: its part of the global batch's loss (LossTerms::
  /// part_of_total with the counts summed over the ranks), so that the summed gradients are the
  /// gradients of the whole batch's loss. `logged` receives every term's whole-batch mean and
  /// "total" (the same numbers on every rank).
  torch::Tensor loss_part(const LossTerms& local, std::map<std::string, double>& logged);
  /// Sums the gradients of `parameters` over the ranks in one bucketed all-reduce. A parameter
  /// without a gradient on every rank keeps none (so Adam skips it as it would in one process);
  /// one that has a gradient somewhere gets the sum, zeros standing in for the missing ones.
  void reduce_gradients(const std::vector<torch::Tensor>& parameters);
  /// The stop signal any rank received (0: none), so that every rank stops at the same iteration.
  int agree_stop(int local_signal);

  /// Bytes this process sent in gradient all-reduces so far, and the seconds it spent in them
  /// (waiting for slower ranks included).
  int64_t allreduce_bytes() const { return group_ ? group_->allreduce_bytes() : 0; }
  double allreduce_seconds() const { return allreduce_seconds_; }

 private:
  DistributedOptions options_;
  std::unique_ptr<ProcessGroup> group_;  // none with one process
  double allreduce_seconds_ = 0;
};

}  // namespace p3d::train
