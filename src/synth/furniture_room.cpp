// SPDX-License-Identifier: MIT
#include "synth/furniture_room.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <optional>
#include <random>
#include <thread>

#include <nlohmann/json.hpp>

#include "core/atomic_file.h"
#include "core/error.h"
#include "core/labels.h"
#include "core/log.h"
#include "io/exr.h"
#include "io/npz.h"

namespace p3d::synth {
namespace {

constexpr double kPi = 3.14159265358979323846;

class Rng {
 public:
  Rng(uint32_t seed, int64_t room, uint32_t stream) {
    std::seed_seq seq{seed, static_cast<uint32_t>(room & 0xffffffff), static_cast<uint32_t>(room >> 32), stream};
    engine_.seed(seq);
  }
  double uniform(double a = 0.0, double b = 1.0) {
    // Own mapping (not std::uniform_real_distribution) so that bytes do not depend on the
    // standard library's implementation.
    const double u = static_cast<double>(engine_() >> 11) * (1.0 / 9007199254740992.0);
    return a + (b - a) * u;
  }
  int64_t index(int64_t n) { return std::min<int64_t>(n - 1, static_cast<int64_t>(uniform() * n)); }
  bool chance(double p) { return uniform() < p; }

 private:
  std::mt19937_64 engine_;
};

struct Obb {
  double x, z, hw, hd, yaw, y0, y1;
  std::array<std::array<double, 2>, 4> corners() const {
    const double c = std::cos(yaw), s = std::sin(yaw);
    std::array<std::array<double, 2>, 4> out{};
    const double sx[4] = {-1, 1, 1, -1}, sz[4] = {-1, -1, 1, 1};
    for (int i = 0; i < 4; ++i) {
      const double lx = sx[i] * hw, lz = sz[i] * hd;
      out[i] = {x + c * lx + s * lz, z - s * lx + c * lz};
    }
    return out;
  }
  bool contains(double px, double pz, double margin) const {
    const double c = std::cos(yaw), s = std::sin(yaw);
    const double dx = px - x, dz = pz - z;
    const double lx = c * dx - s * dz, lz = s * dx + c * dz;
    return std::abs(lx) <= hw + margin && std::abs(lz) <= hd + margin;
  }
};

Obb obb_of(const PlacedObject& o) {
  return {o.x, o.z, o.width / 2, o.depth / 2, o.yaw, o.elevation, o.elevation + o.height};
}

bool footprints_overlap(const Obb& a, const Obb& b, double margin) {
  const auto ca = a.corners(), cb = b.corners();
  for (const Obb* o : {&a, &b}) {
    const double c = std::cos(o->yaw), s = std::sin(o->yaw);
    const std::array<std::array<double, 2>, 2> axes{{{c, -s}, {s, c}}};
    for (const auto& ax : axes) {
      double amin = 1e300, amax = -1e300, bmin = 1e300, bmax = -1e300;
      for (int i = 0; i < 4; ++i) {
        const double pa = ca[i][0] * ax[0] + ca[i][1] * ax[1], pb = cb[i][0] * ax[0] + cb[i][1] * ax[1];
        amin = std::min(amin, pa);
        amax = std::max(amax, pa);
        bmin = std::min(bmin, pb);
        bmax = std::max(bmax, pb);
      }
      if (amax + margin <= bmin || bmax + margin <= amin) return false;
    }
  }
  return true;
}

std::array<float, 3> hsv(double h, double s, double v) {
  h = std::fmod(h, 1.0) * 6.0;
  const double c = v * s, x = c * (1 - std::abs(std::fmod(h, 2.0) - 1)), m = v - c;
  double r = 0, g = 0, b = 0;
  if (h < 1) { r = c; g = x; }
  else if (h < 2) { r = x; g = c; }
  else if (h < 3) { g = c; b = x; }
  else if (h < 4) { g = x; b = c; }
  else if (h < 5) { r = x; b = c; }
  else { r = c; b = x; }
  // Linear albedo from an sRGB-ish colour.
  return {static_cast<float>(std::pow(r + m, 2.2)), static_cast<float>(std::pow(g + m, 2.2)),
          static_cast<float>(std::pow(b + m, 2.2))};
}

// Adds an axis-aligned quad subdivided into cells of at most `cell` metres: corner p0, edges e1, e2.
void add_quad(TriangleScene& s, const std::array<double, 3>& p0, const std::array<double, 3>& e1,
              const std::array<double, 3>& e2, int32_t mat, int32_t sem, double cell) {
  const double l1 = std::sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2]);
  const double l2 = std::sqrt(e2[0] * e2[0] + e2[1] * e2[1] + e2[2] * e2[2]);
  const int n1 = std::max(1, static_cast<int>(std::ceil(l1 / cell))), n2 = std::max(1, static_cast<int>(std::ceil(l2 / cell)));
  auto at = [&](int i, int j) {
    const double a = static_cast<double>(i) / n1, b = static_cast<double>(j) / n2;
    return std::array<float, 3>{static_cast<float>(p0[0] + a * e1[0] + b * e2[0]),
                                static_cast<float>(p0[1] + a * e1[1] + b * e2[1]),
                                static_cast<float>(p0[2] + a * e1[2] + b * e2[2])};
  };
  for (int i = 0; i < n1; ++i)
    for (int j = 0; j < n2; ++j) {
      s.add_triangle(at(i, j), at(i + 1, j), at(i + 1, j + 1), mat, sem, 0);
      s.add_triangle(at(i, j), at(i + 1, j + 1), at(i, j + 1), mat, sem, 0);
    }
}

class Placer {
 public:
  Placer(const FurnitureLibrary& lib, const SynthOptions& opt, FurnitureRoom& room, Rng& rng, ModelSplit split)
      : lib_(lib), opt_(opt), room_(room), rng_(rng), split_(split) {}

  // A random model of class `cls` whose catalog entry passes `ok`.
  std::optional<size_t> pick(int32_t cls, const std::function<bool(const CatalogEntry&)>& ok = nullptr) {
    const auto& all = lib_.models(cls, split_);
    std::vector<size_t> c;
    for (size_t i : all) {
      const CatalogEntry& e = lib_.entries()[i];
      if (e.height > room_.height - 0.1) continue;
      if (!ok || ok(e)) c.push_back(i);
    }
    if (c.empty()) return std::nullopt;
    return c[static_cast<size_t>(rng_.index(static_cast<int64_t>(c.size())))];
  }

  bool valid(const PlacedObject& o, const PlacedObject* support) const {
    const Obb b = obb_of(o);
    for (const auto& c : b.corners())
      if (!room_.contains(c[0], c[1])) return false;
    // L-shaped rooms: the footprint must not reach into the cut-out corner.
    if (room_.cells.size() == 2) {
      const auto& c0 = room_.cells[0];
      const auto& c1 = room_.cells[1];
      const Obb notch{(c1[2] + c0[2]) / 2, (c0[3] + c1[3]) / 2, (c0[2] - c1[2]) / 2, (c1[3] - c0[3]) / 2, 0.0, 0.0, 1.0};
      if (footprints_overlap(b, notch, 0.0)) return false;
    }
    for (const PlacedObject& other : room_.objects) {
      if (&other == support) continue;
      const Obb ob = obb_of(other);
      if (b.y0 < ob.y1 && ob.y0 < b.y1 && footprints_overlap(b, ob, 0.02)) return false;
    }
    if (support) {  // standing on top: footprint inside the support's top
      const Obb sb = obb_of(*support);
      for (const auto& c : b.corners())
        if (!sb.contains(c[0], c[1], -0.02)) return false;
    }
    return true;
  }

  PlacedObject make(size_t entry, int32_t cls) const {
    const CatalogEntry& e = lib_.entries()[entry];
    PlacedObject o;
    o.entry = entry;
    o.semantic = cls;
    o.width = e.width;
    o.depth = e.depth;
    o.height = e.height;
    return o;
  }

  const PlacedObject* commit(PlacedObject o) {
    if (static_cast<int>(room_.objects.size()) >= opt_.max_objects) return nullptr;
    o.instance = static_cast<uint32_t>(room_.objects.size() + 1);
    room_.objects.push_back(o);
    return &room_.objects.back();
  }

  // Back against a random wall, facing into the room.
  const PlacedObject* against_wall(size_t entry, int32_t cls, int attempts = 30) {
    for (int a = 0; a < attempts; ++a) {
      PlacedObject o = make(entry, cls);
      const auto& poly = room_.polygon;
      double total = 0;
      for (size_t i = 0; i < poly.size(); ++i) total += edge_length(i);
      double r = rng_.uniform(0, total);
      size_t e = 0;
      while (e + 1 < poly.size() && r > edge_length(e)) r -= edge_length(e++);
      const auto& p0 = poly[e];
      const auto& p1 = poly[(e + 1) % poly.size()];
      const double len = edge_length(e);
      if (len < o.width + 0.05) continue;
      const double t = rng_.uniform(o.width / 2 + 0.02, len - o.width / 2 - 0.02);
      const double dx = (p1[0] - p0[0]) / len, dz = (p1[1] - p0[1]) / len;
      const double nx = -dz, nz = dx;  // inward normal of a counter-clockwise polygon (x right, z up)
      o.yaw = std::atan2(nx, nz);
      o.x = p0[0] + dx * t + nx * (o.depth / 2 + 0.015);
      o.z = p0[1] + dz * t + nz * (o.depth / 2 + 0.015);
      if (valid(o, nullptr)) return commit(o);
    }
    return nullptr;
  }

  const PlacedObject* free_standing(size_t entry, int32_t cls, int attempts = 30) {
    for (int a = 0; a < attempts; ++a) {
      PlacedObject o = make(entry, cls);
      const auto p = random_floor_point(0.3);
      o.x = p[0];
      o.z = p[1];
      o.yaw = rng_.chance(0.5) ? rng_.index(4) * kPi / 2 : rng_.uniform(0, 2 * kPi);
      if (valid(o, nullptr)) return commit(o);
    }
    return nullptr;
  }

  // At offset (ox, oz) in the anchor's frame, yaw relative to the anchor's.
  const PlacedObject* relative(const PlacedObject& anchor, size_t entry, int32_t cls, double ox, double oz,
                               double yaw) {
    PlacedObject o = make(entry, cls);
    const double c = std::cos(anchor.yaw), s = std::sin(anchor.yaw);
    o.x = anchor.x + c * ox + s * oz;
    o.z = anchor.z - s * ox + c * oz;
    o.yaw = anchor.yaw + yaw;
    return valid(o, nullptr) ? commit(o) : nullptr;
  }

  const PlacedObject* on_top(const PlacedObject& support, size_t entry, int32_t cls, int attempts = 10) {
    const PlacedObject base = support;  // support may move when objects grow
    for (int a = 0; a < attempts; ++a) {
      PlacedObject o = make(entry, cls);
      const double rx = std::max(0.0, base.width / 2 - o.width / 2 - 0.03);
      const double rz = std::max(0.0, base.depth / 2 - o.depth / 2 - 0.03);
      const double ox = rng_.uniform(-rx, rx), oz = rng_.uniform(-rz, rz);
      const double c = std::cos(base.yaw), s = std::sin(base.yaw);
      o.x = base.x + c * ox + s * oz;
      o.z = base.z - s * ox + c * oz;
      o.yaw = base.yaw;
      o.elevation = base.elevation + base.height;
      if (o.elevation + o.height > room_.height - 0.05) return nullptr;
      if (valid(o, &base)) return commit(o);
    }
    return nullptr;
  }

  std::array<double, 2> random_floor_point(double margin) {
    double total = 0;
    for (const auto& c : room_.cells) total += (c[2] - c[0]) * (c[3] - c[1]);
    double r = rng_.uniform(0, total);
    size_t i = 0;
    while (i + 1 < room_.cells.size() && r > (room_.cells[i][2] - room_.cells[i][0]) * (room_.cells[i][3] - room_.cells[i][1])) {
      r -= (room_.cells[i][2] - room_.cells[i][0]) * (room_.cells[i][3] - room_.cells[i][1]);
      ++i;
    }
    const auto& c = room_.cells[i];
    return {rng_.uniform(c[0] + margin, c[2] - margin), rng_.uniform(c[1] + margin, c[3] - margin)};
  }

 private:
  double edge_length(size_t i) const {
    const auto& p0 = room_.polygon[i];
    const auto& p1 = room_.polygon[(i + 1) % room_.polygon.size()];
    return std::hypot(p1[0] - p0[0], p1[1] - p0[1]);
  }
  const FurnitureLibrary& lib_;
  const SynthOptions& opt_;
  FurnitureRoom& room_;
  Rng& rng_;
  ModelSplit split_;
};

bool name_has(const CatalogEntry& e, const char* word) {
  std::string n = e.name;
  for (char& c : n) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return n.find(word) != std::string::npos;
}

void furnish(FurnitureRoom& room, const FurnitureLibrary& lib, const SynthOptions& opt, Rng& rng, ModelSplit split) {
  room.objects.reserve(static_cast<size_t>(opt.max_objects) + 1);
  Placer pl(lib, opt, room, rng, split);
  const int target = opt.min_objects + static_cast<int>(rng.index(opt.max_objects - opt.min_objects + 1));
  auto lamp_on = [&](const PlacedObject* support) {
    if (!support || !rng.chance(0.7)) return;
    if (auto m = pl.pick(kLamp, [](const CatalogEntry& e) { return e.height < 0.8 && e.width < 0.5 && e.depth < 0.5; }))
      pl.on_top(*support, *m, kLamp);
  };
  const int type = static_cast<int>(rng.index(4));
  if (type == 0) {  // bedroom: bed + nightstands
    if (auto m = pl.pick(kBed)) {
      if (const PlacedObject* bed_ptr = pl.against_wall(*m, kBed)) {
        const PlacedObject bed = *bed_ptr;
        auto ns = pl.pick(kCabinet, [](const CatalogEntry& e) { return name_has(e, "bedside"); });
        if (!ns) ns = pl.pick(kCabinet, [](const CatalogEntry& e) { return e.height < 0.8 && e.width < 0.7; });
        if (ns) {
          const CatalogEntry& e = lib.entries()[*ns];
          for (double side : {-1.0, 1.0}) {
            if (!rng.chance(0.8)) continue;
            const PlacedObject* n = pl.relative(bed, *ns, kCabinet, side * (bed.width / 2 + e.width / 2 + 0.04),
                                                -bed.depth / 2 + e.depth / 2, 0.0);
            lamp_on(n);
          }
        }
      }
    }
    if (auto m = pl.pick(kCabinet, [](const CatalogEntry& e) { return e.height > 1.2; })) pl.against_wall(*m, kCabinet);
    if (auto m = pl.pick(kDresser)) lamp_on(pl.against_wall(*m, kDresser));
  } else if (type == 1) {  // living room: sofa + coffee table
    if (auto m = pl.pick(kSofa)) {
      if (const PlacedObject* sofa_ptr = pl.against_wall(*m, kSofa)) {
        const PlacedObject sofa = *sofa_ptr;
        if (auto t = pl.pick(kTable, [](const CatalogEntry& e) { return e.height < 0.6; })) {
          const CatalogEntry& e = lib.entries()[*t];
          pl.relative(sofa, *t, kTable, 0.0, sofa.depth / 2 + 0.4 + e.depth / 2, rng.chance(0.5) ? 0.0 : kPi / 2);
        }
      }
    }
    for (int i = 0; i < 2; ++i)
      if (auto m = pl.pick(kChair, [](const CatalogEntry& e) { return name_has(e, "armchair"); })) pl.free_standing(*m, kChair);
    if (auto m = pl.pick(kCabinet, [](const CatalogEntry& e) { return e.height < 1.2; })) pl.against_wall(*m, kCabinet);
    if (auto m = pl.pick(kLamp, [](const CatalogEntry& e) { return e.height > 1.0; })) pl.against_wall(*m, kLamp);
  } else if (type == 2) {  // dining: table + chairs around it
    if (auto m = pl.pick(kTable, [](const CatalogEntry& e) { return e.height > 0.65 && e.width > 0.7; })) {
      if (const PlacedObject* table_ptr = pl.free_standing(*m, kTable, 40)) {
        const PlacedObject table = *table_ptr;
        if (auto c = pl.pick(kChair, [](const CatalogEntry& e) { return !name_has(e, "armchair") && e.height > 0.7; })) {
          const CatalogEntry& e = lib.entries()[*c];
          const int per_side = table.width > 1.3 ? 2 : 1;
          for (int k = 0; k < per_side; ++k) {
            const double ox = per_side == 1 ? 0.0 : (k == 0 ? -0.25 : 0.25) * table.width;
            pl.relative(table, *c, kChair, ox, table.depth / 2 + e.depth / 2 + 0.05, kPi);
            pl.relative(table, *c, kChair, ox, -(table.depth / 2 + e.depth / 2 + 0.05), 0.0);
          }
          if (rng.chance(0.5)) pl.relative(table, *c, kChair, table.width / 2 + e.depth / 2 + 0.05, 0.0, -kPi / 2);
        }
      }
    }
    if (auto m = pl.pick(kCabinet)) pl.against_wall(*m, kCabinet);
  } else {  // office: desk + chair
    if (auto m = pl.pick(kDesk)) {
      if (const PlacedObject* desk_ptr = pl.against_wall(*m, kDesk)) {
        const PlacedObject desk = *desk_ptr;
        if (auto c = pl.pick(kChair, [](const CatalogEntry& e) { return e.height > 0.7; })) {
          const CatalogEntry& e = lib.entries()[*c];
          pl.relative(desk, *c, kChair, 0.0, desk.depth / 2 + e.depth / 2 + 0.05, kPi);
        }
        for (const auto& o : room.objects)
          if (o.semantic == kDesk) { lamp_on(&o); break; }
      }
    }
    if (auto m = pl.pick(kCabinet, [](const CatalogEntry& e) { return e.height > 1.0; })) pl.against_wall(*m, kCabinet);
  }
  // Fill up with any class, against a wall or free-standing.
  static const int32_t classes[] = {kCabinet, kBed, kChair, kSofa, kTable, kDesk, kDresser, kLamp, kOtherFurniture,
                                    kOtherFurniture, kChair, kCabinet, kTable};
  for (int attempt = 0; attempt < 80 && static_cast<int>(room.objects.size()) < target; ++attempt) {
    const int32_t cls = classes[rng.index(sizeof(classes) / sizeof(classes[0]))];
    if (auto m = pl.pick(cls)) {
      const bool wall = cls != kChair && cls != kTable ? rng.chance(0.75) : rng.chance(0.25);
      const PlacedObject* o = wall ? pl.against_wall(*m, cls, 8) : pl.free_standing(*m, cls, 8);
      if (o && (cls == kTable || cls == kDresser || cls == kCabinet) && rng.chance(0.3)) lamp_on(o);
    }
  }
}

// Writes v (layout [D0, D1, D2]) flipped along axes 0 and 1 (the stored orientation) into dst.
template <class T>
void flip_first_two_axes_into(const std::vector<T>& v, const std::array<int64_t, 3>& d, T* dst) {
  for (int64_t x = 0; x < d[0]; ++x)
    for (int64_t y = 0; y < d[1]; ++y) {
      const T* src = v.data() + ((d[0] - 1 - x) * d[1] + (d[1] - 1 - y)) * d[2];
      std::copy(src, src + d[2], dst + (x * d[1] + y) * d[2]);
    }
}

/// `a` becomes the flipped volume; its storage is reused when it already has the size.
template <class T>
void flip_into_ndarray(const std::vector<T>& v, const std::array<int64_t, 3>& d, io::NdArray& a) {
  a.dtype = io::dtype_of<T>();
  a.shape = {d[0], d[1], d[2]};
  a.data.resize(v.size() * sizeof(T));
  flip_first_two_axes_into(v, d, reinterpret_cast<T*>(a.data.data()));
}

/// Per-view buffers of the ground truth, kept from one view to the next: freshly mapped memory
/// costs a page fault per page on first touch (at ~550 MB per view, faults and fills were about a
/// quarter of the generator's main-thread time).
struct ViewVolumeBuffers {
  BoxVolumes volumes;
  io::NdArray distance, segmentation, weighting;
};

template <class T>
io::NdArray to_ndarray(const std::vector<T>& v, std::vector<int64_t> shape) {
  io::NdArray a(io::dtype_of<T>(), std::move(shape));
  std::memcpy(a.data.data(), v.data(), v.size() * sizeof(T));
  return a;
}

std::string image_id(int view) {
  char buf[16];
  std::snprintf(buf, sizeof(buf), "%04d", view);
  return buf;
}

bool file_exists(const std::string& p) {
  std::error_code ec;
  return std::filesystem::exists(p, ec);
}

geometry::FrustumGrid make_grid(const SynthOptions& o) {
  geometry::FrustumGridOptions go = o.grid;
  go.intrinsics = o.intrinsics.rescaled(160, 120);
  return geometry::FrustumGrid(go);
}

}  // namespace

bool FurnitureRoom::contains(double x, double z) const {
  for (const auto& c : cells)
    if (x >= c[0] && x <= c[2] && z >= c[1] && z <= c[3]) return true;
  return false;
}

const char* view_verdict_name(ViewVerdict v) {
  switch (v) {
    case ViewVerdict::kKept: return "kept";
    case ViewVerdict::kCameraInObject: return "camera inside or above an object";
    case ViewVerdict::kNoCentralObject: return "no object in the central region";
    case ViewVerdict::kNoObjectInRange: return "no object within the depth range";
    case ViewVerdict::kSmallObject: return "a visible object covers too few pixels";
    case ViewVerdict::kTooClose: return "too many pixels nearer than the frustum";
  }
  return "?";
}

const char* room_split_name(RoomSplit split) {
  switch (split) {
    case RoomSplit::kTrain: return "train";
    case RoomSplit::kVal: return "val";
    case RoomSplit::kTest: return "test";
    case RoomSplit::kUnseenModels: return "test_unseen_models";
  }
  return "?";
}

ModelSplit room_models(RoomSplit split) {
  return split == RoomSplit::kUnseenModels ? ModelSplit::kHeldOut : ModelSplit::kShared;
}

RoomSplit room_split(uint32_t seed, int64_t room, const SynthOptions& options) {
  Rng rng(seed, room, 7);
  const double u = rng.uniform();
  const double unseen = options.unseen_models_fraction;
  if (u < unseen) return RoomSplit::kUnseenModels;
  // The rest of [0, 1) rescaled, so test/val fractions are of the shared-model rooms.
  const double v = (u - unseen) / (1.0 - unseen);
  if (v < options.test_fraction) return RoomSplit::kTest;
  if (v < options.test_fraction + options.val_fraction) return RoomSplit::kVal;
  return RoomSplit::kTrain;
}

std::string room_folder(uint32_t seed, int64_t room) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "synth-%u-%05lld", seed, static_cast<long long>(room));
  return buf;
}

// Ceiling panels (2..4, more in larger rooms) and a bulb in most floor/table lamps; sometimes
// (an evening look) the lamps alone. Colour temperature per light; the panels' power does not
// depend on their size. Lamp bulbs sit at 80 % of the lamp's height, inside its shade.
void add_lights(FurnitureRoom& room, const AppearanceOptions& ap, Rng& look) {
  double area = 0;
  for (const auto& c : room.cells) area += (c[2] - c[0]) * (c[3] - c[1]);
  auto warm = [&](double power, double lo, double hi) {
    const double w = look.uniform(lo, hi);
    return std::array<float, 3>{static_cast<float>(power * (1.0 + w)), static_cast<float>(power),
                                static_cast<float>(power * (1.0 - w))};
  };
  std::vector<AreaLight> bulbs;
  for (const PlacedObject& o : room.objects) {
    if (o.semantic != kLamp || !look.chance(ap.lamp_on_probability)) continue;
    AreaLight l;
    l.shape = AreaLight::Shape::kSphere;
    l.radius = static_cast<float>(std::min(0.06, 0.2 * std::min(o.width, o.depth)));
    l.position = {static_cast<float>(o.x), static_cast<float>(o.elevation + 0.8 * o.height), static_cast<float>(o.z)};
    const double power = look.uniform(0.3, 1.0) * ap.panel_power;
    l.radiance = warm(power / (4.0 * kPi * l.radius * l.radius), 0.1, 0.25);
    bulbs.push_back(l);
  }
  const bool lamps_only = !bulbs.empty() && look.chance(ap.lamps_only_probability);
  if (!lamps_only) {
    const int panels = 2 + static_cast<int>(look.index(area > 14.0 ? 3 : 2));
    for (int i = 0; i < panels; ++i) {
      const auto& c = room.cells[static_cast<size_t>(look.index(static_cast<int64_t>(room.cells.size())))];
      const bool strip = look.chance(0.3);
      const double su = strip ? look.uniform(0.8, 1.4) : look.uniform(0.3, 0.7);
      const double sv = strip ? look.uniform(0.15, 0.3) : su * look.uniform(0.8, 1.25);
      const bool along_x = look.chance(0.5);
      const double sx = along_x ? su : sv, sz = along_x ? sv : su;
      const double x0 = look.uniform(c[0] + 0.2 * (c[2] - c[0]), c[2] - 0.2 * (c[2] - c[0])) - sx / 2;
      const double z0 = look.uniform(c[1] + 0.2 * (c[3] - c[1]), c[3] - 0.2 * (c[3] - c[1])) - sz / 2;
      AreaLight l;
      l.position = {static_cast<float>(x0), static_cast<float>(room.height - 0.005), static_cast<float>(z0)};
      // cross(edge_u, edge_v) = (0, -sx sz, 0): the panel shines down.
      l.edge_u = {static_cast<float>(sx), 0, 0};
      l.edge_v = {0, 0, static_cast<float>(sz)};
      const double power = look.uniform(0.6, 1.4) * ap.panel_power;
      l.radiance = warm(power / (sx * sz), -0.08, 0.15);
      room.lights.push_back(l);
    }
  }
  room.lights.insert(room.lights.end(), bulbs.begin(), bulbs.end());
  room.exposure_key = static_cast<float>(look.uniform(ap.min_key, ap.max_key));
}

FurnitureRoom generate_room(const FurnitureLibrary& library, const SynthOptions& options, uint32_t seed,
                            int64_t room_index, ModelSplit models, bool with_meshes) {
  Rng rng(seed, room_index, 1);
  FurnitureRoom room;
  const double w = rng.uniform(options.min_room_size, options.max_room_size);
  const double d = rng.uniform(options.min_room_size, options.max_room_size);
  room.height = rng.uniform(options.min_room_height, options.max_room_height);
  if (w >= 4.0 && d >= 4.0 && rng.chance(options.l_shape_probability)) {
    const double cw = w * rng.uniform(0.3, 0.5), cd = d * rng.uniform(0.3, 0.5);
    room.polygon = {{0, 0}, {w, 0}, {w, d - cd}, {w - cw, d - cd}, {w - cw, d}, {0, d}};
    room.cells = {{0, 0, w, d - cd}, {0, d - cd, w - cw, d}};
  } else {
    room.polygon = {{0, 0}, {w, 0}, {w, d}, {0, d}};
    room.cells = {{0, 0, w, d}};
  }
  // The polygon above is counter-clockwise in (x, z) seen from +y looking down with z "up" on
  // paper; its left normal (-dz, dx) points into the room.
  TriangleScene& s = room.scene;
  // Appearance (materials, lights, exposure) from a stream of its own, so the layout of a room
  // does not depend on how it looks.
  Rng look(seed, room_index, 3);
  // Structural elements as plain as 3D-Front's renders (untextured, light, barely tinted) in most
  // rooms; coloured plaster, planks and tiles in a minority for variety.
  SceneMaterial wall;
  if (look.chance(options.appearance.plain_wall_probability)) {
    wall.albedo = hsv(look.uniform(), look.uniform(0.0, 0.08), look.uniform(0.7, 0.92));
  } else {
    wall.albedo = hsv(look.uniform(), look.uniform(0.03, 0.3), look.uniform(0.65, 0.95));
    wall.procedural = 3;
  }
  SceneMaterial floor;
  if (look.chance(options.appearance.plain_floor_probability)) {
    floor.albedo = hsv(look.uniform(), look.uniform(0.0, 0.12), look.uniform(0.4, 0.85));
  } else {
    floor.procedural = look.chance(0.6) ? 1 : 2;
    floor.pattern_scale = floor.procedural == 1 ? static_cast<float>(look.uniform(1.0, 1.6)) : static_cast<float>(look.uniform(0.3, 0.7));
    floor.albedo = floor.procedural == 1 ? hsv(look.uniform(0.05, 0.1), look.uniform(0.4, 0.7), look.uniform(0.35, 0.8))
                                         : hsv(look.uniform(), look.uniform(0.0, 0.2), look.uniform(0.5, 0.9));
  }
  SceneMaterial ceiling;
  ceiling.albedo = hsv(0.1, 0.03, look.uniform(0.85, 0.97));
  const int32_t wall_m = s.add_material(wall), floor_m = s.add_material(floor), ceil_m = s.add_material(ceiling);
  const double cell = 1.0;
  for (const auto& c : room.cells) {
    add_quad(s, {c[0], 0, c[1]}, {c[2] - c[0], 0, 0}, {0, 0, c[3] - c[1]}, floor_m, kFloor, cell);
    add_quad(s, {c[0], room.height, c[1]}, {c[2] - c[0], 0, 0}, {0, 0, c[3] - c[1]}, ceil_m, kCeiling, cell);
  }
  for (size_t i = 0; i < room.polygon.size(); ++i) {
    const auto& p0 = room.polygon[i];
    const auto& p1 = room.polygon[(i + 1) % room.polygon.size()];
    add_quad(s, {p0[0], 0, p0[1]}, {p1[0] - p0[0], 0, p1[1] - p0[1]}, {0, room.height, 0}, wall_m, kWall, cell);
  }
  // The direct-light shading of render_triangle_view (what judges views; its RGB is replaced by
  // the path tracer's for kept views): a point light below the first cell's ceiling.
  {
    const auto& c = room.cells[0];
    s.light_position = {static_cast<float>(0.5 * (c[0] + c[2])), static_cast<float>(room.height - 0.15),
                        static_cast<float>(0.5 * (c[1] + c[3]))};
  }

  furnish(room, library, options, rng, models);
  if (!with_meshes) return room;

  const AppearanceOptions& ap = options.appearance;
  for (const PlacedObject& o : room.objects) {
    const auto mesh = library.mesh(o.entry);
    const int32_t base = static_cast<int32_t>(s.materials.size());
    // One tint per object: a pale colour times a brightness for untextured materials (the same
    // model in another room looks different), brightness only for textured ones.
    const std::array<float, 3> tint = hsv(look.uniform(), look.uniform(0.0, ap.max_tint_saturation), 1.0);
    const double brightness = look.uniform(ap.min_tint_brightness, ap.max_tint_brightness);
    for (const auto& m : mesh->materials) {
      SceneMaterial sm;
      sm.albedo = m.albedo;
      sm.texture = m.texture;
      for (int ch = 0; ch < 3; ++ch)
        sm.albedo[ch] = static_cast<float>(std::min(0.95, sm.albedo[ch] * brightness * (m.texture ? 1.0f : tint[ch])));
      s.add_material(sm);
    }
    const double c = std::cos(o.yaw), sn = std::sin(o.yaw);
    auto tf = [&](const std::array<float, 3>& p) {
      return std::array<float, 3>{static_cast<float>(o.x + c * p[0] + sn * p[2]), static_cast<float>(p[1] + o.elevation),
                                  static_cast<float>(o.z - sn * p[0] + c * p[2])};
    };
    for (size_t t = 0; t < mesh->num_triangles(); ++t)
      s.add_triangle(tf(mesh->vertices[t * 3]), tf(mesh->vertices[t * 3 + 1]), tf(mesh->vertices[t * 3 + 2]),
                     base + mesh->material[t], o.semantic, o.instance, mesh->uvs[t * 3], mesh->uvs[t * 3 + 1],
                     mesh->uvs[t * 3 + 2]);
  }
  add_lights(room, options.appearance, look);
  return room;
}

ViewVerdict judge_view(const BoxView& view, const SynthOptions& o) {
  const int w = view.depth.width, h = view.depth.height;
  std::map<uint32_t, int64_t> pixels;
  bool central = false, in_range = false;
  int64_t near = 0;
  for (float d : view.depth.data) near += d < o.grid.depth_min;
  if (static_cast<double>(near) > o.max_near_fraction * static_cast<double>(view.depth.data.size()))
    return ViewVerdict::kTooClose;
  const double m = (1.0 - o.central_region) / 2;
  for (int v = 0; v < h; ++v)
    for (int u = 0; u < w; ++u) {
      const size_t p = static_cast<size_t>(v) * w + u;
      if (!is_thing_class(static_cast<int32_t>(view.segmap[p * 2]))) continue;
      pixels[view.segmap[p * 2 + 1]]++;
      if (u >= m * w && u < (1 - m) * w && v >= m * h && v < (1 - m) * h) central = true;
      const float d = view.depth.data[p];
      if (d >= o.min_object_depth && d <= o.max_object_depth) in_range = true;
    }
  if (!central) return ViewVerdict::kNoCentralObject;
  if (!in_range) return ViewVerdict::kNoObjectInRange;
  for (const auto& [id, n] : pixels)
    if (n < o.min_object_pixels) return ViewVerdict::kSmallObject;
  return ViewVerdict::kKept;
}

SynthStats generate_rooms(const std::string& root, const FurnitureLibrary& library, const SynthOptions& options,
                          uint32_t seed, int64_t room_begin, int64_t room_end) {
  P3D_CHECK_INPUT(options.views_per_room >= 1 && options.views_per_room <= 9999, "synth: --views-per-room must be in 1..9999, got ",
                  options.views_per_room);
  P3D_CHECK_INPUT(options.view_attempts >= 1 && options.view_attempts <= 1000, "synth: --view-attempts must be in 1..1000, got ",
                  options.view_attempts);
  P3D_CHECK_INPUT(room_begin >= 0 && room_begin <= room_end, "synth: bad room range ", room_begin, "..", room_end);
  make_directories(root);
  const geometry::Intrinsics& k = options.intrinsics;
  const geometry::FrustumGrid grid = make_grid(options);
  const auto& dims = grid.grid_dims();
  {
    io::NdArray m = to_ndarray(grid.compute_frustum_mask(), {dims[0], dims[1], dims[2]});
    m.dtype = io::DType::kBool;
    io::write_npz(root + "/frustum_mask.npz", {{"mask", m}}, true);
  }
  SynthStats stats;
  Progress progress("synth views", (room_end - room_begin) * options.views_per_room);
  // One set for all views (a local, not thread_local: the writing jobs run on other threads).
  ViewVolumeBuffers buffers;
  for (int64_t r = room_begin; r < room_end; ++r) {
    const std::string folder = room_folder(seed, r);
    const std::string dir = root + "/" + folder + "/";
    make_directories(dir);
    const RoomSplit split = room_split(seed, r, options);
    std::optional<FurnitureRoom> room;
    std::optional<TriangleBvh> bvh;
    std::unique_ptr<RayCaster> caster;  // the path tracer's
    auto ensure_room = [&] {
      if (room) return;
      room.emplace(generate_room(library, options, seed, r, room_models(split)));
      bvh.emplace(room->scene);
      caster = RayCaster::embree(room->scene);
      nlohmann::json j;
      j["split"] = room_split_name(split);
      j["models"] = room_models(split) == ModelSplit::kShared ? "shared" : "held_out";
      j["height"] = room->height;
      j["polygon"] = room->polygon;
      for (const auto& o : room->objects)
        j["objects"].push_back({{"id", library.entries()[o.entry].id}, {"name", library.entries()[o.entry].name},
                                {"catalog", std::filesystem::path(library.entries()[o.entry].archive).filename().string()},
                                {"license", library.entries()[o.entry].license},
                                {"class", class_name(o.semantic)}, {"instance", o.instance}, {"x", o.x}, {"z", o.z},
                                {"yaw", o.yaw}, {"elevation", o.elevation}});
      j["triangles"] = room->scene.num_triangles();
      for (const AreaLight& l : room->lights)
        j["lights"].push_back({{"shape", l.shape == AreaLight::Shape::kSphere ? "sphere" : "rectangle"},
                               {"position", l.position}, {"edge_u", l.edge_u}, {"edge_v", l.edge_v},
                               {"radius", l.radius}, {"radiance", l.radiance}});
      j["exposure_key"] = room->exposure_key;
      write_file_atomic(dir + "room.json", j.dump(1) + "\n");
    };
    if (!file_exists(dir + "room.json")) ensure_room();
    {
      const nlohmann::json j = nlohmann::json::parse(std::string(
          [&] { auto b = read_file_bytes(dir + "room.json"); return std::string(b.begin(), b.end()); }()));
      if (j.contains("objects"))
        for (const auto& o : j["objects"])
          for (int32_t c = 1; c <= 9; ++c)
            if (o["class"] == class_name(c)) stats.objects[static_cast<size_t>(c)]++;
    }
    for (int a = 0; a < options.views_per_room; ++a) {
      const std::string id = image_id(a);
      const std::string marker = dir + "view_" + id + ".json";
      nlohmann::json vj;
      if (file_exists(marker)) {
        auto b = read_file_bytes(marker);
        vj = nlohmann::json::parse(std::string(b.begin(), b.end()));
      } else {
        ensure_room();
        // Up to view_attempts camera poses per view slot, each from its own random stream (attempt 0
        // uses the stream of a single-attempt run); the first that passes the paper's rules is kept.
        ViewVerdict verdict = ViewVerdict::kCameraInObject;
        geometry::Mat4 c2w{};
        std::optional<BoxView> view;
        for (int attempt = 0; attempt < options.view_attempts && !view; ++attempt) {
          Rng rng(seed, r, 100 + static_cast<uint32_t>(a) + 100000u * static_cast<uint32_t>(attempt));
          // A random floor position (re-drawn up to 20 times while it lies inside or under an
          // object), random yaw, small pitch.
          verdict = ViewVerdict::kCameraInObject;
          Vec3 pos{};
          for (int tries = 0; tries < 20 && verdict == ViewVerdict::kCameraInObject; ++tries) {
            const auto& c0 = room->cells;
            double total = 0;
            for (const auto& c : c0) total += (c[2] - c[0]) * (c[3] - c[1]);
            double pick = rng.uniform(0, total);
            size_t ci = 0;
            while (ci + 1 < c0.size() && pick > (c0[ci][2] - c0[ci][0]) * (c0[ci][3] - c0[ci][1])) {
              pick -= (c0[ci][2] - c0[ci][0]) * (c0[ci][3] - c0[ci][1]);
              ++ci;
            }
            const auto& c = c0[ci];
            const double margin = std::min(0.3, 0.25 * std::min(c[2] - c[0], c[3] - c[1]));
            pos = {rng.uniform(c[0] + margin, c[2] - margin), options.camera_height, rng.uniform(c[1] + margin, c[3] - margin)};
            verdict = ViewVerdict::kKept;
            for (const auto& o : room->objects)
              if (obb_of(o).contains(pos[0], pos[2], 0.05) && o.elevation < pos[1] + 0.05) verdict = ViewVerdict::kCameraInObject;
          }
          const double yaw = rng.uniform(0, 2 * kPi);
          const double pitch = rng.uniform(options.min_pitch, options.max_pitch);
          c2w = look_transform(pos, yaw, pitch);
          if (verdict == ViewVerdict::kKept) {
            BoxView candidate = render_triangle_view(room->scene, *bvh, k, c2w, options.threads);
            verdict = judge_view(candidate, options);
            if (verdict == ViewVerdict::kKept) view.emplace(std::move(candidate));
          }
          if (verdict != ViewVerdict::kKept) vj["rejected"].push_back(view_verdict_name(verdict));
        }
        std::array<int64_t, 13> pixels{}, voxels{};
        if (view) {
          {
            PathTraceOptions po = options.render;
            po.threads = options.threads;
            po.key = room->exposure_key;
            view->rgb = path_trace_view(room->scene, room->lights, *caster, k, c2w, po,
                                        (static_cast<uint64_t>(seed) << 40) ^ (static_cast<uint64_t>(r) << 14) ^
                                            static_cast<uint64_t>(a));
            for (size_t p = 0; p < view->segmap.size(); p += 2)
              if (view->segmap[p] < 13) pixels[view->segmap[p]]++;
            VolumeOptions vo = options.volumes;
            vo.threads = options.threads;
            BoxVolumes& vol = buffers.volumes;
            compute_triangle_volumes(room->scene, grid, c2w, vo, vol);
            for (size_t i = 0; i < vol.semantic.size(); ++i)
              if (vol.distance[i] < 1.0f && vol.semantic[i] >= 0 && vol.semantic[i] < 13) voxels[static_cast<size_t>(vol.semantic[i])]++;
            // Write the volumes in parallel (deflate dominates); each file is deterministic.
            std::vector<std::function<void()>> jobs;
            jobs.push_back([&] {
              io::write_png(dir + "rgb_" + id + ".png", view->rgb);
              io::write_exr_depth(dir + "depth_" + id + ".exr", view->depth, "Z");
              io::write_npz(dir + "segmap_" + id + ".mapped.npz", {{"data", to_ndarray(view->segmap, {k.height, k.width, 2})}},
                            true);
              std::vector<double> pose(c2w.begin(), c2w.end());
              const geometry::Mat4 km = k.to_matrix();
              std::vector<double> intr(km.begin(), km.end());
              io::write_npz(dir + "campose_" + id + ".npz",
                            {{"camera2world", to_ndarray(pose, {4, 4})}, {"intrinsic", to_ndarray(intr, {4, 4})}}, true);
            });
            jobs.push_back([&] {
              io::NdArray& g = buffers.distance;
              flip_into_ndarray(vol.distance, dims, g);
              io::write_npz(dir + "geometry_" + id + ".npz", std::vector<io::NpzMember>{{"data", &g}}, true,
                            options.volume_deflate_level);
            });
            jobs.push_back([&] {
              io::NdArray& seg = buffers.segmentation;
              seg.dtype = io::DType::kInt32;
              seg.shape = {2, dims[0], dims[1], dims[2]};
              seg.data.resize(2 * vol.semantic.size() * sizeof(int32_t));
              int32_t* sp = reinterpret_cast<int32_t*>(seg.data.data());
              flip_first_two_axes_into(vol.semantic, dims, sp);
              flip_first_two_axes_into(vol.instance, dims, sp + vol.semantic.size());
              io::write_npz(dir + "segmentation_" + id + ".mapped.npz", std::vector<io::NpzMember>{{"data", &seg}}, true,
                            options.volume_deflate_level);
            });
            jobs.push_back([&] {
              io::NdArray& w = buffers.weighting;
              flip_into_ndarray(vol.weighting, dims, w);
              io::write_npz(dir + "weighting_" + id + ".npz", std::vector<io::NpzMember>{{"data", &w}}, true,
                            options.volume_deflate_level);
            });
            const int nt = std::max(1, options.threads);
            parallel_for(static_cast<int64_t>(jobs.size()), nt, [&](int64_t j0, int64_t j1) {
              for (int64_t j = j0; j < j1; ++j) jobs[static_cast<size_t>(j)]();
            });
          }
        }
        vj["verdict"] = view_verdict_name(verdict);
        vj["kept"] = verdict == ViewVerdict::kKept;
        vj["pixels"] = pixels;
        vj["voxels"] = voxels;
        write_file_atomic(marker, vj.dump() + "\n");
      }
      if (vj["kept"].get<bool>()) {
        stats.views_kept++;
        for (size_t c = 0; c < 13; ++c) {
          stats.pixels[c] += vj["pixels"][c].get<int64_t>();
          stats.voxels[c] += vj["voxels"][c].get<int64_t>();
        }
      } else {
        stats.views_dropped++;
      }
      if (vj.contains("rejected"))
        for (const auto& why : vj["rejected"]) stats.dropped[why.get<std::string>()]++;
      progress.advance();
    }
    stats.rooms++;
  }
  progress.finish();
  return stats;
}

int64_t write_file_lists(const std::string& root, const SynthOptions& options, uint32_t seed, int64_t rooms) {
  std::array<std::string, 4> lists;
  int64_t complete = 0;
  for (int64_t r = 0; r < rooms; ++r) {
    const std::string folder = room_folder(seed, r);
    const int split = static_cast<int>(room_split(seed, r, options));
    bool all = true;
    for (int a = 0; a < options.views_per_room; ++a) {
      const std::string marker = root + "/" + folder + "/view_" + image_id(a) + ".json";
      if (!file_exists(marker)) {
        all = false;
        continue;
      }
      auto b = read_file_bytes(marker);
      const nlohmann::json j = nlohmann::json::parse(std::string(b.begin(), b.end()));
      if (j["kept"].get<bool>()) lists[static_cast<size_t>(split)] += folder + "/" + image_id(a) + "\n";
    }
    complete += all;
  }
  for (int s = 0; s < 4; ++s)
    write_file_atomic(root + "/" + room_split_name(static_cast<RoomSplit>(s)) + "_list_3d.txt", lists[static_cast<size_t>(s)]);
  return complete;
}

int64_t merge_shards(const std::vector<std::string>& shards, const std::string& root, const SynthOptions& options,
                     uint32_t seed, int64_t rooms) {
  namespace fs = std::filesystem;
  P3D_CHECK_INPUT(rooms >= 1, "synth-merge: --rooms must be at least 1");
  P3D_CHECK_INPUT(!shards.empty(), "synth-merge: no shard folder given");
  for (const std::string& s : shards) {
    P3D_CHECK_INPUT(fs::is_directory(s), s, ": no such shard folder");
    std::error_code ec;  // a root that does not exist yet is no shard
    P3D_CHECK_INPUT(!fs::equivalent(s, root, ec), s, ": is the merge root itself");
  }
  const std::string prefix = room_folder(seed, 0).substr(0, room_folder(seed, 0).size() - 5);  // "synth-<seed>-"
  // Where each room is: the root (merged before) or one shard.
  std::vector<std::string> source(static_cast<size_t>(rooms));
  if (fs::is_directory(root))
    for (int64_t r = 0; r < rooms; ++r)
      if (fs::is_directory(root + "/" + room_folder(seed, r))) source[static_cast<size_t>(r)] = root;
  for (const std::string& s : shards) {
    for (const auto& e : fs::directory_iterator(s)) {
      const std::string name = e.path().filename().string();
      if (!e.is_directory() || name.rfind("synth-", 0) != 0) continue;
      int64_t r = -1;
      if (name.rfind(prefix, 0) == 0 && name.size() == prefix.size() + 5 &&
          name.find_first_not_of("0123456789", prefix.size()) == std::string::npos)
        r = std::stoll(name.substr(prefix.size()));
      P3D_CHECK_INPUT(r >= 0 && r < rooms, s, "/", name, ": not a room of seed ", seed, " rooms 0..", rooms - 1,
                      " (another --seed or --rooms?)");
      std::string& src = source[static_cast<size_t>(r)];
      P3D_CHECK_INPUT(src.empty(), name, " is in both ", src, " and ", s, " (overlapping shards)");
      src = s;
    }
  }
  int64_t missing = 0;
  std::string first_missing;
  for (int64_t r = 0; r < rooms; ++r) {
    const std::string& src = source[static_cast<size_t>(r)];
    if (src.empty()) {
      if (missing++ == 0) first_missing = room_folder(seed, r);
      continue;
    }
    for (int v = 0; v < options.views_per_room; ++v) {
      const std::string marker = src + "/" + room_folder(seed, r) + "/view_" + image_id(v) + ".json";
      P3D_CHECK_INPUT(file_exists(marker), src, "/", room_folder(seed, r), ": view ", image_id(v),
                      " is not finished (no view_", image_id(v), ".json; rerun that shard's synth command)");
    }
  }
  P3D_CHECK_INPUT(missing == 0, "synth-merge: ", missing, " of ", rooms, " rooms are in no shard (first: ", first_missing,
                  ")");
  // One grid: every frustum mask the same bytes.
  std::string mask_source;
  std::vector<uint8_t> mask;
  std::vector<std::string> folders{root};
  folders.insert(folders.end(), shards.begin(), shards.end());
  for (const std::string& s : folders) {
    const std::string m = s + "/frustum_mask.npz";
    if (!file_exists(m)) continue;
    std::vector<uint8_t> bytes = read_file_bytes(m);
    if (mask_source.empty()) {
      mask_source = m;
      mask = std::move(bytes);
    } else {
      P3D_CHECK_INPUT(bytes == mask, m, " differs from ", mask_source, " (shards of another grid or camera)");
    }
  }
  P3D_CHECK_INPUT(!mask_source.empty(), "synth-merge: no frustum_mask.npz in the root or any shard");

  make_directories(root);
  if (!file_exists(root + "/frustum_mask.npz")) write_file_atomic(root + "/frustum_mask.npz", mask);
  int64_t moved = 0;
  for (int64_t r = 0; r < rooms; ++r) {
    const std::string& src = source[static_cast<size_t>(r)];
    if (src == root) continue;
    const fs::path from = fs::path(src) / room_folder(seed, r), to = fs::path(root) / room_folder(seed, r);
    std::error_code ec;
    fs::rename(from, to, ec);
    if (ec) {  // another file system: copy, then remove the shard's copy
      const fs::path tmp = to.string() + ".tmp.merge";
      fs::remove_all(tmp);
      fs::copy(from, tmp, fs::copy_options::recursive);
      fs::rename(tmp, to);
      fs::remove_all(from);
    }
    ++moved;
  }
  const int64_t complete = write_file_lists(root, options, seed, rooms);
  P3D_CHECK_INPUT(complete == rooms, root, ": after merging, ", complete, " of ", rooms, " rooms are complete");
  return moved;
}

void write_contact_sheet(const std::string& root, const std::vector<std::string>& names, const std::string& path,
                         int max_views) {
  const int n = std::min<int>(max_views, static_cast<int>(names.size()));
  P3D_CHECK_INPUT(n > 0, "contact sheet: no views to show");
  int tw = 0, th = 0;
  io::Image8 sheet;
  for (int i = 0; i < n; ++i) {
    const std::string& name = names[static_cast<size_t>(i)];
    const size_t slash = name.find('/');
    const std::string scene = name.substr(0, slash), image = name.substr(slash + 1);
    const std::string base = root + "/" + scene + "/";
    const io::Image8 rgb = io::read_image_rgb8(base + "rgb_" + image + ".png");
    const io::ImageF depth = io::read_exr_depth(base + "depth_" + image + ".exr");
    const io::NdArray seg = io::read_npz_array(base + "segmap_" + image + ".mapped.npz", "data");
    if (i == 0) {
      tw = rgb.width;
      th = rgb.height;
      sheet = io::Image8(tw * 4 + 6, (th + 2) * n, 3, 255);
    }
    P3D_CHECK_INPUT(rgb.width == tw && rgb.height == th && depth.width == tw && depth.height == th, base,
                    ": image sizes differ within the contact sheet");
    const uint32_t* sm = reinterpret_cast<const uint32_t*>(seg.data.data());
    for (int y = 0; y < th; ++y)
      for (int x = 0; x < tw; ++x) {
        const int oy = i * (th + 2) + y;
        const size_t p = static_cast<size_t>(y) * tw + x;
        for (int c = 0; c < 3; ++c) sheet.at(oy, x, c) = rgb.at(y, x, c);
        const float d = depth.data[p];
        const uint8_t g = d > 0 ? static_cast<uint8_t>(std::clamp(255.0 * (1.0 - d / 8.0), 0.0, 255.0)) : 0;
        const auto sc = class_color(static_cast<int32_t>(sm[p * 2]));
        const auto ic = instance_color(static_cast<int32_t>(sm[p * 2 + 1]));
        for (int c = 0; c < 3; ++c) {
          sheet.at(oy, tw + 2 + x, c) = g;
          sheet.at(oy, 2 * tw + 4 + x, c) = sc[static_cast<size_t>(c)];
          sheet.at(oy, 3 * tw + 6 + x - 0, c) = ic[static_cast<size_t>(c)];
        }
      }
  }
  io::write_png(path, sheet);
}

}  // namespace p3d::synth
