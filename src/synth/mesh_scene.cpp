// SPDX-License-Identifier: MIT
#include "synth/mesh_scene.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <thread>
#include <cstdio>

#include "core/error.h"
#include "core/labels.h"
#include "synth/vec3f.h"
#include <map>
#include <mutex>
#include <string>

namespace p3d::synth {
namespace {

using namespace vec3f;
using geometry::Vec3;

inline Vec3 dsub(const Vec3& a, const Vec3& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
inline double ddot(const Vec3& a, const Vec3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
inline Vec3 dcross(const Vec3& a, const Vec3& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}

// Moller-Trumbore; returns t (or +inf) and barycentrics.
inline float ray_triangle(const F3& o, const F3& d, const F3& v0, const F3& v1, const F3& v2, float* b1,
                          float* b2) {
  const F3 e1 = sub(v1, v0), e2 = sub(v2, v0);
  const F3 p = cross(d, e2);
  const float det = dot(e1, p);
  if (std::abs(det) < 1e-12f) return std::numeric_limits<float>::infinity();
  const float inv = 1.0f / det;
  const F3 s = sub(o, v0);
  const float u = dot(s, p) * inv;
  if (u < 0.0f || u > 1.0f) return std::numeric_limits<float>::infinity();
  const F3 q = cross(s, e1);
  const float v = dot(d, q) * inv;
  if (v < 0.0f || u + v > 1.0f) return std::numeric_limits<float>::infinity();
  *b1 = u;
  *b2 = v;
  return dot(e2, q) * inv;
}

inline bool ray_box(const F3& o, const F3& inv_d, const F3& lo, const F3& hi, float t_min, float t_max) {
  for (int a = 0; a < 3; ++a) {
    float t0 = (lo[a] - o[a]) * inv_d[a], t1 = (hi[a] - o[a]) * inv_d[a];
    if (t0 > t1) std::swap(t0, t1);
    t_min = std::max(t_min, t0);
    t_max = std::min(t_max, t1);
    if (t_min > t_max) return false;
  }
  return true;
}

float srgb_to_linear(uint8_t v) {
  static const std::array<float, 256> table = [] {
    std::array<float, 256> t{};
    for (int i = 0; i < 256; ++i) t[static_cast<size_t>(i)] = std::pow(i / 255.0f, 2.2f);
    return t;
  }();
  return table[v];
}

float hash01(int64_t a, int64_t b) {
  uint64_t h = static_cast<uint64_t>(a) * 0x9E3779B97F4A7C15ull ^ (static_cast<uint64_t>(b) + 0x632BE59BD9B4E019ull);
  h ^= h >> 31;
  h *= 0xBF58476D1CE4E5B9ull;
  h ^= h >> 29;
  return static_cast<float>(h & 0xFFFFFF) / static_cast<float>(0xFFFFFF);
}

// Procedural patterns (multiplicative, around 1).
float pattern(int kind, float scale, const F3& p, const F3& n) {
  if (kind == 1 || kind == 2) {  // floors (xz plane)
    const float x = p[0] / scale, z = p[2] / scale;
    if (kind == 1) {  // planks: 1 x 6 cells, staggered
      const float zs = z * 6.0f;
      const int64_t row = static_cast<int64_t>(std::floor(zs));
      const float xs = x + 0.37f * static_cast<float>(row);
      const int64_t col = static_cast<int64_t>(std::floor(xs));
      const bool seam = zs - std::floor(zs) < 0.04f || xs - std::floor(xs) < 0.006f;
      const float grain = 0.93f + 0.07f * std::sin(60.0f * z + 4.0f * std::sin(3.0f * x + row));
      return seam ? 0.55f : (0.8f + 0.35f * hash01(row, col)) * grain;
    }
    const bool grout = x - std::floor(x) < 0.03f || z - std::floor(z) < 0.03f;
    return grout ? 0.7f : 0.92f + 0.12f * hash01(static_cast<int64_t>(std::floor(x)), static_cast<int64_t>(std::floor(z)));
  }
  if (kind == 3) {  // plaster: faint low-frequency mottling
    const float u = std::abs(n[0]) > std::abs(n[2]) ? p[2] : p[0];
    return 0.96f + 0.04f * std::sin(7.0f * u + 3.0f * std::sin(5.0f * p[1])) * std::sin(3.0f * p[1] + u);
  }
  return 1.0f;
}

}  // namespace

int32_t TriangleScene::add_material(const SceneMaterial& m) {
  materials.push_back(m);
  return static_cast<int32_t>(materials.size() - 1);
}

void TriangleScene::add_triangle(const F3& a, const F3& b, const F3& c, int32_t material_id, int32_t semantic_id,
                                 uint32_t instance_id, const std::array<float, 2>& ua,
                                 const std::array<float, 2>& ub, const std::array<float, 2>& uc) {
  vertices.push_back(a);
  vertices.push_back(b);
  vertices.push_back(c);
  uvs.push_back(ua);
  uvs.push_back(ub);
  uvs.push_back(uc);
  material.push_back(material_id);
  semantic.push_back(semantic_id);
  instance.push_back(instance_id);
}

void parallel_for(int64_t n, int threads, const std::function<void(int64_t, int64_t)>& fn) {
  threads = static_cast<int>(std::max<int64_t>(1, std::min<int64_t>(threads, n)));
  if (threads <= 1) {
    if (n > 0) fn(0, n);
    return;
  }
  std::vector<std::thread> pool;
  for (int t = 0; t < threads; ++t) pool.emplace_back(fn, n * t / threads, n * (t + 1) / threads);
  for (auto& th : pool) th.join();
}

TriangleBvh::TriangleBvh(const TriangleScene& scene) : scene_(&scene) {
  const int32_t n = static_cast<int32_t>(scene.num_triangles());
  order_.resize(static_cast<size_t>(n));
  std::vector<F3> centroid(static_cast<size_t>(n)), lo(static_cast<size_t>(n)), hi(static_cast<size_t>(n));
  for (int32_t i = 0; i < n; ++i) {
    order_[static_cast<size_t>(i)] = i;
    const F3* v = &scene.vertices[static_cast<size_t>(i) * 3];
    for (int a = 0; a < 3; ++a) {
      lo[i][a] = std::min({v[0][a], v[1][a], v[2][a]});
      hi[i][a] = std::max({v[0][a], v[1][a], v[2][a]});
      centroid[i][a] = (v[0][a] + v[1][a] + v[2][a]) / 3.0f;
    }
  }
  nodes_.reserve(static_cast<size_t>(2 * std::max(1, n / 2) + 1));
  struct Task {
    int32_t node, first, count;
  };
  nodes_.push_back({});
  std::vector<Task> stack{{0, 0, n}};
  while (!stack.empty()) {
    const Task t = stack.back();
    stack.pop_back();
    Node node;
    node.lo = {std::numeric_limits<float>::max(), std::numeric_limits<float>::max(), std::numeric_limits<float>::max()};
    node.hi = {-node.lo[0], -node.lo[1], -node.lo[2]};
    F3 clo = node.lo, chi = node.hi;
    for (int32_t k = t.first; k < t.first + t.count; ++k) {
      const size_t i = static_cast<size_t>(order_[static_cast<size_t>(k)]);
      for (int a = 0; a < 3; ++a) {
        node.lo[a] = std::min(node.lo[a], lo[i][a]);
        node.hi[a] = std::max(node.hi[a], hi[i][a]);
        clo[a] = std::min(clo[a], centroid[i][a]);
        chi[a] = std::max(chi[a], centroid[i][a]);
      }
    }
    if (t.count <= 4) {
      node.first = t.first;
      node.count = t.count;
      nodes_[static_cast<size_t>(t.node)] = node;
      continue;
    }
    int axis = 0;
    for (int a = 1; a < 3; ++a)
      if (chi[a] - clo[a] > chi[axis] - clo[axis]) axis = a;
    const int32_t mid = t.first + t.count / 2;
    std::nth_element(order_.begin() + t.first, order_.begin() + mid, order_.begin() + t.first + t.count,
                     [&](int32_t a, int32_t b) {
                       const float ca = centroid[static_cast<size_t>(a)][axis];
                       const float cb = centroid[static_cast<size_t>(b)][axis];
                       return ca < cb || (ca == cb && a < b);
                     });
    node.left = static_cast<int32_t>(nodes_.size());
    node.right = node.left + 1;
    nodes_.push_back({});
    nodes_.push_back({});
    nodes_[static_cast<size_t>(t.node)] = node;
    stack.push_back({node.left, t.first, mid - t.first});
    stack.push_back({node.right, mid, t.first + t.count - mid});
  }
}

template <bool kAnyHit>
TriangleHit TriangleBvh::traverse(const F3& o, const F3& d, float t_min, float t_max) const {
  TriangleHit best;
  best.t = t_max;
  if (nodes_.empty() || scene_->num_triangles() == 0) return best;
  const F3 inv{1.0f / d[0], 1.0f / d[1], 1.0f / d[2]};
  int32_t stack[128];
  int sp = 0;
  stack[sp++] = 0;
  while (sp > 0) {
    const Node& node = nodes_[static_cast<size_t>(stack[--sp])];
    if (!ray_box(o, inv, node.lo, node.hi, t_min, best.t)) continue;
    if (node.left < 0) {
      for (int32_t k = node.first; k < node.first + node.count; ++k) {
        const int32_t tri = order_[static_cast<size_t>(k)];
        const F3* v = &scene_->vertices[static_cast<size_t>(tri) * 3];
        float b1 = 0, b2 = 0;
        const float t = ray_triangle(o, d, v[0], v[1], v[2], &b1, &b2);
        if (t > t_min && (t < best.t || (t == best.t && best.triangle >= 0 && tri < best.triangle))) {
          best.t = t;
          best.triangle = tri;
          best.b1 = b1;
          best.b2 = b2;
          if (kAnyHit) return best;
        }
      }
    } else {
      stack[sp++] = node.left;
      stack[sp++] = node.right;
    }
  }
  return best;
}

TriangleHit TriangleBvh::intersect(const F3& origin, const F3& dir, float t_min, float t_max) const {
  return traverse<false>(origin, dir, t_min, t_max);
}

bool TriangleBvh::occluded(const F3& origin, const F3& dir, float t_min, float t_max) const {
  return traverse<true>(origin, dir, t_min, t_max).triangle >= 0;
}

std::array<float, 3> surface_albedo(const TriangleScene& scene, const TriangleHit& h, const std::array<float, 3>& x,
                                    const std::array<float, 3>& n) {
  const size_t tri = static_cast<size_t>(h.triangle);
  const SceneMaterial& mat = scene.materials[static_cast<size_t>(scene.material[tri])];
  std::array<float, 3> albedo = mat.albedo;
  if (mat.texture && !mat.texture->empty()) {
    const auto* uv = &scene.uvs[tri * 3];
    const float b0 = 1.0f - h.b1 - h.b2;
    const float tu = b0 * uv[0][0] + h.b1 * uv[1][0] + h.b2 * uv[2][0];
    const float tvv = b0 * uv[0][1] + h.b1 * uv[1][1] + h.b2 * uv[2][1];
    const io::Image8& img = *mat.texture;
    const float fu = tu - std::floor(tu), fv = 1.0f - (tvv - std::floor(tvv));
    const int px = std::min(img.width - 1, static_cast<int>(fu * img.width));
    const int py = std::min(img.height - 1, std::max(0, static_cast<int>(fv * img.height)));
    for (int c = 0; c < 3; ++c) albedo[c] *= srgb_to_linear(img.at(py, px, c));
  }
  const float pat = pattern(mat.procedural, mat.pattern_scale, x, n);
  for (int c = 0; c < 3; ++c) albedo[c] *= pat;
  return albedo;
}

BoxView render_triangle_view(const TriangleScene& scene, const TriangleBvh& bvh, const geometry::Intrinsics& k,
                             const geometry::Mat4& m, int threads) {
  BoxView view;
  view.rgb = io::Image8(k.width, k.height, 3);
  view.depth = io::ImageF(k.width, k.height, 1);
  view.segmap.assign(static_cast<size_t>(k.width) * k.height * 2, 0);
  const F3 origin{static_cast<float>(m[3]), static_cast<float>(m[7]), static_cast<float>(m[11])};
  parallel_for(k.height, threads, [&](int64_t v0, int64_t v1) {
    for (int64_t v = v0; v < v1; ++v) {
      for (int u = 0; u < k.width; ++u) {
        const double cx = (u - k.cx) / k.fx, cy = (static_cast<double>(v) - k.cy) / k.fy;
        const F3 dir{static_cast<float>(m[0] * cx + m[1] * cy + m[2]), static_cast<float>(m[4] * cx + m[5] * cy + m[6]),
                     static_cast<float>(m[8] * cx + m[9] * cy + m[10])};
        const TriangleHit h = bvh.intersect(origin, dir, 1e-4f, 1e4f);
        const size_t p = static_cast<size_t>(v) * k.width + u;
        if (h.triangle < 0) continue;
        const size_t tri = static_cast<size_t>(h.triangle);
        // dir has camera z = 1, so t is the z-depth.
        view.depth.data[p] = h.t;
        view.segmap[p * 2] = static_cast<uint32_t>(scene.semantic[tri]);
        view.segmap[p * 2 + 1] = scene.instance[tri];
        const F3* tv = &scene.vertices[tri * 3];
        F3 n = cross(sub(tv[1], tv[0]), sub(tv[2], tv[0]));
        const float nl = std::sqrt(dot(n, n));
        n = nl > 0 ? F3{n[0] / nl, n[1] / nl, n[2] / nl} : F3{0, 1, 0};
        if (dot(n, dir) > 0) n = {-n[0], -n[1], -n[2]};
        const F3 x{origin[0] + h.t * dir[0], origin[1] + h.t * dir[1], origin[2] + h.t * dir[2]};
        const std::array<float, 3> albedo = surface_albedo(scene, h, x, n);
        const F3 to_light = sub(scene.light_position, x);
        const float dist = std::sqrt(dot(to_light, to_light));
        const float ndotl = std::max(0.0f, dot(n, to_light) / dist);
        float direct = 0;
        if (ndotl > 0) {
          const F3 lifted{x[0] + 1e-3f * n[0], x[1] + 1e-3f * n[1], x[2] + 1e-3f * n[2]};
          const bool shadow = bvh.occluded(lifted, to_light, 1e-4f, 0.999f);
          direct = shadow ? 0.0f : scene.light_intensity * ndotl / (1.0f + 0.06f * dist * dist);
        }
        // Hemisphere ambient: surfaces facing up get more bounce light from the ceiling/walls.
        const float ambient = scene.ambient * (0.75f + 0.25f * n[1]);
        for (int c = 0; c < 3; ++c) {
          const float lin = std::clamp(albedo[c] * (ambient + direct * scene.light_tint[c]), 0.0f, 1.0f);
          view.rgb.at(static_cast<int>(v), u, c) = static_cast<uint8_t>(std::lround(255.0 * std::pow(lin, 1.0 / 2.2)));
        }
      }
    }
  });
  return view;
}

double point_triangle_distance(const Vec3& p, const Vec3& a, const Vec3& b, const Vec3& c) {
  // Closest point on triangle by Voronoi regions (Ericson, Real-Time Collision Detection 5.1.5).
  const Vec3 ab = dsub(b, a), ac = dsub(c, a), ap = dsub(p, a);
  auto dist_to = [&](const Vec3& q) {
    const Vec3 d = dsub(p, q);
    return std::sqrt(ddot(d, d));
  };
  // A triangle with two coincident corners (catalog models have some) has no area: the edge
  // regions below would divide 0 by 0 (the squared length of the zero edge) and give NaN.
  const Vec3 n = dcross(ab, ac);
  if (ddot(n, n) == 0) {
    auto seg = [&](const Vec3& s0, const Vec3& s1) {
      const Vec3 e = dsub(s1, s0);
      const double ee = ddot(e, e);
      const double t = ee > 0 ? std::clamp(ddot(dsub(p, s0), e) / ee, 0.0, 1.0) : 0.0;
      return dist_to({s0[0] + t * e[0], s0[1] + t * e[1], s0[2] + t * e[2]});
    };
    return std::min({seg(a, b), seg(b, c), seg(c, a)});
  }
  const double d1 = ddot(ab, ap), d2 = ddot(ac, ap);
  if (d1 <= 0 && d2 <= 0) return dist_to(a);
  const Vec3 bp = dsub(p, b);
  const double d3 = ddot(ab, bp), d4 = ddot(ac, bp);
  if (d3 >= 0 && d4 <= d3) return dist_to(b);
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) {
    const double v = d1 / (d1 - d3);
    return dist_to({a[0] + v * ab[0], a[1] + v * ab[1], a[2] + v * ab[2]});
  }
  const Vec3 cp = dsub(p, c);
  const double d5 = ddot(ab, cp), d6 = ddot(ac, cp);
  if (d6 >= 0 && d5 <= d6) return dist_to(c);
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) {
    const double w = d2 / (d2 - d6);
    return dist_to({a[0] + w * ac[0], a[1] + w * ac[1], a[2] + w * ac[2]});
  }
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) {
    const double w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
    return dist_to({b[0] + w * (c[0] - b[0]), b[1] + w * (c[1] - b[1]), b[2] + w * (c[2] - b[2])});
  }
  const double denom = va + vb + vc;  // = |ab x ac|^2 > 0 here
  const double v = vb / denom, w = vc / denom;
  return dist_to({a[0] + ab[0] * v + ac[0] * w, a[1] + ab[1] * v + ac[1] * w, a[2] + ab[2] * v + ac[2] * w});
}

namespace {

// 1D squared-distance transform (Felzenszwalb & Huttenlocher) with argmin: out[i] =
// min_j (i - j)^2 + f[j] over finite f[j]; arg[i] = that j (-1 when every f is infinite).
void edt_1d(const float* f, int64_t n, float* out, int32_t* arg, std::vector<int32_t>& v, std::vector<double>& z) {
  const float inf = std::numeric_limits<float>::infinity();
  v.resize(static_cast<size_t>(n));
  z.resize(static_cast<size_t>(n) + 1);
  int64_t k = -1;
  for (int64_t q = 0; q < n; ++q) {
    if (!(f[q] < inf)) continue;
    if (k < 0) {
      k = 0;
      v[0] = static_cast<int32_t>(q);
      z[0] = -1e30;
      z[1] = 1e30;
      continue;
    }
    auto meet = [&](int64_t p) {
      return ((f[q] + static_cast<double>(q) * q) - (f[p] + static_cast<double>(p) * p)) / (2.0 * (q - p));
    };
    double s = meet(v[static_cast<size_t>(k)]);
    while (s <= z[static_cast<size_t>(k)]) {  // z[0] = -1e30 stops the loop at k = 0
      --k;
      s = meet(v[static_cast<size_t>(k)]);
    }
    ++k;
    v[static_cast<size_t>(k)] = static_cast<int32_t>(q);
    z[static_cast<size_t>(k)] = s;
    z[static_cast<size_t>(k) + 1] = 1e30;
  }
  if (k < 0) {
    for (int64_t i = 0; i < n; ++i) {
      out[i] = inf;
      arg[i] = -1;
    }
    return;
  }
  int64_t j = 0;
  for (int64_t i = 0; i < n; ++i) {
    while (z[static_cast<size_t>(j) + 1] < static_cast<double>(i)) ++j;
    const int64_t p = v[static_cast<size_t>(j)];
    out[i] = static_cast<float>((i - p) * (i - p)) + f[p];
    arg[i] = static_cast<int32_t>(p);
  }
}

}  // namespace


struct GridMasks {
  std::vector<uint8_t> frustum;  // grid layout
  std::vector<uint8_t> needed;   // grown grid layout
};

std::shared_ptr<const GridMasks> cached_masks(const geometry::FrustumGrid& grid, int64_t M, int threads) {
  static std::mutex mutex;
  static std::map<std::string, std::shared_ptr<const GridMasks>> cache;
  const auto& o = grid.options();
  const auto& k = o.intrinsics;
  std::string key;
  for (double v : {k.fx, k.fy, k.cx, k.cy, static_cast<double>(k.width), static_cast<double>(k.height), o.voxel_size,
                   o.depth_min, o.depth_max, static_cast<double>(o.grid_dims[0]), static_cast<double>(o.grid_dims[1]),
                   static_cast<double>(o.grid_dims[2]), static_cast<double>(o.index_offset[0]),
                   static_cast<double>(o.index_offset[1]), static_cast<double>(o.index_offset[2]), static_cast<double>(M)}) {
    char buf[40];
    std::snprintf(buf, sizeof(buf), "%a,", v);
    key += buf;
  }
  std::lock_guard<std::mutex> lock(mutex);
  auto it = cache.find(key);
  if (it != cache.end()) return it->second;
  auto masks = std::make_shared<GridMasks>();
  masks->frustum = grid.compute_frustum_mask();
  const auto& dims = grid.grid_dims();
  const std::array<int64_t, 3> ed{dims[0] + 2 * M, dims[1] + 2 * M, dims[2] + 2 * M};
  const size_t next = static_cast<size_t>(ed[0] * ed[1] * ed[2]);
  auto eflat = [&](int64_t x, int64_t y, int64_t z) { return static_cast<size_t>((x * ed[1] + y) * ed[2] + z); };
  const double s = grid.voxel_size();
  const double margin = static_cast<double>(M) * s;  // metres
  masks->needed.assign(next, 0);
  std::vector<uint8_t>& needed = masks->needed;
  parallel_for(ed[0], threads, [&](int64_t x0, int64_t x1) {
    for (int64_t x = x0; x < x1; ++x)
      for (int64_t y = 0; y < ed[1]; ++y)
        for (int64_t z = 0; z < ed[2]; ++z) {
          const Vec3 p = grid.grid_to_camera({static_cast<double>(x - M), static_cast<double>(y - M), static_cast<double>(z - M)});
          if (p[2] < grid.options().depth_min - margin || p[2] > grid.options().depth_max + margin) continue;
          // Conservative: a lateral distance `margin` at depth z spans margin * f / z pixels
          // (plus the slant of the frustum planes, covered by the factor 2).
          const double zc = std::max(p[2], 0.05);
          const double mu = 2.0 * margin * k.fx / zc, mv = 2.0 * margin * k.fy / zc;
          const double u = k.fx * p[0] / zc + k.cx, v = k.fy * p[1] / zc + k.cy;
          if (u < -mu || u > k.width + mu || v < -mv || v > k.height + mv) continue;
          needed[eflat(x, y, z)] = 1;
        }
  });

  if (cache.size() > 8) cache.clear();
  cache.emplace(key, masks);
  return masks;
}

BoxVolumes compute_triangle_volumes(const TriangleScene& scene, const geometry::FrustumGrid& grid,
                                    const geometry::Mat4& c2w, const VolumeOptions& options) {
  BoxVolumes out;
  compute_triangle_volumes(scene, grid, c2w, options, out);
  return out;
}

void compute_triangle_volumes(const TriangleScene& scene, const geometry::FrustumGrid& grid,
                              const geometry::Mat4& c2w, const VolumeOptions& options, BoxVolumes& out) {
  const auto& dims = grid.grid_dims();
  const size_t nvox = static_cast<size_t>(grid.num_voxels());
  const float inf = std::numeric_limits<float>::infinity();

  // Triangles in grid coordinates (world -> camera -> grid; the grid is an isotropic scaling of
  // camera space, so grid distances are voxel units).
  const size_t ntri = scene.num_triangles();
  std::vector<Vec3> g(ntri * 3);
  for (size_t i = 0; i < ntri * 3; ++i) {
    const auto& p = scene.vertices[i];
    const Vec3 d{p[0] - c2w[3], p[1] - c2w[7], p[2] - c2w[11]};
    // camera = R^T (p - t) with R the rotation part of camera_to_world.
    const Vec3 cam{c2w[0] * d[0] + c2w[4] * d[1] + c2w[8] * d[2], c2w[1] * d[0] + c2w[5] * d[1] + c2w[9] * d[2],
                   c2w[2] * d[0] + c2w[6] * d[1] + c2w[10] * d[2]};
    g[i] = grid.camera_to_grid(cam);
  }

  // Surfaces outside the grid still shape distances inside it, so the band and the distance
  // transform run on the grid grown by M = ceil(truncation + band) voxels per side, restricted
  // to the voxels that can be within M of the frustum ("needed").
  const double band = options.band;
  const int64_t M = static_cast<int64_t>(std::ceil(options.truncation + band));
  const std::array<int64_t, 3> ed{dims[0] + 2 * M, dims[1] + 2 * M, dims[2] + 2 * M};
  const size_t next = static_cast<size_t>(ed[0] * ed[1] * ed[2]);
  auto eflat = [&](int64_t x, int64_t y, int64_t z) { return static_cast<size_t>((x * ed[1] + y) * ed[2] + z); };
  // The frustum mask and the grown region depend on the grid only: computed once per grid.
  const auto masks = cached_masks(grid, M, options.threads);
  const std::vector<uint8_t>& needed = masks->needed;
  // Per-thread workspaces, reused across views (these grids are ~90 MB each; reallocating
  // them per view costs page faults).
  thread_local std::vector<float> tl_dist, tl_edt;
  thread_local std::vector<int32_t> tl_tri, tl_src;
  std::vector<float>& dist = tl_dist;
  std::vector<float>& edt = tl_edt;
  std::vector<int32_t>& tri_of = tl_tri;
  std::vector<int32_t>& src = tl_src;
  dist.assign(next, inf);
  tri_of.assign(next, -1);
  // Narrow band: each thread owns a slab of x; every triangle scans the voxels of its bounding
  // box (grown by the band) that lie within the band of its plane.
  parallel_for(ed[0], options.threads, [&](int64_t x_begin, int64_t x_end) {
    for (size_t t = 0; t < ntri; ++t) {
      const Vec3 a{g[t * 3][0] + M, g[t * 3][1] + M, g[t * 3][2] + M};
      const Vec3 b{g[t * 3 + 1][0] + M, g[t * 3 + 1][1] + M, g[t * 3 + 1][2] + M};
      const Vec3 c{g[t * 3 + 2][0] + M, g[t * 3 + 2][1] + M, g[t * 3 + 2][2] + M};
      std::array<int64_t, 3> lo{}, hi{};
      bool empty = false;
      for (int ax = 0; ax < 3; ++ax) {
        lo[ax] = static_cast<int64_t>(std::ceil(std::min({a[ax], b[ax], c[ax]}) - band));
        hi[ax] = static_cast<int64_t>(std::floor(std::max({a[ax], b[ax], c[ax]}) + band));
        lo[ax] = std::max<int64_t>(lo[ax], 0);
        hi[ax] = std::min<int64_t>(hi[ax], ed[ax] - 1);
        if (lo[ax] > hi[ax]) empty = true;
      }
      lo[0] = std::max(lo[0], x_begin);
      hi[0] = std::min(hi[0], x_end - 1);
      if (empty || lo[0] > hi[0]) continue;
      Vec3 n = dcross(dsub(b, a), dsub(c, a));
      const double nl = std::sqrt(ddot(n, n));
      int dom = 0;
      if (nl > 1e-12) {
        n = {n[0] / nl, n[1] / nl, n[2] / nl};
        for (int ax = 1; ax < 3; ++ax)
          if (std::abs(n[ax]) > std::abs(n[dom])) dom = ax;
      }
      const int o1 = (dom + 1) % 3, o2 = (dom + 2) % 3;
      const double plane = ddot(n, a);
      std::array<int64_t, 3> idx{};
      for (idx[o1] = lo[o1]; idx[o1] <= hi[o1]; ++idx[o1]) {
        for (idx[o2] = lo[o2]; idx[o2] <= hi[o2]; ++idx[o2]) {
          int64_t d_lo = lo[dom], d_hi = hi[dom];
          if (nl > 1e-12) {
            const double centre = (plane - n[o1] * idx[o1] - n[o2] * idx[o2]) / n[dom];
            const double half = band / std::abs(n[dom]);
            d_lo = std::max(d_lo, static_cast<int64_t>(std::ceil(centre - half)));
            d_hi = std::min(d_hi, static_cast<int64_t>(std::floor(centre + half)));
          }
          for (idx[dom] = d_lo; idx[dom] <= d_hi; ++idx[dom]) {
            const size_t i = eflat(idx[0], idx[1], idx[2]);
            if (!needed[i]) continue;
            const double dv = point_triangle_distance(
                {static_cast<double>(idx[0]), static_cast<double>(idx[1]), static_cast<double>(idx[2])}, a, b, c);
            if (dv > band) continue;
            const float df = static_cast<float>(dv);
            if (df < dist[i] || (df == dist[i] && static_cast<int32_t>(t) < tri_of[i])) {
              dist[i] = df;
              tri_of[i] = static_cast<int32_t>(t);
            }
          }
        }
      }
    }
  });

  // Far field: nearest band voxel by a squared Euclidean distance transform (three separable
  // passes carrying the source voxel), then the exact distance to that voxel's triangle.
  edt.resize(next);
  src.resize(next);
  for (size_t i = 0; i < next; ++i) {
    edt[i] = tri_of[i] >= 0 ? 0.0f : inf;
    src[i] = tri_of[i] >= 0 ? static_cast<int32_t>(i) : -1;
  }
  for (int axis = 2; axis >= 0; --axis) {
    const int64_t n = ed[static_cast<size_t>(axis)];
    const int64_t stride = axis == 2 ? 1 : axis == 1 ? ed[2] : ed[1] * ed[2];
    const int64_t lines = static_cast<int64_t>(next) / n;
    // Lines along x and y are gathered 16 at a time from neighbouring z (contiguous memory).
    constexpr int64_t kChunk = 16;
    parallel_for(lines, options.threads, [&](int64_t l0, int64_t l1) {
      std::vector<float> f(static_cast<size_t>(n * kChunk)), o(static_cast<size_t>(n));
      std::vector<int32_t> arg(static_cast<size_t>(n)), sv(static_cast<size_t>(n * kChunk)), v;
      std::vector<double> z;
      for (int64_t l = l0; l < l1;) {
        // Line l enumerates the other two axes in row-major order.
        int64_t base, chunk;
        if (axis == 2) {
          base = l * n;
          chunk = 1;
        } else if (axis == 1) {
          base = (l / ed[2]) * ed[1] * ed[2] + (l % ed[2]);
          chunk = std::min({kChunk, ed[2] - l % ed[2], l1 - l});
        } else {
          base = l;
          chunk = std::min(kChunk, l1 - l);
        }
        for (int64_t q = 0; q < n; ++q) {
          const size_t at = static_cast<size_t>(base + q * stride);
          for (int64_t j = 0; j < chunk; ++j) {
            f[static_cast<size_t>(j * n + q)] = edt[at + static_cast<size_t>(j)];
            sv[static_cast<size_t>(j * n + q)] = src[at + static_cast<size_t>(j)];
          }
        }
        for (int64_t j = 0; j < chunk; ++j) {
          const float* fj = f.data() + j * n;
          bool any = false;
          for (int64_t q = 0; q < n && !any; ++q) any = fj[q] < inf;
          if (!any) continue;
          edt_1d(fj, n, o.data(), arg.data(), v, z);
          const int32_t* sj = sv.data() + j * n;
          for (int64_t q = 0; q < n; ++q) {
            const size_t at = static_cast<size_t>(base + q * stride + j);
            edt[at] = o[q];
            src[at] = arg[q] >= 0 ? sj[arg[q]] : -1;
          }
        }
        l += chunk;
      }
    });
  }

  out.frustum = masks->frustum;
  const float trunc = static_cast<float>(options.truncation);
  out.distance.assign(nvox, trunc);
  out.semantic.assign(nvox, 0);
  out.instance.assign(nvox, 0);
  out.weighting.assign(nvox, 0);
  parallel_for(dims[0], options.threads, [&](int64_t x0, int64_t x1) {
    for (int64_t x = x0; x < x1; ++x)
      for (int64_t y = 0; y < dims[1]; ++y)
        for (int64_t z = 0; z < dims[2]; ++z) {
          const size_t i = static_cast<size_t>(grid.flat_index({x, y, z}));
          if (!out.frustum[i]) continue;
          const size_t e = eflat(x + M, y + M, z + M);
          float d = dist[e];
          int32_t t = tri_of[e];
          if (t < 0 && src[e] >= 0 && std::sqrt(edt[e]) < trunc + band) {
            t = tri_of[static_cast<size_t>(src[e])];
            const size_t tt = static_cast<size_t>(t) * 3;
            d = static_cast<float>(point_triangle_distance(
                {static_cast<double>(x), static_cast<double>(y), static_cast<double>(z)}, g[tt], g[tt + 1], g[tt + 2]));
          }
          d = std::min(d, trunc);
          out.distance[i] = d;
          if (d < 1.0f && t >= 0) {
            out.semantic[i] = scene.semantic[static_cast<size_t>(t)];
            out.instance[i] = static_cast<int32_t>(scene.instance[static_cast<size_t>(t)]);
          }
          out.weighting[i] = d < 1.0f ? 8 : (d < 3.0f ? 4 : 1);
        }
  });
}

}  // namespace p3d::synth
