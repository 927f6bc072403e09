// SPDX-License-Identifier: MIT
#pragma once

#include <ATen/autocast_mode.h>

namespace p3d::model2d {

/// Whether LibTorch can run bfloat16 convolutions here (probed once with a tiny one): its oneDNN
/// has them only with AVX-512 (natively with AVX512_BF16); on AVX2 it cannot create them at all.
bool bfloat16_convolutions_available();

/// CPU autocast to bfloat16 while it lives, when `enabled` (the state is per thread): LibTorch
/// runs convolutions and linear layers in bfloat16 on the float32 weights. The previous state
/// comes back afterwards, and the cache of bfloat16 weight copies is dropped when autocast ends.
class Bfloat16Autocast {
 public:
  explicit Bfloat16Autocast(bool enabled)
      : enabled_(enabled), was_enabled_(at::autocast::is_cpu_enabled()), was_dtype_(at::autocast::get_autocast_cpu_dtype()) {
    if (!enabled_) return;
    at::autocast::set_cpu_enabled(true);
    at::autocast::set_autocast_cpu_dtype(at::kBFloat16);
  }
  ~Bfloat16Autocast() {
    if (!enabled_) return;
    at::autocast::set_cpu_enabled(was_enabled_);
    at::autocast::set_autocast_cpu_dtype(was_dtype_);
    if (!was_enabled_) at::autocast::clear_cache();
  }
  Bfloat16Autocast(const Bfloat16Autocast&) = delete;
  Bfloat16Autocast& operator=(const Bfloat16Autocast&) = delete;

 private:
  bool enabled_, was_enabled_;
  at::ScalarType was_dtype_;
};

}  // namespace p3d::model2d
