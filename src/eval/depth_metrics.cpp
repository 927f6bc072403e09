// SPDX-License-Identifier: MIT
#include "eval/depth_metrics.h"

#include <algorithm>
#include <cmath>

namespace p3d::eval {

void DepthMetrics::add(const float* pred, const float* gt, int64_t n) {
  for (int64_t i = 0; i < n; ++i) {
    const double g = gt[i];
    if (!(std::isfinite(g) && g > 0)) continue;
    const double p = pred[i];
    ++pixels_;
    if (!std::isfinite(p)) {
      // A non-finite prediction makes abs-rel and RMSE infinite: say so instead of hiding it.
      abs_rel_sum_ = sq_sum_ = INFINITY;
      continue;
    }
    abs_rel_sum_ += std::abs(p - g) / g;
    sq_sum_ += (p - g) * (p - g);
    if (p > 0 && std::max(p / g, g / p) < 1.25) ++within_;
  }
}

double DepthMetrics::abs_rel() const { return pixels_ ? abs_rel_sum_ / pixels_ : 0.0; }
double DepthMetrics::rmse() const { return pixels_ ? std::sqrt(sq_sum_ / pixels_) : 0.0; }
double DepthMetrics::delta1() const { return pixels_ ? static_cast<double>(within_) / pixels_ : 0.0; }

}  // namespace p3d::eval
