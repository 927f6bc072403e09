// SPDX-License-Identifier: MIT
// The generator's path tracer: Embree's hits against the own BVH, direct light against the
// analytic irradiance of a rectangle and a sphere, determinism across thread counts.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "synth/furniture_room.h"
#include "synth/path_tracer.h"

namespace {

using namespace p3d;
using namespace p3d::synth;
using F3 = std::array<float, 3>;
constexpr double kPi = 3.14159265358979323846;

// A floor square [-s, s]^2 at y = 0 (albedo `albedo`, grey), split into cells of 1 m.
TriangleScene floor_scene(float s, float albedo) {
  TriangleScene scene;
  SceneMaterial m;
  m.albedo = {albedo, albedo, albedo};
  const int32_t mat = scene.add_material(m);
  const int n = static_cast<int>(std::ceil(2 * s));
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      const float x0 = -s + 2 * s * i / n, x1 = -s + 2 * s * (i + 1) / n;
      const float z0 = -s + 2 * s * j / n, z1 = -s + 2 * s * (j + 1) / n;
      scene.add_triangle({x0, 0, z0}, {x1, 0, z0}, {x1, 0, z1}, mat, 11, 0);
      scene.add_triangle({x0, 0, z0}, {x1, 0, z1}, {x0, 0, z1}, mat, 11, 0);
    }
  return scene;
}

// A camera at height 1.5 looking straight down at the floor (camera x = world x, y = world z,
// z = world -y), so pixel (u, v) sees floor point 1.5 ((u - cx) / fx, 0, (v - cy) / fy).
geometry::Mat4 looking_down() {
  return {1, 0, 0, 0,  //
          0, 0, -1, 1.5,
          0, 1, 0, 0,
          0, 0, 0, 1};
}

geometry::Intrinsics small_camera(int w, int h) {
  geometry::Intrinsics k;
  k.width = w;
  k.height = h;
  k.fx = k.fy = 0.8 * w;
  k.cx = (w - 1) / 2.0;
  k.cy = (h - 1) / 2.0;
  return k;
}

// Irradiance at floor point (px, 0, pz) from a downward rectangle [x0, x0 + a] x [z0, z0 + b] at
// height h of radiance L, by dense midpoint quadrature of L cos_x cos_l / d^2 over the area.
double rectangle_irradiance(double px, double pz, double x0, double z0, double a, double b, double h, double L) {
  const int n = 400;
  double e = 0;
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      const double x = x0 + (i + 0.5) * a / n - px, z = z0 + (j + 0.5) * b / n - pz;
      const double d2 = x * x + z * z + h * h;
      e += L * (h * h / (d2 * d2)) * (a / n) * (b / n);
    }
  return e;
}

TEST(PathTracer, EmbreeHitsAgreeWithTheOwnBvh) {
  // A furnished room's scene: random rays from inside the room.
  const FurnitureLibrary lib(SynthOptions().catalogs, SynthOptions().class_table);
  const FurnitureRoom room = generate_room(lib, SynthOptions(), 3, 1, ModelSplit::kShared);
  const auto own = RayCaster::own(room.scene);
  const auto embree = RayCaster::embree(room.scene);
  std::mt19937 rng(1);
  std::uniform_real_distribution<float> u(0, 1);
  const auto& c = room.cells[0];
  int same = 0, hits = 0, shadow_same = 0;
  const int n = 20000;
  for (int i = 0; i < n; ++i) {
    const F3 o{static_cast<float>(c[0] + (c[2] - c[0]) * u(rng)), static_cast<float>(room.height * u(rng)),
               static_cast<float>(c[1] + (c[3] - c[1]) * u(rng))};
    F3 d{u(rng) - 0.5f, u(rng) - 0.5f, u(rng) - 0.5f};
    const TriangleHit a = own->intersect(o, d, 1e-4f, 1e4f), b = embree->intersect(o, d, 1e-4f, 1e4f);
    hits += a.triangle >= 0;
    if (a.triangle == b.triangle && (a.triangle < 0 || std::abs(a.t - b.t) <= 1e-4f * std::max(1.0f, a.t))) {
      ++same;
      if (a.triangle >= 0) {
        EXPECT_NEAR(a.b1, b.b1, 1e-3);
        EXPECT_NEAR(a.b2, b.b2, 1e-3);
      }
    } else {
      // Another triangle only at (numerically) the same distance: an edge or coplanar faces.
      ASSERT_GE(a.triangle, 0);
      ASSERT_GE(b.triangle, 0);
      EXPECT_NEAR(a.t, b.t, 1e-4f * std::max(1.0f, a.t)) << i;
    }
    const float t_max = 0.5f + 3 * u(rng);
    shadow_same += own->occluded(o, d, 1e-4f, t_max) == embree->occluded(o, d, 1e-4f, t_max);
  }
  EXPECT_GT(hits, n * 9 / 10) << "rays from inside a closed room hit something";
  EXPECT_GE(same, n * 995 / 1000);
  EXPECT_GE(shadow_same, n * 999 / 1000);
}

TEST(PathTracer, DirectLightMatchesTheAnalyticIrradiance) {
  const float albedo = 0.6f;
  const TriangleScene scene = floor_scene(4.0f, albedo);
  const auto caster = RayCaster::embree(scene);
  const geometry::Intrinsics k = small_camera(24, 18);
  const geometry::Mat4 m = looking_down();
  PathTraceOptions opt;
  opt.samples_per_pixel = 512;
  opt.max_bounces = 1;  // direct light only: nothing above the floor to bounce from
  opt.denoise_passes = 0;
  // A 0.6 x 0.4 m panel 2 m above the floor, off-centre, shining down.
  AreaLight panel;
  panel.position = {0.2f, 2.0f, -0.3f};
  panel.edge_u = {0.6f, 0, 0};
  panel.edge_v = {0, 0, 0.4f};
  panel.radiance = {5.0f, 5.0f, 5.0f};
  const RadianceImage img = path_trace_radiance(scene, {panel}, *caster, k, m, opt, 7);
  int checked = 0;
  for (int v = 0; v < k.height; v += 3)
    for (int u = 0; u < k.width; u += 3) {
      // The pixel centre's floor point (the jitter averages to it to first order over ~2 cm).
      const double cx = (u - k.cx) / k.fx, cy = (v - k.cy) / k.fy;
      const double px = 1.5 * cx, pz = 1.5 * cy;
      const double e = rectangle_irradiance(px, pz, 0.2, -0.3, 0.6, 0.4, 2.0, 5.0);
      const double expected = albedo * e / kPi;
      const auto& r = img.radiance[static_cast<size_t>(v) * k.width + u];
      EXPECT_NEAR(r[1], expected, 0.04 * expected) << u << "," << v;
      EXPECT_TRUE(img.surface[static_cast<size_t>(v) * k.width + u]);
      ++checked;
    }
  EXPECT_EQ(checked, 48);

  // A sphere of radius r wholly above the horizon at distance d: E = pi L (r / d)^2 cos(theta),
  // theta the angle between the normal and the direction to the centre.
  AreaLight bulb;
  bulb.shape = AreaLight::Shape::kSphere;
  bulb.position = {-0.1f, 0.8f, 0.15f};
  bulb.radius = 0.1f;
  bulb.radiance = {30.0f, 30.0f, 30.0f};
  const RadianceImage img2 = path_trace_radiance(scene, {bulb}, *caster, k, m, opt, 8);
  int checked_sphere = 0, seen_bulb = 0;
  for (int v = 1; v < k.height; v += 4)
    for (int u = 1; u < k.width; u += 4) {
      const double cx = (u - k.cx) / k.fx, cy = (v - k.cy) / k.fy;
      const double dx = -0.1 - 1.5 * cx, dz = 0.15 - 1.5 * cy, dy = 0.8;
      const double d2 = dx * dx + dy * dy + dz * dz;
      const double e = kPi * 30.0 * 0.01 * (dy / std::sqrt(d2)) / d2;
      const double expected = albedo * e / kPi;
      const size_t p = static_cast<size_t>(v) * k.width + u;
      if (!img2.surface[p]) {  // the camera sees the bulb itself there
        EXPECT_FLOAT_EQ(img2.radiance[p][0], 30.0f);
        ++seen_bulb;
        continue;
      }
      EXPECT_NEAR(img2.radiance[p][0], expected, 0.04 * expected) << u << "," << v;
      ++checked_sphere;
    }
  EXPECT_GE(checked_sphere, 20);
  EXPECT_GE(seen_bulb, 1);
}

TEST(PathTracer, CameraSeesLightsAndImagesAreTheSameForAnyThreadCount) {
  const FurnitureLibrary lib(SynthOptions().catalogs, SynthOptions().class_table);
  const FurnitureRoom room = generate_room(lib, SynthOptions(), 3, 2, ModelSplit::kShared);
  ASSERT_FALSE(room.lights.empty());
  const auto caster = RayCaster::embree(room.scene);
  const geometry::Intrinsics k = geometry::Intrinsics::front3d().rescaled(80, 60);
  const auto& c = room.cells[0];
  const geometry::Mat4 m = look_transform({0.5 * (c[0] + c[2]), 0.75, c[1] + 0.4}, 0.3, 0.1);
  PathTraceOptions opt;
  opt.samples_per_pixel = 4;
  opt.threads = 1;
  const io::Image8 a = path_trace_view(room.scene, room.lights, *caster, k, m, opt, 5);
  opt.threads = 2;
  const io::Image8 b = path_trace_view(room.scene, room.lights, *caster, k, m, opt, 5);
  opt.threads = 3;
  const io::Image8 c3 = path_trace_view(room.scene, room.lights, *caster, k, m, opt, 5);
  EXPECT_EQ(a.data, b.data);
  EXPECT_EQ(a.data, c3.data);
  const io::Image8 other_seed = path_trace_view(room.scene, room.lights, *caster, k, m, opt, 6);
  EXPECT_NE(a.data, other_seed.data);

  // Looking straight up at a panel from below it: the centre pixel is the light.
  const AreaLight& panel = room.lights.front();
  ASSERT_EQ(panel.shape, AreaLight::Shape::kRectangle);
  const double px = panel.position[0] + 0.5 * panel.edge_u[0], pz = panel.position[2] + 0.5 * panel.edge_v[2];
  // Camera x = world x, y = world -z, z = world +y, 0.3 m below the ceiling.
  const geometry::Mat4 up{1, 0, 0, px,  //
                          0, 0, 1, room.height - 0.3,
                          0, -1, 0, pz,
                          0, 0, 0, 1};
  const RadianceImage r = path_trace_radiance(room.scene, room.lights, *caster, k, up, opt, 5);
  const size_t centre = static_cast<size_t>(k.height / 2) * k.width + k.width / 2;
  EXPECT_FALSE(r.surface[centre]);
  EXPECT_NEAR(r.radiance[centre][1], panel.radiance[1], 1e-3 * panel.radiance[1]);
}

}  // namespace
