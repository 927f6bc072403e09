// SPDX-License-Identifier: MIT
// A training loss as weighted terms, each the mean of a per-item quantity (pixels, anchors, RoIs,
// voxels) over one batch together with how many items that mean divides by. Keeping the count is
// what lets a batch be split across processes (train/data_parallel.h) with the loss unchanged:
// the whole batch's mean of a term is the count-weighted mean of the parts' means.
#pragma once

#include <torch/types.h>

#include <map>
#include <string>

namespace p3d {

struct LossTerm {
  torch::Tensor mean;  ///< scalar; the term's mean over this batch's items (0 when count is 0)
  double count = 0;    ///< the items (or summed item weights) the mean divides by
  double weight = 1;   ///< the term's weight in the total
};

struct LossTerms {
  std::map<std::string, LossTerm> terms;

  void add(const std::string& key, torch::Tensor mean, double count, double weight = 1) {
    terms[key] = LossTerm{std::move(mean), count, weight};
  }
  /// Sum of weight * mean.
  torch::Tensor total() const;
  /// This batch's part of the loss of a larger batch it belongs to, whose counts add up to
  /// `batch_counts` (by key): sum of weight * mean * count / batch_count. Summed over the parts it
  /// is that batch's total(); terms whose batch count is 0 add nothing.
  torch::Tensor part_of_total(const std::map<std::string, double>& batch_counts) const;
  /// Every term's mean by key, and "total".
  std::map<std::string, torch::Tensor> means() const;
};

}  // namespace p3d
