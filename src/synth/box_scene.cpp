// SPDX-License-Identifier: MIT
#include "synth/box_scene.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <random>
#include <thread>

#include "core/atomic_file.h"
#include "core/error.h"
#include "core/labels.h"
#include "core/log.h"
#include "io/exr.h"
#include "io/npy.h"
#include "io/npz.h"

namespace p3d::synth {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

struct Footprint {
  double x0, z0, x1, z1;
  bool overlaps(const Footprint& o, double margin) const {
    return x0 < o.x1 + margin && o.x0 < x1 + margin && z0 < o.z1 + margin && o.z0 < z1 + margin;
  }
};

// Builds objects as boxes in a local frame (x width, z depth, origin at the footprint's corner),
// then places them.
struct ObjectBuilder {
  std::vector<LabelledBox> parts;
  double width = 0, depth = 0;
  void add(double x0, double y0, double z0, double x1, double y1, double z1, std::array<float, 3> albedo,
           int pattern) {
    LabelledBox b;
    b.lo = {x0, y0, z0};
    b.hi = {x1, y1, z1};
    b.albedo = albedo;
    b.pattern = pattern;
    parts.push_back(b);
  }
};

std::array<float, 3> jitter(std::mt19937& rng, std::array<float, 3> c, float amount) {
  std::uniform_real_distribution<float> u(-amount, amount);
  for (float& v : c) v = std::clamp(v + u(rng), 0.05f, 0.95f);
  return c;
}

void add_legs(ObjectBuilder& o, double w, double d, double h, double t, std::array<float, 3> c) {
  o.add(0, 0, 0, t, h, t, c, 1);
  o.add(w - t, 0, 0, w, h, t, c, 1);
  o.add(0, 0, d - t, t, h, d, c, 1);
  o.add(w - t, 0, d - t, w, h, d, c, 1);
}

ObjectBuilder make_object(int32_t cls, std::mt19937& rng) {
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const std::array<float, 3> wood = jitter(rng, {0.55f, 0.36f, 0.2f}, 0.12f);
  const std::array<float, 3> fabric = jitter(rng, {0.3f, 0.4f, 0.6f}, 0.25f);
  ObjectBuilder o;
  switch (cls) {
    case kBed: {
      o.width = 1.4 + 0.4 * u(rng);
      o.depth = 2.0;
      o.add(0, 0, 0, o.width, 0.45, o.depth, wood, 1);
      o.add(0.03, 0.45, 0.1, o.width - 0.03, 0.6, o.depth - 0.03, jitter(rng, {0.85f, 0.85f, 0.8f}, 0.1f), 0);
      o.add(0, 0.45, 0, o.width, 1.0, 0.08, wood, 1);  // headboard
      break;
    }
    case kTable:
    case kDesk: {
      o.width = cls == kTable ? 1.0 + 0.6 * u(rng) : 1.2 + 0.3 * u(rng);
      o.depth = cls == kTable ? 0.8 + 0.3 * u(rng) : 0.6 + 0.1 * u(rng);
      const double h = 0.72 + 0.04 * u(rng);
      add_legs(o, o.width, o.depth, h - 0.04, 0.06, wood);
      o.add(0, h - 0.04, 0, o.width, h, o.depth, wood, 1);
      if (cls == kDesk) o.add(o.width - 0.45, 0.1, 0.05, o.width - 0.06, h - 0.04, o.depth - 0.05, wood, 1);
      break;
    }
    case kChair: {
      o.width = 0.45;
      o.depth = 0.45;
      add_legs(o, 0.45, 0.45, 0.42, 0.04, wood);
      o.add(0, 0.42, 0, 0.45, 0.47, 0.45, fabric, 0);
      o.add(0, 0.47, 0.4, 0.45, 0.95, 0.45, wood, 1);
      break;
    }
    case kSofa: {
      o.width = 1.8 + 0.5 * u(rng);
      o.depth = 0.9;
      o.add(0, 0, 0, o.width, 0.42, o.depth, fabric, 0);
      o.add(0, 0.42, 0, o.width, 0.85, 0.2, fabric, 0);               // back
      o.add(0, 0.42, 0.2, 0.18, 0.62, o.depth, fabric, 0);            // arms
      o.add(o.width - 0.18, 0.42, 0.2, o.width, 0.62, o.depth, fabric, 0);
      break;
    }
    case kCabinet: {
      o.width = 0.8 + 0.6 * u(rng);
      o.depth = 0.45 + 0.15 * u(rng);
      o.add(0, 0, 0, o.width, 1.6 + 0.5 * u(rng), o.depth, jitter(rng, {0.8f, 0.8f, 0.78f}, 0.15f), 1);
      break;
    }
    case kDresser: {
      o.width = 0.9 + 0.4 * u(rng);
      o.depth = 0.45;
      o.add(0, 0.05, 0, o.width, 0.85, o.depth, wood, 1);
      add_legs(o, o.width, o.depth, 0.05, 0.05, wood);
      break;
    }
    case kLamp: {
      o.width = 0.4;
      o.depth = 0.4;
      const std::array<float, 3> metal = {0.2f, 0.2f, 0.22f};
      o.add(0.12, 0, 0.12, 0.28, 0.03, 0.28, metal, 0);
      o.add(0.185, 0.03, 0.185, 0.215, 1.35, 0.215, metal, 0);
      o.add(0.02, 1.35, 0.02, 0.38, 1.65, 0.38, jitter(rng, {0.95f, 0.9f, 0.75f}, 0.05f), 0);
      break;
    }
    default: {  // a shelf of boxes ("other furniture")
      o.width = 0.6 + 0.4 * u(rng);
      o.depth = 0.35;
      o.add(0, 0, 0, o.width, 1.2, o.depth, wood, 1);
      break;
    }
  }
  return o;
}

double box_distance(const Vec3& p, const Vec3& lo, const Vec3& hi, int* face) {
  // Unsigned distance from p to the surface of box [lo, hi]; `face` = axis*2 + (0 lo | 1 hi) of
  // the nearest face.
  bool inside = true;
  double out2 = 0;
  double best_out = -1;
  int best_face = 0;
  double best_in = kInf;
  int in_face = 0;
  for (int a = 0; a < 3; ++a) {
    const double dlo = lo[a] - p[a], dhi = p[a] - hi[a];
    if (dlo > 0 || dhi > 0) inside = false;
    const double e = std::max({dlo, dhi, 0.0});
    out2 += e * e;
    if (e > best_out) {
      best_out = e;
      best_face = a * 2 + (dhi > dlo ? 1 : 0);
    }
    if (-dlo < best_in) {
      best_in = -dlo;
      in_face = a * 2;
    }
    if (-dhi < best_in) {
      best_in = -dhi;
      in_face = a * 2 + 1;
    }
  }
  if (inside) {
    if (face) *face = in_face;
    return best_in;
  }
  if (face) *face = best_face;
  return std::sqrt(out2);
}

bool inside_box(const Vec3& p, const Vec3& lo, const Vec3& hi) {
  return p[0] > lo[0] && p[0] < hi[0] && p[1] > lo[1] && p[1] < hi[1] && p[2] > lo[2] && p[2] < hi[2];
}

Vec3 transform_point(const geometry::Mat4& m, const Vec3& p) {
  return {m[0] * p[0] + m[1] * p[1] + m[2] * p[2] + m[3], m[4] * p[0] + m[5] * p[1] + m[6] * p[2] + m[7],
          m[8] * p[0] + m[9] * p[1] + m[10] * p[2] + m[11]};
}

Vec3 transform_dir(const geometry::Mat4& m, const Vec3& d) {
  return {m[0] * d[0] + m[1] * d[1] + m[2] * d[2], m[4] * d[0] + m[5] * d[1] + m[6] * d[2],
          m[8] * d[0] + m[9] * d[1] + m[10] * d[2]};
}

// Ray-box entry parameter (kInf on miss) and the entry face normal axis/sign.
double ray_box(const Vec3& o, const Vec3& d, const Vec3& lo, const Vec3& hi, int* axis, int* sign) {
  double t0 = -kInf, t1 = kInf;
  int ax = 0, sg = 0;
  for (int a = 0; a < 3; ++a) {
    if (std::abs(d[a]) < 1e-12) {
      if (o[a] < lo[a] || o[a] > hi[a]) return kInf;
      continue;
    }
    double ta = (lo[a] - o[a]) / d[a], tb = (hi[a] - o[a]) / d[a];
    int s = -1;
    if (ta > tb) {
      std::swap(ta, tb);
      s = 1;
    }
    if (ta > t0) {
      t0 = ta;
      ax = a;
      sg = s;
    }
    t1 = std::min(t1, tb);
  }
  if (t0 > t1 || t1 <= 1e-6 || t0 <= 1e-6) return kInf;
  *axis = ax;
  *sign = sg;
  return t0;
}

struct Hit {
  double t = kInf;
  Vec3 normal{};
  int32_t semantic = 0;
  uint32_t instance = 0;
  std::array<float, 3> albedo{};
  int pattern = 0;
};

Hit cast_ray(const BoxScene& s, const Vec3& o, const Vec3& d) {
  Hit h;
  // Room interior: exit point through the nearest wall/floor/ceiling.
  for (int a = 0; a < 3; ++a) {
    if (std::abs(d[a]) < 1e-12) continue;
    const double bound = d[a] > 0 ? s.room_size[a] : 0.0;
    const double t = (bound - o[a]) / d[a];
    if (t > 1e-6 && t < h.t) {
      h.t = t;
      h.normal = {0, 0, 0};
      h.normal[a] = d[a] > 0 ? -1 : 1;
      h.semantic = a == 1 ? (d[a] > 0 ? kCeiling : kFloor) : kWall;
      h.albedo = a == 1 ? (d[a] > 0 ? s.ceiling_albedo : s.floor_albedo) : s.wall_albedo;
      h.pattern = a == 1 && d[a] < 0 ? 2 : 0;
      h.instance = 0;
    }
  }
  for (const LabelledBox& b : s.boxes) {
    int axis = 0, sign = 0;
    const double t = ray_box(o, d, b.lo, b.hi, &axis, &sign);
    if (t < h.t) {
      h.t = t;
      h.normal = {0, 0, 0};
      h.normal[axis] = sign;
      h.semantic = b.semantic;
      h.instance = b.instance;
      h.albedo = b.albedo;
      h.pattern = b.pattern;
    }
  }
  return h;
}

bool occluded(const BoxScene& s, const Vec3& p, const Vec3& light) {
  const Vec3 d{light[0] - p[0], light[1] - p[1], light[2] - p[2]};
  for (const LabelledBox& b : s.boxes) {
    int axis, sign;
    const double t = ray_box(p, d, b.lo, b.hi, &axis, &sign);
    if (t < 1.0) return true;
  }
  return false;
}

float texture(int pattern, const Vec3& p) {
  if (pattern == 1) {  // wood grain: stretched rings
    const double r = std::sin(40.0 * (p[0] + p[2]) + 3.0 * std::sin(7.0 * p[1] + 2.0 * p[0]));
    return static_cast<float>(0.88 + 0.12 * r);
  }
  if (pattern == 2) {  // floor tiles
    const int i = static_cast<int>(std::floor(p[0] / 0.5)) + static_cast<int>(std::floor(p[2] / 0.5));
    const bool grout = std::fmod(std::abs(p[0]), 0.5) < 0.01 || std::fmod(std::abs(p[2]), 0.5) < 0.01;
    return grout ? 0.6f : ((i & 1) ? 1.0f : 0.86f);
  }
  return 1.0f;
}

template <class T>
std::vector<T> flip_first_two_axes(const std::vector<T>& v, const std::array<int64_t, 3>& d) {
  std::vector<T> out(v.size());
  for (int64_t x = 0; x < d[0]; ++x)
    for (int64_t y = 0; y < d[1]; ++y) {
      const T* src = v.data() + ((d[0] - 1 - x) * d[1] + (d[1] - 1 - y)) * d[2];
      std::copy(src, src + d[2], out.data() + (x * d[1] + y) * d[2]);
    }
  return out;
}

template <class T>
io::NdArray to_ndarray(const std::vector<T>& v, std::vector<int64_t> shape) {
  io::NdArray a(io::dtype_of<T>(), std::move(shape));
  std::memcpy(a.data.data(), v.data(), v.size() * sizeof(T));
  return a;
}

}  // namespace

geometry::Mat4 look_transform(const Vec3& position, double yaw, double pitch) {
  // Forward in world (y up): yaw around y, pitch down. Camera y points down.
  const Vec3 f{std::sin(yaw) * std::cos(pitch), -std::sin(pitch), std::cos(yaw) * std::cos(pitch)};
  // Right-handed camera (x right, y down, z forward): right = forward x up, down = forward x right.
  const Vec3 r{-std::cos(yaw), 0.0, std::sin(yaw)};
  const Vec3 down{f[1] * r[2] - f[2] * r[1], f[2] * r[0] - f[0] * r[2], f[0] * r[1] - f[1] * r[0]};
  return {r[0], down[0], f[0], position[0], r[1], down[1], f[1], position[1],
          r[2], down[2], f[2], position[2], 0,    0,       0,    1};
}

BoxScene random_box_scene(uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  BoxScene s;
  s.room_size = {3.6 + 2.0 * u(rng), 2.6 + 0.4 * u(rng), 4.2 + 2.0 * u(rng)};
  s.wall_albedo = jitter(rng, {0.78f, 0.76f, 0.7f}, 0.12f);
  s.floor_albedo = jitter(rng, {0.5f, 0.38f, 0.28f}, 0.12f);
  s.light = {s.room_size[0] * (0.3 + 0.4 * u(rng)), s.room_size[1] - 0.2, s.room_size[2] * (0.3 + 0.4 * u(rng))};

  // Furniture groups: (class, count) drawn from typical room types.
  std::vector<int32_t> classes;
  const int room_type = static_cast<int>(u(rng) * 3);
  if (room_type == 0) classes = {kBed, kDresser, kLamp, kCabinet};
  else if (room_type == 1) classes = {kSofa, kTable, kLamp, kOtherFurniture, kCabinet};
  else classes = {kTable, kChair, kChair, kDesk, kChair, kLamp};

  std::vector<Footprint> placed;
  uint32_t next_instance = 100;
  for (int32_t cls : classes) {
    ObjectBuilder o = make_object(cls, rng);
    for (int attempt = 0; attempt < 60; ++attempt) {
      // Against a wall (rotated to face the room) or free-standing; here: axis-aligned, with the
      // object's back (z = 0 side) at a wall when `at_wall`.
      const bool at_wall = cls != kChair && cls != kTable && u(rng) < 0.8;
      const int wall = static_cast<int>(u(rng) * 4);
      bool swap_xz = false;
      double x0, z0;
      double w = o.width, d = o.depth;
      bool mirror = false;
      if (at_wall) {
        swap_xz = wall >= 2;
        if (swap_xz) std::swap(w, d);
        if (wall == 0) { x0 = u(rng) * (s.room_size[0] - w); z0 = 0.0; }
        else if (wall == 1) { x0 = u(rng) * (s.room_size[0] - w); z0 = s.room_size[2] - d; mirror = true; }
        else if (wall == 2) { x0 = 0.0; z0 = u(rng) * (s.room_size[2] - d); }
        else { x0 = s.room_size[0] - w; z0 = u(rng) * (s.room_size[2] - d); mirror = true; }
      } else {
        x0 = 0.4 + u(rng) * (s.room_size[0] - w - 0.8);
        z0 = 0.4 + u(rng) * (s.room_size[2] - d - 0.8);
      }
      const Footprint fp{x0, z0, x0 + w, z0 + d};
      if (fp.x0 < 0 || fp.z0 < 0 || fp.x1 > s.room_size[0] || fp.z1 > s.room_size[2]) continue;
      bool ok = true;
      for (const Footprint& other : placed) ok = ok && !fp.overlaps(other, 0.08);
      if (!ok) continue;
      placed.push_back(fp);
      for (LabelledBox part : o.parts) {
        Vec3 lo = part.lo, hi = part.hi;
        if (mirror) {  // the object's back faces the far wall
          const double l = lo[2], h = hi[2];
          lo[2] = o.depth - h;
          hi[2] = o.depth - l;
        }
        if (swap_xz) {
          std::swap(lo[0], lo[2]);
          std::swap(hi[0], hi[2]);
        }
        part.lo = {lo[0] + x0, lo[1], lo[2] + z0};
        part.hi = {hi[0] + x0, hi[1], hi[2] + z0};
        part.semantic = cls;
        part.instance = next_instance;
        s.boxes.push_back(part);
      }
      // Non-contiguous stored ids exercise the id mapping of the reader.
      next_instance += 7;
      break;
    }
  }
  return s;
}

BoxView render_view(const BoxScene& scene, const geometry::Intrinsics& k, const geometry::Mat4& c2w) {
  BoxView view;
  view.rgb = io::Image8(k.width, k.height, 3);
  view.depth = io::ImageF(k.width, k.height, 1);
  view.segmap.assign(static_cast<size_t>(k.width) * k.height * 2, 0);
  const Vec3 origin{c2w[3], c2w[7], c2w[11]};
  for (int v = 0; v < k.height; ++v) {
    for (int u = 0; u < k.width; ++u) {
      const Vec3 dir = transform_dir(c2w, {(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0});
      const Hit h = cast_ray(scene, origin, dir);
      const size_t p = static_cast<size_t>(v) * k.width + u;
      // dir has camera z = 1, so the ray parameter is the z-depth.
      view.depth.data[p] = static_cast<float>(h.t);
      view.segmap[p * 2] = static_cast<uint32_t>(h.semantic);
      view.segmap[p * 2 + 1] = h.instance;
      const Vec3 x{origin[0] + h.t * dir[0], origin[1] + h.t * dir[1], origin[2] + h.t * dir[2]};
      const Vec3 to_light{scene.light[0] - x[0], scene.light[1] - x[1], scene.light[2] - x[2]};
      const double dist = std::sqrt(to_light[0] * to_light[0] + to_light[1] * to_light[1] + to_light[2] * to_light[2]);
      const double ndotl = std::max(0.0, (h.normal[0] * to_light[0] + h.normal[1] * to_light[1] +
                                          h.normal[2] * to_light[2]) / dist);
      const Vec3 lifted{x[0] + 1e-4 * h.normal[0], x[1] + 1e-4 * h.normal[1], x[2] + 1e-4 * h.normal[2]};
      const double shadow = ndotl > 0 && occluded(scene, lifted, scene.light) ? 0.25 : 1.0;
      const double falloff = 1.0 / (1.0 + 0.08 * dist * dist);
      const double light = 0.28 + 0.95 * ndotl * shadow * falloff;
      const float tex = texture(h.pattern, x);
      for (int c = 0; c < 3; ++c) {
        const double linear = std::clamp(h.albedo[c] * tex * light, 0.0, 1.0);
        view.rgb.at(v, u, c) = static_cast<uint8_t>(std::lround(255.0 * std::pow(linear, 1.0 / 2.2)));
      }
    }
  }
  return view;
}

BoxVolumes compute_volumes(const BoxScene& scene, const geometry::FrustumGrid& grid, const geometry::Mat4& c2w,
                           double truncation, bool signed_distance) {
  const auto& d = grid.grid_dims();
  const size_t n = static_cast<size_t>(grid.num_voxels());
  BoxVolumes out;
  out.frustum = grid.compute_frustum_mask();
  out.distance.assign(n, static_cast<float>(truncation));
  out.semantic.assign(n, 0);
  out.instance.assign(n, 0);
  out.weighting.assign(n, 0);
  const double s = grid.voxel_size();
  auto work = [&](int64_t x_begin, int64_t x_end) {
    for (int64_t x = x_begin; x < x_end; ++x)
      for (int64_t y = 0; y < d[1]; ++y)
        for (int64_t z = 0; z < d[2]; ++z) {
          const size_t i = static_cast<size_t>(grid.flat_index({x, y, z}));
          if (!out.frustum[i]) continue;
          const Vec3 cam = grid.grid_to_camera({static_cast<double>(x), static_cast<double>(y), static_cast<double>(z)});
          const Vec3 p = transform_point(c2w, cam);
          int face = 0;
          double best = box_distance(p, {0, 0, 0}, scene.room_size, &face);
          int32_t sem = face / 2 == 1 ? (face % 2 ? kCeiling : kFloor) : kWall;
          uint32_t inst = 0;
          bool solid = !inside_box(p, {0, 0, 0}, scene.room_size);
          for (const LabelledBox& b : scene.boxes) {
            const double dist = box_distance(p, b.lo, b.hi, nullptr);
            solid = solid || inside_box(p, b.lo, b.hi);
            if (dist < best) {
              best = dist;
              sem = b.semantic;
              inst = b.instance;
            }
          }
          const double dv = std::min(best / s, truncation);
          out.distance[i] = static_cast<float>(signed_distance && solid ? -dv : dv);
          if (dv < 1.0) {
            out.semantic[i] = sem;
            out.instance[i] = static_cast<int32_t>(inst);
          }
          out.weighting[i] = dv < 1.0 ? 8 : (dv < 3.0 ? 4 : 1);
        }
  };
  const int threads = std::max(1u, std::min(4u, std::thread::hardware_concurrency()));
  std::vector<std::thread> pool;
  for (int t = 0; t < threads; ++t)
    pool.emplace_back(work, d[0] * t / threads, d[0] * (t + 1) / threads);
  for (auto& th : pool) th.join();
  return out;
}

geometry::Intrinsics box_sample_intrinsics(data::DatasetKind kind) {
  if (kind == data::DatasetKind::kFront3d) return geometry::Intrinsics::front3d();
  geometry::Intrinsics k;
  k.fx = 269.42;
  k.fy = 252.70;
  k.cx = 159.21;
  k.cy = 125.21;
  k.width = 320;
  k.height = 240;
  return k;
}

BoxVolumes write_box_view(const std::string& root, const std::string& scene_id, const std::string& image_id,
                          const BoxScene& scene, const geometry::Intrinsics& k, const geometry::Mat4& c2w,
                          data::DatasetKind kind, double depth_png_scale) {
  P3D_CHECK_INPUT(k.width == 320 && k.height == 240, "box sample: intrinsics must be at 320x240, got ", k.width, "x",
                  k.height);
  make_directories(root + "/" + scene_id);
  const data::SamplePaths paths = data::sample_paths(kind, root, scene_id, image_id);
  geometry::FrustumGridOptions go;
  go.intrinsics = k.rescaled(160, 120);
  const geometry::FrustumGrid grid(go);
  const auto& d = grid.grid_dims();
  const double truncation = 12.0;
  const bool matterport = kind == data::DatasetKind::kMatterport;
  const bool flipped = data::volumes_stored_flipped(kind);
  const auto stored = [&](const auto& v) { return flipped ? flip_first_two_axes(v, d) : v; };

  const BoxView view = render_view(scene, k, c2w);
  if (matterport) {
    io::write_jpeg(paths.color, view.rgb);
    io::Image16 depth(k.width, k.height, 1);
    for (size_t p = 0; p < view.depth.data.size(); ++p) {
      const double units = std::round(static_cast<double>(view.depth.data[p]) * depth_png_scale);
      depth.data[p] = std::isfinite(units) && units <= 65535.0 ? static_cast<uint16_t>(units) : 0;
    }
    io::write_png(paths.depth, depth);
    std::vector<uint32_t> segmap(static_cast<size_t>(k.width) * k.height * 3);
    for (size_t p = 0; p < segmap.size() / 3; ++p) {
      const uint32_t semantic = view.segmap[p * 2];
      segmap[p * 3] = semantic;
      segmap[p * 3 + 1] = view.segmap[p * 2 + 1];
      segmap[p * 3 + 2] = semantic == 0 ? 0 : (is_thing_class(static_cast<int32_t>(semantic)) ? 16 : 3);
    }
    io::write_npz(paths.segmap, {{"data", to_ndarray(segmap, {k.height, k.width, 3})}}, true);
    std::vector<double> intr(16);
    const geometry::Mat4 km = k.to_matrix();
    std::copy(km.begin(), km.end(), intr.begin());
    io::write_npy(paths.intrinsics, to_ndarray(intr, {4, 4}));
  } else {
    io::write_png(paths.color, view.rgb);
    io::write_exr_depth(paths.depth, view.depth, "Z");
    io::write_npz(paths.segmap, {{"data", to_ndarray(view.segmap, {k.height, k.width, 2})}}, true);
  }
  BoxVolumes vol = compute_volumes(scene, grid, c2w, truncation, /*signed_distance=*/matterport);
  std::map<std::string, io::NdArray> geometry{{"data", to_ndarray(stored(vol.distance), {d[0], d[1], d[2]})}};
  if (matterport) {
    std::vector<uint8_t> outside(vol.frustum.size());
    for (size_t i = 0; i < outside.size(); ++i) outside[i] = vol.frustum[i] ? 0 : 1;
    io::NdArray m = to_ndarray(stored(outside), {d[0], d[1], d[2]});
    m.dtype = io::DType::kBool;
    geometry.emplace("mask", std::move(m));
  }
  io::write_npz(paths.geometry, geometry, true);
  std::vector<int32_t> seg = stored(vol.semantic);
  const std::vector<int32_t> inst = stored(vol.instance);
  seg.insert(seg.end(), inst.begin(), inst.end());
  io::write_npz(paths.segmentation, {{"data", to_ndarray(seg, {2, d[0], d[1], d[2]})}}, true);
  io::write_npz(paths.weighting, {{"data", to_ndarray(stored(vol.weighting), {d[0], d[1], d[2]})}}, true);
  if (!matterport) {
    std::vector<double> pose(c2w.begin(), c2w.end());
    std::vector<double> intr(16);
    const geometry::Mat4 km = k.to_matrix();
    std::copy(km.begin(), km.end(), intr.begin());
    io::write_npz(paths.campose, {{"camera2world", to_ndarray(pose, {4, 4})}, {"intrinsic", to_ndarray(intr, {4, 4})}},
                  true);
  }
  return vol;
}

std::vector<std::string> write_box_sample(const std::string& root, uint32_t seed, int num_views,
                                          data::DatasetKind kind) {
  P3D_CHECK_INPUT(num_views >= 1 && num_views <= 100, "make-sample: --views must be in 1..100, got ", num_views);
  const std::string scene_id = str_cat("boxroom-", seed);
  make_directories(root + "/" + scene_id);
  const BoxScene scene = random_box_scene(seed);
  const geometry::Intrinsics k = box_sample_intrinsics(kind);
  geometry::FrustumGridOptions go;
  go.intrinsics = k.rescaled(160, 120);
  const auto d = geometry::FrustumGrid(go).grid_dims();

  std::mt19937 rng(seed * 7919u + 17u);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::vector<std::string> names;
  Progress progress("make-sample views", num_views);
  for (int attempt = 0; static_cast<int>(names.size()) < num_views && attempt < 200; ++attempt) {
    // Camera 0.75 m above the floor, away from walls and furniture, looking into the room.
    const Vec3 pos{0.5 + u(rng) * (scene.room_size[0] - 1.0), 0.75, 0.5 + u(rng) * (scene.room_size[2] - 1.0)};
    bool inside_object = false;
    for (const LabelledBox& b : scene.boxes)
      inside_object = inside_object || (pos[0] > b.lo[0] - 0.2 && pos[0] < b.hi[0] + 0.2 && pos[2] > b.lo[2] - 0.2 &&
                                        pos[2] < b.hi[2] + 0.2);
    if (inside_object) continue;
    const double to_centre = std::atan2(scene.room_size[0] / 2 - pos[0], scene.room_size[2] / 2 - pos[2]);
    const double yaw = to_centre + (u(rng) - 0.5) * 1.2;
    const double pitch = 0.05 + 0.2 * u(rng);
    const geometry::Mat4 c2w = look_transform(pos, yaw, pitch);
    const BoxView view = render_view(scene, k, c2w);
    // Keep views showing at least two objects of >= 200 pixels, one of them in the image centre.
    std::map<uint32_t, int> pixels;
    bool centre_object = false;
    for (int v = 0; v < k.height; ++v)
      for (int x = 0; x < k.width; ++x) {
        const uint32_t id = view.segmap[(static_cast<size_t>(v) * k.width + x) * 2 + 1];
        if (id == 0) continue;
        pixels[id]++;
        if (x > k.width / 4 && x < 3 * k.width / 4 && v > k.height / 4 && v < 3 * k.height / 4) centre_object = true;
      }
    int big = 0;
    for (const auto& [id, count] : pixels) big += count >= 200;
    if (!centre_object || big < 2) continue;

    std::string image_id;
    if (kind == data::DatasetKind::kMatterport) {
      // Matterport ids are <panorama uuid>_<camera>_<yaw step>; the uuid is 32 hex digits.
      std::mt19937 id_rng(seed * 1000003u + static_cast<uint32_t>(names.size()));
      std::string uuid;
      for (int i = 0; i < 32; ++i) uuid += "0123456789abcdef"[id_rng() % 16];
      image_id = str_cat(uuid, "_1_", names.size() % 6);
    } else {
      image_id = str_cat(names.size() < 9 ? "000" : "00", names.size() + 1);
    }
    const BoxVolumes vol = write_box_view(root, scene_id, image_id, scene, k, c2w, kind);
    if (names.empty() && kind == data::DatasetKind::kFront3d) {
      io::NdArray m = to_ndarray(vol.frustum, {d[0], d[1], d[2]});
      m.dtype = io::DType::kBool;
      io::write_npz(root + "/frustum_mask.npz", {{"mask", m}}, true);
    }
    names.push_back(scene_id + "/" + image_id);
    progress.advance();
  }
  progress.finish();
  P3D_CHECK_INPUT(!names.empty(), "make-sample: seed ", seed, " gave no usable view; try another seed");
  std::string list;
  for (const auto& n : names) list += n + "\n";
  for (const char* split : {"train", "val", "test"}) write_file_atomic(root + "/" + split + "_list_3d.txt", list);
  return names;
}

}  // namespace p3d::synth
