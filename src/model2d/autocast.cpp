// SPDX-License-Identifier: MIT
#include "model2d/autocast.h"

#include <torch/types.h>

#include <exception>

namespace p3d::model2d {

bool bfloat16_convolutions_available() {
  static const bool available = [] {
    try {
      torch::NoGradGuard no_grad;
      const torch::Tensor x = torch::ones({1, 8, 4, 4}, torch::kBFloat16).contiguous(at::MemoryFormat::ChannelsLast);
      const torch::Tensor w = torch::ones({8, 8, 3, 3}, torch::kBFloat16).contiguous(at::MemoryFormat::ChannelsLast);
      const torch::Tensor y = at::conv2d(x, w, {}, 1, 1);
      return y.scalar_type() == torch::kBFloat16 && y[0][0][1][1].item<float>() == 72.0f;
    } catch (const std::exception&) {
      return false;
    }
  }();
  return available;
}

}  // namespace p3d::model2d
