// SPDX-License-Identifier: MIT
#include "train/distributed.h"

#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include <cstdlib>
#include <cstring>
#include <map>

#include "core/error.h"

namespace p3d::train {

namespace {

// `text` as an integer in lo..hi; InputError "<what>='<text>' must be ..." otherwise.
int parse_int(const std::string& what, const std::string& text, int lo, int hi) {
  char* end = nullptr;
  const long x = std::strtol(text.c_str(), &end, 10);
  P3D_CHECK_INPUT(!text.empty() && *end == '\0' && x >= lo && x <= hi, what, "='", text, "' must be an integer in ", lo,
                  "..", hi);
  return static_cast<int>(x);
}

int env_int(const char* name, int fallback, int lo, int hi) {
  const char* v = std::getenv(name);
  if (v == nullptr || *v == '\0') return fallback;
  return parse_int(std::string("environment: ") + name, v, lo, hi);
}

}  // namespace

DistributedOptions DistributedOptions::from_environment() {
  DistributedOptions o;
  o.world_size = env_int("WORLD_SIZE", 1, 1, 65536);
  o.rank = env_int("RANK", 0, 0, o.world_size - 1);
  if (const char* a = std::getenv("MASTER_ADDR"); a != nullptr && *a != '\0') o.master_addr = a;
  o.master_port = env_int("MASTER_PORT", o.master_port, 1, 65535);
  return o;
}

void DistributedOptions::set_master(const std::string& host_port) {
  const size_t colon = host_port.rfind(':');
  P3D_CHECK_INPUT(colon != std::string::npos && colon > 0, "distributed: master '", host_port, "' is not HOST:PORT");
  master_port = parse_int("distributed: the port of master '" + host_port + "'", host_port.substr(colon + 1), 1, 65535);
  master_addr = host_port.substr(0, colon);
}

void DistributedOptions::check() const {
  P3D_CHECK_INPUT(world_size >= 1 && rank >= 0 && rank < world_size, "distributed: rank ", rank, " is not in 0..",
                  world_size - 1);
  P3D_CHECK_INPUT(master_port >= 1 && master_port <= 65535, "distributed: master port ", master_port,
                  " is not in 1..65535");
}

struct ProcessGroup::Impl {
  c10::intrusive_ptr<c10d::TCPStore> store;
  c10::intrusive_ptr<c10d::ProcessGroupGloo> group;
};

ProcessGroup::ProcessGroup(const DistributedOptions& options) : options_(options) {
  options.check();
  if (options.world_size == 1) return;
  impl_ = std::make_unique<Impl>();
  try {
    c10d::TCPStoreOptions so;
    so.port = static_cast<uint16_t>(options.master_port);
    so.isServer = options.rank == 0;
    so.numWorkers = static_cast<size_t>(options.world_size);
    so.waitWorkers = true;
    so.timeout = options.timeout;
    impl_->store = c10::make_intrusive<c10d::TCPStore>(options.master_addr, so);
    auto go = c10d::ProcessGroupGloo::Options::create(options.timeout);
    // One machine: the loopback interface; several: the interface of this machine's hostname.
    const bool local = options.master_addr == "127.0.0.1" || options.master_addr == "localhost";
    go->devices.push_back(local ? c10d::ProcessGroupGloo::createDeviceForHostname("127.0.0.1")
                                : c10d::ProcessGroupGloo::createDefaultDevice());
    impl_->group = c10::make_intrusive<c10d::ProcessGroupGloo>(impl_->store, options.rank, options.world_size, go);
  } catch (const std::exception& e) {
    throw InputError(str_cat("distributed: rank ", options.rank, " of ", options.world_size, " could not join ",
                             options.master_addr, ":", options.master_port, ": ", e.what()));
  }
}

ProcessGroup::~ProcessGroup() = default;

namespace {
// Runs a collective; a failure (a peer that stopped or timed out) names this rank and the call.
template <class F>
void collective(const DistributedOptions& o, const char* what, F&& f) {
  try {
    f();
  } catch (const std::exception& e) {
    std::string m = e.what();
    m = m.substr(0, m.find('\n'));
    // With two ranks the one that stopped is known; with more, Gloo does not say which.
    const std::string who = o.world_size == 2 ? str_cat("did rank ", 1 - o.rank, " stop?") : "did another rank stop?";
    throw InputError(str_cat("distributed: rank ", o.rank, " of ", o.world_size, ": ", what, " failed (", who, "): ", m));
  }
}
}  // namespace

void ProcessGroup::broadcast(const std::vector<torch::Tensor>& tensors, int root) {
  if (!impl_) return;
  torch::NoGradGuard no_grad;
  collective(options_, "broadcast", [&] {
    for (const torch::Tensor& t : tensors) {
      std::vector<at::Tensor> one{t.is_contiguous() ? t : t.contiguous()};
      c10d::BroadcastOptions bo;
      bo.rootRank = root;
      impl_->group->broadcast(one, bo)->wait();
      if (!one[0].is_same(t)) t.copy_(one[0]);
    }
  });
}

void ProcessGroup::allreduce_mean(const std::vector<torch::Tensor>& tensors) {
  allreduce_sum(tensors);
  torch::NoGradGuard no_grad;
  if (impl_)
    for (const torch::Tensor& t : tensors)
      if (t.defined()) t.div_(options_.world_size);
}

void ProcessGroup::allreduce_sum(const std::vector<torch::Tensor>& tensors) {
  if (!impl_) return;
  torch::NoGradGuard no_grad;
  // Buckets of one dtype in the given order, each up to bucket_bytes (a larger tensor alone).
  std::vector<std::vector<torch::Tensor>> buckets;
  int64_t bytes = 0;
  for (const torch::Tensor& t : tensors) {
    if (!t.defined()) continue;
    const int64_t b = t.numel() * static_cast<int64_t>(t.element_size());
    if (buckets.empty() || buckets.back().front().scalar_type() != t.scalar_type() ||
        bytes + b > options_.bucket_bytes) {
      buckets.emplace_back();
      bytes = 0;
    }
    buckets.back().push_back(t);
    bytes += b;
  }
  collective(options_, "allreduce", [&] {
    for (const auto& bucket : buckets) {
      std::vector<torch::Tensor> flat;
      for (const torch::Tensor& t : bucket) flat.push_back(t.reshape({-1}));
      std::vector<at::Tensor> one{torch::cat(flat)};
      impl_->group->allreduce(one)->wait();
      allreduce_bytes_ += one[0].numel() * static_cast<int64_t>(one[0].element_size());
      int64_t at = 0;
      for (const torch::Tensor& t : bucket) {
        t.copy_(one[0].narrow(0, at, t.numel()).view(t.sizes()));
        at += t.numel();
      }
    }
  });
}

std::vector<double> ProcessGroup::allreduce_sum(std::vector<double> values) {
  if (!impl_ || values.empty()) return values;
  std::vector<at::Tensor> one{torch::tensor(values, torch::kDouble)};
  collective(options_, "allreduce", [&] { impl_->group->allreduce(one)->wait(); });
  const auto a = one[0].accessor<double, 1>();
  for (size_t i = 0; i < values.size(); ++i) values[i] = a[static_cast<int64_t>(i)];
  return values;
}

int64_t ProcessGroup::allreduce_max(int64_t value) {
  if (!impl_) return value;
  std::vector<at::Tensor> one{torch::tensor({value}, torch::kLong)};
  c10d::AllreduceOptions ao;
  ao.reduceOp = c10d::ReduceOp::MAX;
  collective(options_, "allreduce", [&] { impl_->group->allreduce(one, ao)->wait(); });
  return one[0].item<int64_t>();
}

void ProcessGroup::broadcast_bytes(std::string& bytes, int root) {
  if (!impl_) return;
  torch::Tensor size = torch::tensor({static_cast<int64_t>(bytes.size())}, torch::kLong);
  broadcast({size}, root);
  if (size.item<int64_t>() == 0) {
    bytes.clear();
    return;
  }
  torch::Tensor data = torch::empty({size.item<int64_t>()}, torch::kUInt8);
  if (options_.rank == root) std::memcpy(data.data_ptr(), bytes.data(), bytes.size());
  broadcast({data}, root);
  if (options_.rank != root) bytes.assign(static_cast<const char*>(data.data_ptr()), static_cast<size_t>(data.numel()));
}

void ProcessGroup::barrier() {
  if (!impl_) return;
  collective(options_, "barrier", [&] { impl_->group->barrier()->wait(); });
}

}  // namespace p3d::train
