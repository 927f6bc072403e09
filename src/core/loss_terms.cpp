// SPDX-License-Identifier: MIT
#include "core/loss_terms.h"

#include <ATen/ATen.h>

namespace p3d {

namespace {
torch::Tensor zero_like_terms(const std::map<std::string, LossTerm>& terms) {
  for (const auto& [k, t] : terms)
    if (t.mean.defined()) return at::zeros({}, t.mean.options());
  return at::zeros({}, at::kFloat);
}
}  // namespace

torch::Tensor LossTerms::total() const {
  torch::Tensor sum = zero_like_terms(terms);
  for (const auto& [k, t] : terms) sum = sum + t.weight * t.mean;
  return sum;
}

torch::Tensor LossTerms::part_of_total(const std::map<std::string, double>& batch_counts) const {
  torch::Tensor sum = zero_like_terms(terms);
  for (const auto& [k, t] : terms) {
    const auto it = batch_counts.find(k);
    TORCH_CHECK(it != batch_counts.end(), "LossTerms::part_of_total: no batch count for '", k, "'");
    if (it->second > 0 && t.count > 0) sum = sum + (t.weight * t.count / it->second) * t.mean;
  }
  return sum;
}

std::map<std::string, torch::Tensor> LossTerms::means() const {
  std::map<std::string, torch::Tensor> out;
  for (const auto& [k, t] : terms) out[k] = t.mean;
  out["total"] = total();
  return out;
}

}  // namespace p3d
