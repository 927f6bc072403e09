// SPDX-License-Identifier: MIT
#pragma once

#include <cstdint>

namespace p3d::eval {

/// Depth-map metrics of the 2D stage, over the pixels with a valid ground truth (finite, > 0):
/// abs_rel = mean |p - g| / g, rmse = sqrt(mean (p - g)^2) in metres, delta1 = fraction of pixels
/// with max(p / g, g / p) < 1.25 (a prediction <= 0 or non-finite never is). Accumulated per pixel
/// over all added maps (not a mean of per-image values).
class DepthMetrics {
 public:
  /// Adds a predicted and a ground-truth depth map of `n` pixels each (metres).
  void add(const float* pred, const float* gt, int64_t n);
  int64_t pixels() const { return pixels_; }
  double abs_rel() const;
  double rmse() const;
  double delta1() const;

 private:
  int64_t pixels_ = 0, within_ = 0;
  double abs_rel_sum_ = 0, sq_sum_ = 0;
};

}  // namespace p3d::eval
