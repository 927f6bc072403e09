// SPDX-License-Identifier: MIT
#include "eval/resolution.h"

#include <ATen/Parallel.h>

#include <cmath>

#include "core/error.h"
#include "geometry/volume_blocks.h"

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

// Labels of the block's voxel nearest to the surface, when that voxel is a fine surface voxel.
template <class Label>
void gather_labels(const Label* labels, const int64_t* best, const float* dist, int64_t n, float threshold,
                   int32_t* out) {
  for (int64_t o = 0; o < n; ++o)
    out[o] = std::abs(dist[best[o]]) < threshold ? static_cast<int32_t>(labels[best[o]]) : 0;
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
  const torch::Tensor best = geometry::nearest_surface_in_blocks(dist, factor);
  const int64_t n = best.numel();
  PanopticVolume out{dist.view({-1}).index_select(0, best.view({-1})).div_(static_cast<float>(factor)).view(best.sizes()),
                     torch::empty(best.sizes(), torch::kInt32), torch::empty(best.sizes(), torch::kInt32)};
  const float thr = static_cast<float>(surface_threshold);
  with_label_type(sem, "semantic", [&](const auto* s) {
    gather_labels(s, best.data_ptr<int64_t>(), dist.data_ptr<float>(), n, thr, out.semantic.data_ptr<int32_t>());
  });
  with_label_type(ins, "instance", [&](const auto* i) {
    gather_labels(i, best.data_ptr<int64_t>(), dist.data_ptr<float>(), n, thr, out.instance.data_ptr<int32_t>());
  });
  return out;
}

torch::Tensor observed_region(const geometry::FrustumGrid& grid, const torch::Tensor& depth) {
  const auto& k = grid.options().intrinsics;
  P3D_CHECK_INPUT(depth.defined() && depth.dim() == 2 && depth.scalar_type() == torch::kFloat32 &&
                      depth.size(0) == k.height && depth.size(1) == k.width,
                  "observed region: depth must be float32 [", k.height, ", ", k.width, "] (the grid's intrinsics), got ",
                  depth.defined() ? depth.sizes() : torch::IntArrayRef{});
  const auto& d = grid.grid_dims();
  torch::Tensor out = torch::zeros({d[0], d[1], d[2]}, torch::kBool);
  bool* o = out.data_ptr<bool>();
  const torch::Tensor dc = depth.contiguous();
  const float* dm = dc.data_ptr<float>();
  const double behind = grid.voxel_size();
  at::parallel_for(0, d[0], 1, [&](int64_t x0, int64_t x1) {
    for (int64_t x = x0; x < x1; ++x)
      for (int64_t y = 0; y < d[1]; ++y)
        for (int64_t z = 0; z < d[2]; ++z) {
          const geometry::Vec3 p = grid.grid_to_camera({static_cast<double>(x), static_cast<double>(y), static_cast<double>(z)});
          if (p[2] <= 0) continue;
          // Pixel centres sit at integer coordinates (geometry::backproject_depth).
          const double u = std::floor(k.fx * p[0] / p[2] + k.cx + 0.5), v = std::floor(k.fy * p[1] / p[2] + k.cy + 0.5);
          if (u < 0 || v < 0 || u >= static_cast<double>(k.width) || v >= static_cast<double>(k.height)) continue;
          const float seen = dm[static_cast<int64_t>(v) * k.width + static_cast<int64_t>(u)];
          if (std::isfinite(seen) && seen > 0 && p[2] <= static_cast<double>(seen) + behind)
            o[(x * d[1] + y) * d[2] + z] = true;
        }
  });
  return out;
}

torch::Tensor downsample_mask(const torch::Tensor& mask, int factor) {
  check_factor(mask, factor, "frustum mask");
  TORCH_CHECK(mask.scalar_type() == torch::kBool, "downsample: frustum mask must be bool, got ", mask.scalar_type());
  return geometry::any_in_blocks(mask, factor);
}

}  // namespace p3d::eval
