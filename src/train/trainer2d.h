// SPDX-License-Identifier: MIT
#pragma once

#include <torch/types.h>

#include <random>
#include <string>
#include <vector>

#include "core/config.h"
#include "data/dataset.h"
#include "model2d/model2d.h"
#include "train/distributed.h"
#include "train/loop.h"

/// Training of the 2D stage (`panoptic3d train --stage 2d`).
namespace p3d::train {

struct Train2dOptions : TrainSchedule {
  double brightness = 0.2, contrast = 0.2, saturation = 0.2, flip_probability = 0.5;
  /// Optional keys: a Gaussian blur with sigma ~ U(0, max_blur_sigma) pixels in a share
  /// blur_probability of the images, Gaussian noise of std ~ U(0, max_noise_sigma) (intensity 0..1).
  double blur_probability = 0, max_blur_sigma = 0, max_noise_sigma = 0;
  /// Optional key train2d.bfloat16_autocast (default false): the encoder, depth decoder and RoI
  /// heads train under CPU autocast to bfloat16 (Model2dImpl::forward); weights, Adam, the RPN,
  /// box coding and losses stay float32. Native on AVX512_BF16 CPUs; elsewhere LibTorch emulates it (slower
  /// than float32, the same arithmetic). Validation and exported models run in float32.
  bool bfloat16_autocast = false;

  /// Reads the `train2d` section of a config (every key required).
  static Train2dOptions from_config(const Config& config);
};

/// Colour jitter on a [3, H, W] ImageNet-normalised image, in place of a copy: brightness,
/// contrast (around the mean grey) and saturation factors drawn uniformly from [1 - x, 1 + x],
/// values clamped to [0, 1] before re-normalising.
torch::Tensor color_jitter(const torch::Tensor& color, double brightness, double contrast, double saturation,
                           std::mt19937& rng);

/// Blur and sensor noise on a [3, H, W] ImageNet-normalised image (a copy): with probability
/// blur_probability a separable Gaussian of sigma ~ U(0, max_blur_sigma) pixels (borders
/// replicated; none below 0.05), then noise N(0, s^2), s ~ U(0, max_noise_sigma), on the 0..1
/// intensities, clamped to [0, 1]. Only colours change: depth stays metric and masks aligned.
/// Draws the same count of numbers from `rng` whatever the outcome.
torch::Tensor blur_and_noise(const torch::Tensor& color, double blur_probability, double max_blur_sigma,
                             double max_noise_sigma, std::mt19937& rng);
/// A training batch from samples (fields kAll2d): boxes become continuous pixel boxes
/// (x_min, y_min, x_max + 1, y_max + 1), labels the instances' semantic classes. With `flip`
/// [B] (may be empty: no flip) image b is mirrored horizontally together with its depth,
/// masks and boxes.
model2d::Batch2d make_batch(const std::vector<const data::Sample*>& samples, const std::vector<bool>& flip = {});

struct Train2dResult {
  int64_t iterations_done = 0;          // iteration reached (including resumed ones)
  std::vector<double> logged_totals;    // the total loss of each log row written in this run
  int stopped_by_signal = 0;            // SIGINT/SIGTERM that ended the run early (checkpoint written), else 0
  int64_t allreduce_bytes = 0;          // bytes this process sent in gradient all-reduces
  double allreduce_seconds = 0;         // and the seconds spent in them
};

/// Trains on `<data_root>/<train_list>` and writes into `out_dir`: checkpoint.pt (model +
/// optimizer + iteration, self-describing, loadable by load_model2d; written atomically every
/// checkpoint_every iterations and at the end), losses.csv (one row per log_every iterations,
/// means over the interval), validation.jsonl (every validate_every iterations, on
/// `<val_list>` when it exists), config.json. `resume` continues from out_dir/checkpoint.pt;
/// `iterations` > 0 overrides the config's iteration count. Resuming checks that the checkpoint's
/// model2d config equals `config`'s. SIGINT/SIGTERM stop the run after the current iteration
/// with a checkpoint (see Train2dResult::stopped_by_signal).
/// `distributed` with world_size > 1: one rank of a data-parallel job (train/data_parallel.h):
/// every rank computes its items of each batch (batch_size is the global batch, the same
/// batches as one process), rank 0 alone writes `out_dir` and the other ranks need only the data.
/// `init` (not with `resume`): a 2D model file or checkpoint whose weights the run starts from, at
/// iteration 0 of `config`'s schedule with a new optimizer state (fine-tuning, e.g. the shipped
/// model at another input size or on other data). Its model2d config may differ from `config`'s
/// where no weight's shape depends on it (input size, anchor sizes, thresholds; logged); a
/// weight missing or of another shape is refused, named.
Train2dResult train_2d(const Config& config, const std::string& data_root, const std::string& out_dir, bool resume,
                       int64_t iterations = 0, const DistributedOptions& distributed = {},
                       const std::string& init = {});

}  // namespace p3d::train
