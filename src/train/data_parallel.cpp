// SPDX-License-Identifier: MIT
#include "train/data_parallel.h"

#include <chrono>
#include <cmath>

#include "core/atomic_file.h"
#include "core/error.h"
#include "core/module_state.h"

namespace p3d::train {

std::mt19937 batch_item_rng(uint64_t seed, int64_t iteration, int64_t slot) {
  const auto it = static_cast<uint64_t>(iteration);
  std::seed_seq seq{static_cast<uint32_t>(seed), static_cast<uint32_t>(seed >> 32), static_cast<uint32_t>(it),
                    static_cast<uint32_t>(it >> 32), static_cast<uint32_t>(slot)};
  return std::mt19937(seq);
}

DataParallel::DataParallel(const DistributedOptions& options) : options_(options) {
  if (options.world_size > 1) group_ = std::make_unique<ProcessGroup>(options);
}

DataParallel::~DataParallel() = default;

std::vector<int64_t> batch_slots(int64_t batch_size, const DistributedOptions& options) {
  P3D_CHECK_INPUT(batch_size >= options.world_size, "distributed: a batch of ", batch_size, " cannot be shared by ",
                  options.world_size, " ranks (batch_size must be at least the world size)");
  std::vector<int64_t> out;
  for (int64_t b = options.rank; b < batch_size; b += options.world_size) out.push_back(b);
  return out;
}

torch::serialize::InputArchive DataParallel::open_archive_from_root(const std::string& path) {
  if (!group_) return open_archive(path);
  // One status byte ('+' ok, '-' failed) before the file or the failure's message.
  std::string bytes;
  std::string failure;
  if (is_root()) {
    try {
      const std::vector<uint8_t> file = read_file_bytes(path);
      bytes.reserve(file.size() + 1);
      bytes = "+";
      bytes.append(file.begin(), file.end());
    } catch (const std::exception& e) {
      failure = e.what();
      bytes = "-" + failure;
    }
  }
  group_->broadcast_bytes(bytes);
  if (!failure.empty()) throw InputError(failure);
  P3D_CHECK_INPUT(!bytes.empty(), "distributed: rank ", rank(), ": received nothing for ", path);
  if (bytes[0] == '-') throw InputError("distributed: rank 0 could not read it: " + bytes.substr(1));
  bytes.erase(0, 1);
  return open_archive_bytes(bytes, path + " (from rank 0)");
}

void DataParallel::check_same_config(const nlohmann::json& config) {
  if (!group_) return;
  std::string root_text = is_root() ? config.dump() : std::string();
  group_->broadcast_bytes(root_text);
  if (is_root()) return;
  const nlohmann::json root = nlohmann::json::parse(root_text);
  if (root == config) return;
  std::string keys;
  for (const auto& [section, v] : config.items())
    if (!root.contains(section) || root[section] != v) keys += (keys.empty() ? "" : ", ") + section;
  for (const auto& [section, v] : root.items())
    if (!config.contains(section)) keys += (keys.empty() ? "" : ", ") + section;
  throw InputError(str_cat("distributed: rank ", rank(), " runs another config than rank 0 (differs in: ", keys, ")"));
}

void DataParallel::broadcast_module(const torch::nn::Module& module) {
  if (!group_) return;
  std::vector<torch::Tensor> tensors;
  for (const auto& p : module.named_parameters()) tensors.push_back(p.value());
  for (const auto& b : module.named_buffers()) tensors.push_back(b.value());
  group_->broadcast(tensors);
}

torch::Tensor DataParallel::loss_part(const LossTerms& local, std::map<std::string, double>& logged) {
  logged.clear();
  if (!group_) {
    const std::map<std::string, torch::Tensor> means = local.means();
    for (const auto& [k, v] : means) logged[k] = v.item<double>();
    return means.at("total");
  }
  // One message: every term's count, then its mean times its count.
  std::vector<double> sums;
  for (const auto& [k, t] : local.terms) sums.push_back(t.count);
  for (const auto& [k, t] : local.terms) sums.push_back(t.count > 0 ? t.mean.item<double>() * t.count : 0.0);
  sums = group_->allreduce_sum(sums);
  std::map<std::string, double> counts;
  double total = 0;
  size_t i = 0;
  const size_t n = local.terms.size();
  for (const auto& [k, t] : local.terms) {
    counts[k] = sums[i];
    logged[k] = sums[i] > 0 ? sums[n + i] / sums[i] : 0.0;
    total += t.weight * logged[k];
    ++i;
  }
  logged["total"] = total;
  return local.part_of_total(counts);
}

void DataParallel::reduce_gradients(const std::vector<torch::Tensor>& parameters) {
  if (!group_) return;
  torch::NoGradGuard no_grad;
  std::vector<torch::Tensor> grads;
  std::vector<float> had(parameters.size(), 0.0f);
  for (size_t i = 0; i < parameters.size(); ++i) {
    torch::Tensor p = parameters[i];
    if (!p.requires_grad()) continue;
    if (p.grad().defined()) {
      had[i] = 1;
    } else {
      p.mutable_grad() = torch::zeros_like(p);
    }
    grads.push_back(p.grad());
  }
  const torch::Tensor flags = torch::tensor(had);
  grads.push_back(flags);
  const auto t0 = std::chrono::steady_clock::now();
  group_->allreduce_sum(grads);
  allreduce_seconds_ += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const auto f = flags.accessor<float, 1>();
  for (size_t i = 0; i < parameters.size(); ++i) {
    torch::Tensor p = parameters[i];
    if (p.requires_grad() && f[static_cast<int64_t>(i)] == 0) p.mutable_grad() = torch::Tensor();
  }
}

int DataParallel::agree_stop(int local_signal) {
  if (!group_) return local_signal;
  return static_cast<int>(group_->allreduce_max(local_signal));
}

}  // namespace p3d::train
