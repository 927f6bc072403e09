// SPDX-License-Identifier: MIT
#include "eval/resolution.h"

#include <ATen/Parallel.h>

#include <cmath>

#include "core/error.h"

namespace p3d::eval {

int evaluation_factor(double voxel_size, double data_voxel_size, const std::array<int64_t, 3>& dims) {
  P3D_CHECK_INPUT(voxel_size > 0 && data_voxel_size > 0, "evaluation voxel size must be > 0, got ", voxel_size,
                  " (data voxel size ", data_voxel_size, ")");
  const double ratio = voxel_size / data_voxel_size;
  const long factor = std::lround(ratio);
  P3D_CHECK_INPUT(factor >= 1 && std::abs(factor * data_voxel_size - voxel_size) < 1e-6, "evaluation voxel size ",
                  voxel_size, " m is not a whole multiple of the data's voxel size ", data_voxel_size, " m");
  for (int a = 0; a < 3; ++a)
    P3D_CHECK_INPUT(dims[a] % factor == 0, "evaluation voxel size ", voxel_size, " m: grid dim ", dims[a],
                    " is not divisible by the factor ", factor);
  return static_cast<int>(factor);
}

double default_evaluation_voxel_size(const std::string& dataset) {
  if (dataset == "front3d") return 0.03;
  if (dataset == "matterport") return 0.06;
  throw InputError(str_cat("unknown dataset '", dataset, "' (expected front3d or matterport)"));
}

namespace {

void check_factor(const torch::Tensor& t, int factor, const char* what) {
  TORCH_CHECK(factor >= 1, "downsample: factor must be >= 1, got ", factor);
  TORCH_CHECK(t.defined() && t.dim() == 3, "downsample: ", what, " must be a 3D volume, got ", t.sizes());
  for (int a = 0; a < 3; ++a)
    P3D_CHECK_INPUT(t.size(a) % factor == 0, "downsample: ", what, " dim ", t.size(a), " is not divisible by ",
                    factor);
}

template <class Sem, class Ins>
void downsample_blocks(const float* dist, const Sem* sem, const Ins* ins, const std::array<int64_t, 3>& fine,
                       int f, float threshold, float* out_dist, int32_t* out_sem, int32_t* out_ins) {
  const std::array<int64_t, 3> coarse{fine[0] / f, fine[1] / f, fine[2] / f};
  at::parallel_for(0, coarse[0], 1, [&](int64_t x0, int64_t x1) {
    for (int64_t x = x0; x < x1; ++x)
      for (int64_t y = 0; y < coarse[1]; ++y)
        for (int64_t z = 0; z < coarse[2]; ++z) {
          int64_t best = -1;
          float best_abs = 0;
          for (int dx = 0; dx < f; ++dx)
            for (int dy = 0; dy < f; ++dy) {
              const int64_t row = ((x * f + dx) * fine[1] + y * f + dy) * fine[2] + z * f;
              for (int dz = 0; dz < f; ++dz) {
                const float a = std::abs(dist[row + dz]);
                // Strictly smaller: ties keep the first voxel in block order.
                if (best < 0 || a < best_abs) {
                  best = row + dz;
                  best_abs = a;
                }
              }
            }
          const int64_t o = (x * coarse[1] + y) * coarse[2] + z;
          out_dist[o] = dist[best] / static_cast<float>(f);
          const bool surface = best_abs < threshold;
          out_sem[o] = surface ? static_cast<int32_t>(sem[best]) : 0;
          out_ins[o] = surface ? static_cast<int32_t>(ins[best]) : 0;
        }
  });
}

template <class Fn>
void with_label_type(const torch::Tensor& t, const char* what, const Fn& fn) {
  if (t.scalar_type() == torch::kUInt8)
    fn(t.data_ptr<uint8_t>());
  else if (t.scalar_type() == torch::kInt32)
    fn(t.data_ptr<int32_t>());
  else
    throw InputError(str_cat("downsample: ", what, " volume must be uint8 or int32, got ", t.scalar_type()));
}

}  // namespace

PanopticVolume downsample_volume(const PanopticVolume& volume, int factor, double surface_threshold) {
  check_factor(volume.distance, factor, "distance");
  TORCH_CHECK(volume.distance.scalar_type() == torch::kFloat32, "downsample: distance must be float32, got ",
              volume.distance.scalar_type());
  TORCH_CHECK(volume.semantic.defined() && volume.semantic.sizes() == volume.distance.sizes() &&
                  volume.instance.defined() && volume.instance.sizes() == volume.distance.sizes(),
              "downsample: semantic and instance must have the distance's shape ", volume.distance.sizes());
  if (factor == 1)
    return {volume.distance, volume.semantic.to(torch::kInt32), volume.instance.to(torch::kInt32)};
  const torch::Tensor dist = volume.distance.contiguous();
  const torch::Tensor sem = volume.semantic.contiguous(), ins = volume.instance.contiguous();
  const std::array<int64_t, 3> fine{dist.size(0), dist.size(1), dist.size(2)};
  const std::vector<int64_t> coarse{fine[0] / factor, fine[1] / factor, fine[2] / factor};
  PanopticVolume out{torch::empty(coarse, torch::kFloat32), torch::empty(coarse, torch::kInt32),
                     torch::empty(coarse, torch::kInt32)};
  with_label_type(sem, "semantic", [&](const auto* s) {
    with_label_type(ins, "instance", [&](const auto* i) {
      downsample_blocks(dist.data_ptr<float>(), s, i, fine, factor, static_cast<float>(surface_threshold),
                        out.distance.data_ptr<float>(),
                        out.semantic.data_ptr<int32_t>(), out.instance.data_ptr<int32_t>());
    });
  });
  return out;
}

torch::Tensor downsample_mask(const torch::Tensor& mask, int factor) {
  check_factor(mask, factor, "frustum mask");
  TORCH_CHECK(mask.scalar_type() == torch::kBool, "downsample: frustum mask must be bool, got ", mask.scalar_type());
  if (factor == 1) return mask;
  const int64_t f = factor;
  return mask.reshape({mask.size(0) / f, f, mask.size(1) / f, f, mask.size(2) / f, f})
      .any(5)
      .any(3)
      .any(1)
      .contiguous();
}

}  // namespace p3d::eval
