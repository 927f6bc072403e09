// SPDX-License-Identifier: MIT
// Data-parallel training across processes and machines on PyTorch's own c10d with the Gloo
// backend (what DistributedDataParallel runs on): a TCPStore rendezvous at the master, then
// broadcasts and bucketed all-reduces of tensors. c10d and Gloo stay inside distributed.cpp.
#pragma once

#include <torch/types.h>

#include <chrono>
#include <memory>
#include <string>
#include <vector>

namespace p3d::train {

struct DistributedOptions {
  int world_size = 1;  ///< processes in the job; 1: no communication at all
  int rank = 0;        ///< this process, 0 .. world_size - 1; rank 0 hosts the store
  std::string master_addr = "127.0.0.1";
  int master_port = 29500;
  /// How long a collective waits for a peer before failing (a rank that died).
  std::chrono::milliseconds timeout{std::chrono::seconds(300)};
  /// Gradients are all-reduced in buckets of about this many bytes (one message each).
  int64_t bucket_bytes = int64_t{25} << 20;

  /// WORLD_SIZE, RANK, MASTER_ADDR, MASTER_PORT as torchrun sets them (unset: one process).
  /// Throws InputError naming the variable when one is malformed or out of range.
  static DistributedOptions from_environment();
  /// Sets master_addr and master_port from "HOST:PORT" (InputError when it is not that).
  void set_master(const std::string& host_port);
  /// InputError unless 0 <= rank < world_size and the port is in 1..65535.
  void check() const;
};

/// One process's membership of the job. Collectives are blocking and must be called by every
/// rank in the same order; a peer that stops makes them throw (InputError naming this rank and
/// the collective) within options.timeout instead of hanging.
class ProcessGroup {
 public:
  explicit ProcessGroup(const DistributedOptions& options);
  ~ProcessGroup();
  ProcessGroup(const ProcessGroup&) = delete;
  ProcessGroup& operator=(const ProcessGroup&) = delete;

  int rank() const { return options_.rank; }
  int world_size() const { return options_.world_size; }
  const DistributedOptions& options() const { return options_; }

  /// Every rank's tensors become root's (in place; same shapes and dtypes on every rank).
  void broadcast(const std::vector<torch::Tensor>& tensors, int root = 0);
  /// Every rank's tensors become the mean over the ranks (in place), sent in buckets of
  /// options.bucket_bytes of one dtype (flattened, reduced, copied back). Undefined tensors
  /// (parameters without a gradient) are skipped on every rank alike.
  void allreduce_mean(const std::vector<torch::Tensor>& tensors);
  /// The same with the sum over the ranks.
  void allreduce_sum(const std::vector<torch::Tensor>& tensors);
  /// The sums over the ranks of some numbers (loss normalisers, logged losses), in one message.
  std::vector<double> allreduce_sum(std::vector<double> values);
  double allreduce_sum(double value) { return allreduce_sum(std::vector<double>{value}).at(0); }
  /// The largest of every rank's value (e.g. a stop signal one rank received).
  int64_t allreduce_max(int64_t value);
  /// Every rank's `bytes` become root's (any length; e.g. a checkpoint file only root can read).
  void broadcast_bytes(std::string& bytes, int root = 0);
  void barrier();

  /// Bytes this process has sent in all-reduces so far (the cost per iteration in benchmarks).
  int64_t allreduce_bytes() const { return allreduce_bytes_; }

 private:
  struct Impl;
  DistributedOptions options_;
  std::unique_ptr<Impl> impl_;
  int64_t allreduce_bytes_ = 0;
};

}  // namespace p3d::train
