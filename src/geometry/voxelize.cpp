// SPDX-License-Identifier: MIT
#include "geometry/voxelize.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>

#include "core/error.h"

namespace p3d::geometry {
namespace {

using V = std::array<double, 3>;
V sub(const V& a, const V& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
double dot(const V& a, const V& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
V lerp3(const V& a, const V& b, const V& c, double u, double v, double w) {
  return {u * a[0] + v * b[0] + w * c[0], u * a[1] + v * b[1] + w * c[1], u * a[2] + v * b[2] + w * c[2]};
}

// Barycentric weights (u, v, w) of the point of triangle abc nearest to p, by the Voronoi regions
// of its vertices, edges and face.
V closest_barycentric(const V& p, const V& a, const V& b, const V& c) {
  const V ab = sub(b, a), ac = sub(c, a), ap = sub(p, a);
  const double d1 = dot(ab, ap), d2 = dot(ac, ap);
  if (d1 <= 0 && d2 <= 0) return {1, 0, 0};
  const V bp = sub(p, b);
  const double d3 = dot(ab, bp), d4 = dot(ac, bp);
  if (d3 >= 0 && d4 <= d3) return {0, 1, 0};
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) {
    const double t = d1 / (d1 - d3);
    return {1 - t, t, 0};
  }
  const V cp = sub(p, c);
  const double d5 = dot(ab, cp), d6 = dot(ac, cp);
  if (d6 >= 0 && d5 <= d6) return {0, 0, 1};
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) {
    const double t = d2 / (d2 - d6);
    return {1 - t, 0, t};
  }
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) {
    const double t = (d4 - d3) / ((d4 - d3) + (d5 - d6));
    return {0, 1 - t, t};
  }
  const double denom = va + vb + vc;
  if (!(std::abs(denom) > 0)) return {1, 0, 0};  // degenerate triangle: nearest corner is as good
  const double v = vb / denom, w = vc / denom;
  return {1 - v - w, v, w};
}

struct Tri {
  // Corners in grid coordinates, and their barycentric coordinates in the original triangle.
  std::array<V, 3> p;
  std::array<V, 3> bary;
};

// The distances and labels of the voxels x in [x_lo, x_hi] of every face of `mesh` (corners `g` in
// grid coordinates), triangles split until no edge is longer than 2 voxels.
template <class SetLabels>
void voxelize_slab(const io::Mesh& mesh, const std::vector<V>& g, const std::array<int64_t, 3>& dims, double band,
                   int64_t x_lo, int64_t x_hi, std::vector<Tri>& stack, const SetLabels& set_labels,
                   VoxelizedMesh& out) {
  const double grid_lo[3] = {static_cast<double>(x_lo), 0, 0};
  const double grid_hi[3] = {static_cast<double>(x_hi), static_cast<double>(dims[1] - 1),
                             static_cast<double>(dims[2] - 1)};
  for (const auto& face : mesh.faces) {
    stack.push_back({{g[face[0]], g[face[1]], g[face[2]]}, {V{1, 0, 0}, V{0, 1, 0}, V{0, 0, 1}}});
    while (!stack.empty()) {
      const Tri t = stack.back();
      stack.pop_back();
      double lo[3], hi[3];
      bool outside = false;
      for (int a = 0; a < 3; ++a) {
        lo[a] = std::min({t.p[0][a], t.p[1][a], t.p[2][a]}) - band;
        hi[a] = std::max({t.p[0][a], t.p[1][a], t.p[2][a]}) + band;
        outside = outside || hi[a] < grid_lo[a] || lo[a] > grid_hi[a];
      }
      if (outside) continue;  // nothing of the slab within the band
      double longest = 0;
      int split = 0;
      for (int k = 0; k < 3; ++k) {
        const V e = sub(t.p[(k + 1) % 3], t.p[k]);
        const double len = dot(e, e);
        if (len > longest) {
          longest = len;
          split = k;
        }
      }
      if (longest > 4.0) {  // edge longer than 2 voxels: split it at its midpoint
        const int a = split, b = (split + 1) % 3, c = (split + 2) % 3;
        const V m = lerp3(t.p[a], t.p[b], t.p[c], 0.5, 0.5, 0);
        const V mb = lerp3(t.bary[a], t.bary[b], t.bary[c], 0.5, 0.5, 0);
        Tri t1 = t, t2 = t;
        t1.p[b] = m;
        t1.bary[b] = mb;
        t2.p[a] = m;
        t2.bary[a] = mb;
        stack.push_back(t1);
        stack.push_back(t2);
        continue;
      }
      int64_t b0[3], b1[3];
      for (int a = 0; a < 3; ++a) {
        b0[a] = std::max<int64_t>(static_cast<int64_t>(grid_lo[a]), static_cast<int64_t>(std::ceil(lo[a])));
        b1[a] = std::min<int64_t>(static_cast<int64_t>(grid_hi[a]), static_cast<int64_t>(std::floor(hi[a])));
      }
      for (int64_t x = b0[0]; x <= b1[0]; ++x)
        for (int64_t y = b0[1]; y <= b1[1]; ++y)
          for (int64_t z = b0[2]; z <= b1[2]; ++z) {
            const V p{static_cast<double>(x), static_cast<double>(y), static_cast<double>(z)};
            const V w = closest_barycentric(p, t.p[0], t.p[1], t.p[2]);
            const V q = lerp3(t.p[0], t.p[1], t.p[2], w[0], w[1], w[2]);
            const V d = sub(p, q);
            const double dist = std::sqrt(dot(d, d));
            const size_t f = static_cast<size_t>((x * dims[1] + y) * dims[2] + z);
            if (dist >= out.distance[f]) continue;
            out.distance[f] = static_cast<float>(dist);
            // Barycentrics of the nearest point in the original triangle pick the vertex.
            const V ob = lerp3(t.bary[0], t.bary[1], t.bary[2], w[0], w[1], w[2]);
            const int k = ob[0] >= ob[1] && ob[0] >= ob[2] ? 0 : (ob[1] >= ob[2] ? 1 : 2);
            set_labels(f, static_cast<size_t>(face[k]));
          }
    }
  }
}

}  // namespace

VoxelizedMesh voxelize_mesh(const io::Mesh& mesh, const FrustumGrid& grid, double band) {
  mesh.validate("voxelize_mesh");
  P3D_CHECK_INPUT(band > 0, "voxelize_mesh: band must be > 0, got ", band);
  const auto& dims = grid.grid_dims();
  const size_t n = static_cast<size_t>(grid.num_voxels());
  VoxelizedMesh out;
  out.distance.assign(n, static_cast<float>(band));
  out.semantic.assign(n, 0);
  out.instance.assign(n, 0);
  const bool labelled = !mesh.semantic.empty();
  const bool has_instance = !mesh.instance.empty();
  std::vector<V> g(mesh.positions.size());
  for (size_t i = 0; i < g.size(); ++i)
    g[i] = grid.camera_to_grid({mesh.positions[i][0], mesh.positions[i][1], mesh.positions[i][2]});
  auto set_labels = [&](size_t voxel, size_t vertex) {
    out.semantic[voxel] = labelled ? mesh.semantic[vertex] : 0;
    out.instance[voxel] = has_instance ? mesh.instance[vertex] : 0;
  };

  if (mesh.faces.empty()) {
    for (size_t i = 0; i < g.size(); ++i) {
      const Index3 v{std::llround(g[i][0]), std::llround(g[i][1]), std::llround(g[i][2])};
      if (!grid.in_bounds(v)) continue;
      const size_t f = static_cast<size_t>(grid.flat_index(v));
      out.distance[f] = 0;
      set_labels(f, i);
    }
    return out;
  }

  // The grid is cut into slabs along x, dealt round-robin to the threads (a scene fills the
  // frustum unevenly); each slab sees every triangle near it, in face order, and keeps its own
  // voxels, so the result is the sequential one whatever the thread count.
  const int64_t slab = 8;
  const int64_t num_slabs = (dims[0] + slab - 1) / slab;
  const int64_t threads = std::max<int64_t>(1, std::min<int64_t>(at::get_num_threads(), num_slabs));
  at::parallel_for(0, threads, 1, [&](int64_t t0, int64_t t1) {
    std::vector<Tri> stack;
    for (int64_t t = t0; t < t1; ++t)
      for (int64_t s = t; s < num_slabs; s += threads)
        voxelize_slab(mesh, g, dims, band, s * slab, std::min(dims[0], (s + 1) * slab) - 1, stack, set_labels, out);
  });
  return out;
}

}  // namespace p3d::geometry
