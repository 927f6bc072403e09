// SPDX-License-Identifier: MIT
#include "geometry/panoptic_mesh.h"

#include <cmath>
#include <limits>

#include "core/error.h"
#include "core/labels.h"
#include "geometry/marching_cubes.h"
#include "io/ply.h"

namespace p3d::geometry {

int64_t nearest_labelled_voxel(const int32_t* labels, const std::array<int64_t, 3>& dims, const Vec3& p,
                               int max_radius) {
  std::array<int64_t, 3> c{};
  for (int a = 0; a < 3; ++a) c[a] = static_cast<int64_t>(std::llround(p[a]));
  int64_t best = -1;
  double best_d2 = std::numeric_limits<double>::infinity();
  for (int r = 0; r <= max_radius; ++r) {
    // |p - c|_inf <= 0.5, so every voxel of ring r is at least r - 0.5 away from p.
    if (best >= 0 && (r - 0.5) * (r - 0.5) >= best_d2) break;
    for (int64_t x = c[0] - r; x <= c[0] + r; ++x) {
      if (x < 0 || x >= dims[0]) continue;
      for (int64_t y = c[1] - r; y <= c[1] + r; ++y) {
        if (y < 0 || y >= dims[1]) continue;
        const bool x_or_y_on_ring = std::abs(x - c[0]) == r || std::abs(y - c[1]) == r;
        for (int64_t z = c[2] - r; z <= c[2] + r; z += (x_or_y_on_ring || r == 0) ? 1 : 2 * r) {
          if (z < 0 || z >= dims[2]) continue;
          const int64_t f = (x * dims[1] + y) * dims[2] + z;
          if (labels[f] == 0) continue;
          const double dx = x - p[0], dy = y - p[1], dz = z - p[2];
          const double d2 = dx * dx + dy * dy + dz * dz;
          if (d2 < best_d2) {
            best_d2 = d2;
            best = f;
          }
        }
      }
    }
  }
  return best;
}

void color_mesh(io::Mesh& mesh, MeshColoring coloring) {
  const size_t n = mesh.positions.size();
  P3D_CHECK_INPUT(mesh.semantic.size() == n && mesh.instance.size() == n,
                  "color_mesh: the mesh needs semantic and instance labels per vertex");
  mesh.colors.resize(n);
  for (size_t i = 0; i < n; ++i) {
    const int32_t c = mesh.semantic[i], id = mesh.instance[i];
    switch (coloring) {
      case MeshColoring::kSemantic: mesh.colors[i] = class_color(c); break;
      case MeshColoring::kInstance: mesh.colors[i] = instance_color(id); break;
      case MeshColoring::kPanoptic: mesh.colors[i] = (is_thing_class(c) && id != 0) ? instance_color(id) : class_color(c); break;
    }
  }
}

io::Mesh extract_panoptic_mesh(const float* distance, const int32_t* semantic, const int32_t* instance,
                               const FrustumGrid& grid, const PanopticMeshOptions& options) {
  const auto& dims = grid.grid_dims();
  io::Mesh mesh = marching_cubes(distance, dims, static_cast<float>(options.iso_level));
  const size_t n = mesh.positions.size();
  mesh.semantic.assign(n, 0);
  mesh.instance.assign(n, 0);
  for (size_t i = 0; i < n; ++i) {
    const auto& g = mesh.positions[i];
    const Vec3 gp{g[0], g[1], g[2]};
    const int64_t v = nearest_labelled_voxel(semantic, dims, gp, options.label_radius);
    if (v >= 0) {
      mesh.semantic[i] = semantic[v];
      mesh.instance[i] = instance[v];
    }
    const Vec3 p = grid.grid_to_camera(gp);
    mesh.positions[i] = {static_cast<float>(p[0]), static_cast<float>(p[1]), static_cast<float>(p[2])};
  }
  color_mesh(mesh, MeshColoring::kPanoptic);
  return mesh;
}

void transform_mesh(io::Mesh& mesh, const Mat4& m) {
  for (auto& p : mesh.positions) {
    const double x = p[0], y = p[1], z = p[2];
    const double w = m[12] * x + m[13] * y + m[14] * z + m[15];
    for (int r = 0; r < 3; ++r)
      p[r] = static_cast<float>((m[r * 4] * x + m[r * 4 + 1] * y + m[r * 4 + 2] * z + m[r * 4 + 3]) / w);
  }
  mesh.normals.clear();
}

std::array<std::string, 3> write_panoptic_meshes(const std::string& prefix, const io::Mesh& mesh) {
  const std::array<std::string, 3> paths{prefix + "_semantic.ply", prefix + "_instance.ply", prefix + "_panoptic.ply"};
  const MeshColoring colorings[3] = {MeshColoring::kSemantic, MeshColoring::kInstance, MeshColoring::kPanoptic};
  io::Mesh m = mesh;
  for (int k = 0; k < 3; ++k) {
    color_mesh(m, colorings[k]);
    io::write_ply(paths[k], m);
  }
  return paths;
}

}  // namespace p3d::geometry
