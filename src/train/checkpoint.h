// SPDX-License-Identifier: MIT
// What a training checkpoint adds to a model file, for both trainers: the optimizer's state and
// the iteration reached.
#pragma once

#include <torch/optim/adam.h>
#include <torch/serialize/archive.h>

#include <string>

namespace p3d::train {

/// Writes the optimizer state (`optimizer`) and the iteration (`iteration`) into `archive`.
void write_training_state(torch::serialize::OutputArchive& archive, torch::optim::Adam& optimizer, int64_t iteration);
/// Loads the optimizer state and returns the iteration; InputError naming `path` when the file
/// holds neither (a model file, not a training checkpoint).
int64_t read_training_state(torch::serialize::InputArchive& archive, torch::optim::Adam& optimizer,
                            const std::string& path);
/// Sets the learning rate of every parameter group.
void set_learning_rate(torch::optim::Adam& optimizer, double lr);

}  // namespace p3d::train
