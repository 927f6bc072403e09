// SPDX-License-Identifier: MIT
#include "geometry/frustum_grid.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "core/error.h"

namespace p3d::geometry {

FrustumGrid::FrustumGrid(const FrustumGridOptions& options) : options_(options) {
  const Intrinsics& k = options.intrinsics;
  P3D_CHECK_INPUT(k.fx > 0 && k.fy > 0 && k.width > 0 && k.height > 0,
                  "frustum grid: intrinsics need positive fx, fy and image size");
  P3D_CHECK_INPUT(options.voxel_size > 0, "frustum grid: voxel_size must be > 0, got ", options.voxel_size);
  P3D_CHECK_INPUT(options.depth_min > 0 && options.depth_max > options.depth_min,
                  "frustum grid: need 0 < depth_min < depth_max, got ", options.depth_min, ", ", options.depth_max);
  for (int a = 0; a < 3; ++a)
    P3D_CHECK_INPUT(options.grid_dims[a] > 0, "frustum grid: grid_dims must be positive");

  Vec3 lo{std::numeric_limits<double>::infinity(), std::numeric_limits<double>::infinity(),
          std::numeric_limits<double>::infinity()};
  Vec3 hi{-lo[0], -lo[1], -lo[2]};
  const double us[4] = {0, 0, static_cast<double>(k.width), static_cast<double>(k.width)};
  const double vs[4] = {0, static_cast<double>(k.height), static_cast<double>(k.height), 0};
  for (double d : {options.depth_min, options.depth_max}) {
    for (int c = 0; c < 4; ++c) {
      const Vec3 p = k.unproject(us[c], vs[c], d);
      for (int a = 0; a < 3; ++a) {
        lo[a] = std::min(lo[a], p[a]);
        hi[a] = std::max(hi[a], p[a]);
      }
    }
  }
  voxel_size_ = options.voxel_size;
  grid_dims_ = options.grid_dims;
  for (int a = 0; a < 3; ++a) {
    min_corner_[a] = lo[a] / options.voxel_size;
    frustum_dims_[a] = static_cast<int64_t>(std::ceil(hi[a] / options.voxel_size - min_corner_[a]));
    P3D_CHECK_INPUT(frustum_dims_[a] <= grid_dims_[a], "frustum grid: the frustum needs ", frustum_dims_[a],
                    " voxels along axis ", a, " but the grid has ", grid_dims_[a],
                    " (raise grid_dims or voxel_size, or lower depth_max)");
    // floor((G - dims) / 2) with G >= dims: integer division is the floor here.
    pad_[a] = (grid_dims_[a] - frustum_dims_[a]) / 2;
    scale_[a] = 1.0 / options.voxel_size;
    shift_[a] = -min_corner_[a] + static_cast<double>(pad_[a] + options.index_offset[a]);
  }
}

Vec3 FrustumGrid::camera_to_grid(const Vec3& p) const {
  return {p[0] * scale_[0] + shift_[0], p[1] * scale_[1] + shift_[1], p[2] * scale_[2] + shift_[2]};
}

Vec3 FrustumGrid::grid_to_camera(const Vec3& g) const {
  return {(g[0] - shift_[0]) / scale_[0], (g[1] - shift_[1]) / scale_[1], (g[2] - shift_[2]) / scale_[2]};
}

Index3 FrustumGrid::voxel_of(const Vec3& p) const {
  const Vec3 g = camera_to_grid(p);
  Index3 v;
  for (int a = 0; a < 3; ++a) {
    // Clamp before converting so that far-away points cannot overflow int64.
    const double r = std::round(g[a]);
    v[a] = static_cast<int64_t>(std::max(-1e15, std::min(1e15, std::isfinite(r) ? r : -1e15)));
  }
  return v;
}

bool FrustumGrid::in_bounds(const Index3& v) const {
  for (int a = 0; a < 3; ++a)
    if (v[a] < 0 || v[a] >= grid_dims_[a]) return false;
  return true;
}

FrustumGrid FrustumGrid::downsampled(int factor) const {
  P3D_CHECK_INPUT(factor >= 1, "frustum grid: downsampling factor must be >= 1, got ", factor);
  FrustumGrid g = *this;
  g.voxel_size_ = voxel_size_ * factor;
  for (int a = 0; a < 3; ++a) {
    P3D_CHECK_INPUT(grid_dims_[a] % factor == 0, "frustum grid: grid dim ", grid_dims_[a],
                    " is not divisible by ", factor);
    g.grid_dims_[a] = grid_dims_[a] / factor;
    // Fine voxel centres factor*j .. factor*j+factor-1 average to factor*j + (factor-1)/2.
    g.scale_[a] = scale_[a] / factor;
    g.shift_[a] = (shift_[a] - (factor - 1) / 2.0) / factor;
    g.min_corner_[a] = min_corner_[a] / factor;
    g.frustum_dims_[a] = (frustum_dims_[a] + factor - 1) / factor;
    g.pad_[a] = pad_[a] / factor;
  }
  g.options_.voxel_size = g.voxel_size_;
  g.options_.grid_dims = g.grid_dims_;
  return g;
}

std::vector<uint8_t> FrustumGrid::compute_frustum_mask(int64_t block) const {
  const Intrinsics& k = options_.intrinsics;
  P3D_CHECK_INPUT(block >= 1, "frustum mask: block must be >= 1, got ", block);
  for (int a = 0; a < 3; ++a)
    P3D_CHECK_INPUT(grid_dims_[a] % block == 0, "frustum mask: grid dims ", grid_dims_[a], " not divisible by block ", block);
  // grid_to_camera is per axis, so each axis' camera coordinates are computed once (the same
  // expressions, so the same bits as per voxel); the voxel test is Intrinsics::project's.
  std::array<std::vector<double>, 3> camera;
  for (int a = 0; a < 3; ++a) {
    camera[a].resize(static_cast<size_t>(grid_dims_[a]));
    for (int64_t i = 0; i < grid_dims_[a]; ++i) camera[a][i] = (static_cast<double>(i) - shift_[a]) / scale_[a];
  }
  std::vector<int64_t> in_depth;  // z with depth_min <= p_z <= depth_max
  for (int64_t z = 0; z < grid_dims_[2]; ++z)
    if (!(camera[2][z] < options_.depth_min || camera[2][z] > options_.depth_max)) in_depth.push_back(z);
  // The image test is u in [0, width] and v in [0, height]; u depends on (x, z) only, v on (y, z),
  // so both are tabulated once per pair (65k divisions each instead of 16.7M per 256^3 grid) and
  // a voxel is inside when both entries are. For a block of voxels at one z the same separation
  // holds: some (x, y) of the block is inside iff some x passes u and some y passes v, so the
  // tables are OR-ed over each block's x (y) first and the mask over its z last.
  const auto nz = static_cast<int64_t>(in_depth.size());
  const int64_t bx = grid_dims_[0] / block, by = grid_dims_[1] / block, bz = grid_dims_[2] / block;
  // inside[(i / block) * nz + j] |= (f * camera[i] / p_z(j) + c within [0, extent]) for axis a.
  auto tabulate = [&](int a, double f, double c, int extent) {
    std::vector<uint8_t> inside(static_cast<size_t>(grid_dims_[a] / block * nz), 0);
    for (int64_t i = 0; i < grid_dims_[a]; ++i) {
      const double fp = f * camera[a][i];
      uint8_t* row = inside.data() + (i / block) * nz;
      for (int64_t j = 0; j < nz; ++j) {
        const double t = fp / camera[2][in_depth[j]] + c;
        row[j] |= static_cast<uint8_t>(!(t < 0 || t > extent));
      }
    }
    return inside;
  };
  const std::vector<uint8_t> u_inside = tabulate(0, k.fx, k.cx, k.width), v_inside = tabulate(1, k.fy, k.cy, k.height);
  std::vector<uint8_t> mask(static_cast<size_t>(bx * by * bz), 0);
  for (int64_t x = 0; x < bx; ++x) {
    const uint8_t* ux = u_inside.data() + x * nz;
    for (int64_t y = 0; y < by; ++y) {
      const uint8_t* vy = v_inside.data() + y * nz;
      uint8_t* row = mask.data() + (x * by + y) * bz;
      for (int64_t i = 0; i < nz; ++i) row[in_depth[i] / block] |= ux[i] & vy[i];
    }
  }
  return mask;
}

std::vector<BackprojectedPixel> backproject_depth(const FrustumGrid& grid, const float* depth, int width,
                                                  int height) {
  const Intrinsics& k = grid.options().intrinsics;
  P3D_CHECK_INPUT(width == k.width && height == k.height, "back-projection: depth map is ", width, "x", height,
                  " but the grid's intrinsics are for ", k.width, "x", k.height);
  std::vector<BackprojectedPixel> out;
  out.reserve(static_cast<size_t>(width) * height);
  for (int v = 0; v < height; ++v) {
    for (int u = 0; u < width; ++u) {
      const float d = depth[static_cast<size_t>(v) * width + u];
      if (!(d > 0) || !std::isfinite(d)) continue;
      BackprojectedPixel px;
      px.u = u;
      px.v = v;
      px.camera = k.unproject(u, v, d);
      px.voxel = grid.voxel_of(px.camera);
      out.push_back(px);
    }
  }
  return out;
}

}  // namespace p3d::geometry
