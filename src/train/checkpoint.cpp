// SPDX-License-Identifier: MIT
#include "train/checkpoint.h"

#include "core/error.h"

namespace p3d::train {

void write_training_state(torch::serialize::OutputArchive& archive, torch::optim::Adam& optimizer, int64_t iteration) {
  torch::serialize::OutputArchive opt;
  optimizer.save(opt);
  archive.write("optimizer", opt);
  archive.write("iteration", torch::tensor(iteration, torch::kLong));
}

int64_t read_training_state(torch::serialize::InputArchive& archive, torch::optim::Adam& optimizer,
                            const std::string& path) {
  torch::serialize::InputArchive opt;
  torch::Tensor it;
  P3D_CHECK_INPUT(archive.try_read("optimizer", opt) && archive.try_read("iteration", it) && it.numel() == 1, path,
                  ": no optimizer state or iteration (a model file, not a training checkpoint)");
  optimizer.load(opt);
  return it.item<int64_t>();
}

void set_learning_rate(torch::optim::Adam& optimizer, double lr) {
  for (auto& g : optimizer.param_groups()) static_cast<torch::optim::AdamOptions&>(g.options()).lr(lr);
}

}  // namespace p3d::train
