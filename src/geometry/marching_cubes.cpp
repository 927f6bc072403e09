// SPDX-License-Identifier: MIT
#include "geometry/marching_cubes.h"

#include <algorithm>
#include <stdexcept>
#include <vector>

#include "core/error.h"

namespace p3d::geometry {
namespace {

struct CaseTable {
  std::array<std::array<int, 2>, 12> edge_corners{};
  std::array<std::array<int, 8>, 8> edge_of{};  // corner pair -> edge id, -1 if none
  std::array<std::vector<MarchingCubesLoop>, 256> loops;
  std::array<std::array<int, 2>, 12> edge_faces{};  // the two cube faces of each edge

  CaseTable() {
    for (auto& row : edge_of) row.fill(-1);
    int e = 0;
    for (int ax = 0; ax < 3; ++ax)
      for (int c = 0; c < 8; ++c)
        if (!(c >> ax & 1)) {
          const int d = c | (1 << ax);
          edge_corners[e] = {c, d};
          edge_of[c][d] = edge_of[d][c] = e;
          ++e;
        }
    // Faces: axis ax, side s; corners counter-clockwise around the outward normal. With u, v the
    // next two axes cyclically, (u, v, ax) is right-handed, so (0,0) (1,0) (1,1) (0,1) in (u, v)
    // runs counter-clockwise around +ax; the side s = 0 (normal -ax) takes the reverse order.
    std::array<std::array<int, 4>, 6> faces{};
    for (int ax = 0; ax < 3; ++ax)
      for (int s = 0; s < 2; ++s) {
        const int u = (ax + 1) % 3, v = (ax + 2) % 3;
        const int uv[4][2] = {{0, 0}, {1, 0}, {1, 1}, {0, 1}};
        std::array<int, 4> f{};
        for (int k = 0; k < 4; ++k) f[k] = (s << ax) | (uv[k][0] << u) | (uv[k][1] << v);
        if (s == 0) std::swap(f[1], f[3]);
        faces[ax * 2 + s] = f;
      }
    std::array<int, 12> nfaces{};
    for (int f = 0; f < 6; ++f)
      for (int k = 0; k < 4; ++k) {
        const int e = edge_of[faces[f][k]][faces[f][(k + 1) % 4]];
        edge_faces[e][nfaces[e]++] = f;
      }
    for (int mask = 0; mask < 256; ++mask) {
      auto inside = [&](int c) { return (mask >> c & 1) != 0; };
      // next[a] = b: the surface boundary runs from the crossing on edge a to the one on edge b.
      std::array<int, 12> next;
      next.fill(-1);
      for (const auto& f : faces) {
        for (int k = 0; k < 4; ++k) {
          const int a = f[k], b = f[(k + 1) % 4];
          if (inside(a) || !inside(b)) continue;  // not an outside -> inside crossing
          // Walk on to the next inside -> outside crossing: the segment cuts off this inside run,
          // keeping outside on its left seen from outside the cube (normals point outwards).
          for (int j = 1; j < 4; ++j) {
            const int c = f[(k + j) % 4], d = f[(k + j + 1) % 4];
            if (inside(c) && !inside(d)) {
              next[edge_of[a][b]] = edge_of[c][d];
              break;
            }
          }
        }
      }
      std::array<bool, 12> used{};
      for (int start = 0; start < 12; ++start) {
        if (next[start] < 0 || used[start]) continue;
        std::vector<int> loop;
        for (int cur = start; !used[cur]; cur = next[cur]) {
          if (next[cur] < 0) throw std::logic_error("marching cubes: open loop in the generated table");
          used[cur] = true;
          loop.push_back(cur);
        }
        MarchingCubesLoop l;
        const int m = static_cast<int>(loop.size());
        int apex = -1;
        for (int j = 0; j < m && apex < 0 && m > 3; ++j) {
          bool ok = true;
          for (int k = 2; k + 1 < m && ok; ++k) {
            const int other = loop[(j + k) % m];
            for (int fa : edge_faces[loop[j]])
              for (int fb : edge_faces[other]) ok = ok && fa != fb;
          }
          if (ok) apex = j;
        }
        l.centre = m > 3 && apex < 0;
        for (int k = 0; k < m; ++k) l.edges.push_back(static_cast<int8_t>(loop[(std::max(apex, 0) + k) % m]));
        loops[mask].push_back(std::move(l));
      }
    }
  }
};

const CaseTable& table() {
  static const CaseTable t;
  return t;
}

}  // namespace

const std::vector<MarchingCubesLoop>& marching_cubes_case(int mask) { return table().loops.at(mask); }
std::array<int, 2> marching_cubes_edge_corners(int edge) { return table().edge_corners.at(edge); }

io::Mesh marching_cubes(const float* values, const std::array<int64_t, 3>& dims, float iso) {
  const CaseTable& t = table();
  const int64_t nx = dims[0], ny = dims[1], nz = dims[2];
  P3D_CHECK_INPUT(nx > 0 && ny > 0 && nz > 0, "marching cubes: empty volume");
  io::Mesh mesh;
  if (nx < 2 || ny < 2 || nz < 2) return mesh;
  const int64_t plane = ny * nz;
  auto at = [&](int64_t x, int64_t y, int64_t z) { return values[(x * ny + y) * nz + z]; };
  // Vertex ids of the grid edges touching the current slab x .. x+1: y- and z-edges of the two
  // planes, x-edges between them. -1 = not created yet.
  std::vector<int32_t> plane_edges[2][2];
  for (auto& p : plane_edges)
    for (auto& a : p) a.assign(static_cast<size_t>(plane), -1);
  std::vector<int32_t> x_edges(static_cast<size_t>(plane), -1);

  auto vertex = [&](int64_t x, int64_t y, int64_t z, int axis, int32_t& slot) {
    if (slot >= 0) return slot;
    const float v0 = at(x, y, z);
    const float v1 = at(x + (axis == 0), y + (axis == 1), z + (axis == 2));
    const float s = (iso - v0) / (v1 - v0);
    std::array<float, 3> p{static_cast<float>(x), static_cast<float>(y), static_cast<float>(z)};
    p[axis] += s;
    slot = static_cast<int32_t>(mesh.positions.size());
    mesh.positions.push_back(p);
    return slot;
  };

  for (int64_t x = 0; x + 1 < nx; ++x) {
    std::fill(x_edges.begin(), x_edges.end(), -1);
    for (int64_t y = 0; y + 1 < ny; ++y)
      for (int64_t z = 0; z + 1 < nz; ++z) {
        int mask = 0;
        for (int c = 0; c < 8; ++c)
          if (at(x + (c & 1), y + (c >> 1 & 1), z + (c >> 2 & 1)) < iso) mask |= 1 << c;
        if (mask == 0 || mask == 255) continue;
        int32_t ids[12];
        bool have[12] = {};
        auto id_of = [&](int e) {
          if (!have[e]) {
            const int a = t.edge_corners[e][0], b = t.edge_corners[e][1];
            const int axis = (a ^ b) == 1 ? 0 : (a ^ b) == 2 ? 1 : 2;
            const int64_t gx = x + (a & 1), gy = y + (a >> 1 & 1), gz = z + (a >> 2 & 1);
            int32_t& slot = axis == 0 ? x_edges[static_cast<size_t>(gy * nz + gz)]
                                      : plane_edges[a & 1][axis - 1][static_cast<size_t>(gy * nz + gz)];
            ids[e] = vertex(gx, gy, gz, axis, slot);
            have[e] = true;
          }
          return ids[e];
        };
        for (const MarchingCubesLoop& loop : t.loops[mask]) {
          const size_t m = loop.edges.size();
          if (!loop.centre) {
            const int32_t apex = id_of(loop.edges[0]);
            for (size_t i = 1; i + 1 < m; ++i) mesh.faces.push_back({apex, id_of(loop.edges[i]), id_of(loop.edges[i + 1])});
            continue;
          }
          std::array<float, 3> c{0, 0, 0};
          for (const int8_t e : loop.edges) {
            const auto& p = mesh.positions[static_cast<size_t>(id_of(e))];
            for (int k = 0; k < 3; ++k) c[k] += p[k] / static_cast<float>(m);
          }
          const int32_t centre = static_cast<int32_t>(mesh.positions.size());
          mesh.positions.push_back(c);
          for (size_t i = 0; i < m; ++i)
            mesh.faces.push_back({centre, id_of(loop.edges[i]), id_of(loop.edges[(i + 1) % m])});
        }
      }
    // Plane x + 1 becomes plane x of the next slab.
    for (int a = 0; a < 2; ++a) {
      std::swap(plane_edges[0][a], plane_edges[1][a]);
      std::fill(plane_edges[1][a].begin(), plane_edges[1][a].end(), -1);
    }
  }
  return mesh;
}

}  // namespace p3d::geometry
