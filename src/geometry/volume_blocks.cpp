// SPDX-License-Identifier: MIT
#include "geometry/volume_blocks.h"

#include <ATen/Parallel.h>

#include <cmath>

#include "core/error.h"

namespace p3d::geometry {

namespace {
void check_blocks(const torch::Tensor& t, int64_t factor, const char* what) {
  TORCH_CHECK(factor >= 1, "volume blocks: factor must be >= 1, got ", factor);
  TORCH_CHECK(t.defined() && t.dim() == 3, "volume blocks: ", what, " must be a 3D volume, got ", t.sizes());
  for (int a = 0; a < 3; ++a)
    P3D_CHECK_INPUT(t.size(a) % factor == 0, "downsample: ", what, " dim ", t.size(a), " is not divisible by ",
                    factor);
}
}  // namespace

torch::Tensor nearest_surface_in_blocks(const torch::Tensor& distance, int64_t factor) {
  check_blocks(distance, factor, "distance");
  TORCH_CHECK(distance.scalar_type() == torch::kFloat32, "volume blocks: distance must be float32, got ",
              distance.scalar_type());
  const torch::Tensor dist_t = distance.contiguous();
  const float* dist = dist_t.data_ptr<float>();
  const int64_t f = factor;
  const std::array<int64_t, 3> fine{distance.size(0), distance.size(1), distance.size(2)};
  const std::array<int64_t, 3> coarse{fine[0] / f, fine[1] / f, fine[2] / f};
  torch::Tensor out = torch::empty({coarse[0], coarse[1], coarse[2]}, torch::kInt64);
  int64_t* idx = out.data_ptr<int64_t>();
  at::parallel_for(0, coarse[0], 1, [&](int64_t x0, int64_t x1) {
    for (int64_t x = x0; x < x1; ++x)
      for (int64_t y = 0; y < coarse[1]; ++y)
        for (int64_t z = 0; z < coarse[2]; ++z) {
          int64_t best = -1;
          float best_abs = 0;
          for (int64_t dx = 0; dx < f; ++dx)
            for (int64_t dy = 0; dy < f; ++dy) {
              const int64_t row = ((x * f + dx) * fine[1] + y * f + dy) * fine[2] + z * f;
              for (int64_t dz = 0; dz < f; ++dz) {
                const float a = std::abs(dist[row + dz]);
                // Strictly smaller: ties keep the first voxel in block order.
                if (best < 0 || a < best_abs) {
                  best = row + dz;
                  best_abs = a;
                }
              }
            }
          idx[(x * coarse[1] + y) * coarse[2] + z] = best;
        }
  });
  return out;
}

torch::Tensor any_in_blocks(const torch::Tensor& mask, int64_t factor) {
  check_blocks(mask, factor, "mask");
  TORCH_CHECK(mask.scalar_type() == torch::kBool, "volume blocks: mask must be bool, got ", mask.scalar_type());
  if (factor == 1) return mask;
  const int64_t f = factor;
  return mask.reshape({mask.size(0) / f, f, mask.size(1) / f, f, mask.size(2) / f, f})
      .any(5)
      .any(3)
      .any(1)
      .contiguous();
}

}  // namespace p3d::geometry
