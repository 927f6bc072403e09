// SPDX-License-Identifier: MIT
#pragma once
#include <array>
#include <cstdint>
#include <memory>
#include <vector>

#include "geometry/camera.h"
#include "io/image.h"
#include "synth/mesh_scene.h"

namespace p3d::synth {

/// Nearest-hit and any-hit ray queries over a TriangleScene. Two implementations: the own
/// TriangleBvh (RayCaster::own) and Intel Embree's (RayCaster::embree), which the path tracer
/// uses because its incoherent bounce rays are ~all of the generator's ray casting.
class RayCaster {
 public:
  virtual ~RayCaster() = default;
  /// Nearest hit with t in (t_min, t_max); triangle -1 on a miss.
  virtual TriangleHit intersect(const std::array<float, 3>& origin, const std::array<float, 3>& dir, float t_min,
                                float t_max) const = 0;
  virtual bool occluded(const std::array<float, 3>& origin, const std::array<float, 3>& dir, float t_min,
                        float t_max) const = 0;
  /// The own BVH (median split); `scene` must outlive the caster.
  static std::unique_ptr<RayCaster> own(const TriangleScene& scene);
  /// Embree 3 (SAH BVH, built on one thread so the structure, and every hit, is the same on
  /// every run). Degenerate triangles are kept (Embree skips them itself).
  static std::unique_ptr<RayCaster> embree(const TriangleScene& scene);
};

/// An emitter of the path tracer. Lights are not scene geometry (they have no labels and are
/// not voxelised); camera rays that reach one before any triangle see its radiance.
struct AreaLight {
  enum class Shape { kRectangle, kSphere };
  Shape shape = Shape::kRectangle;
  /// Rectangle: a corner and its two edges; it emits on the side of cross(edge_u, edge_v).
  /// Sphere: the centre (edges unused) and radius; it emits in all directions.
  std::array<float, 3> position{0, 0, 0};
  std::array<float, 3> edge_u{0, 0, 0}, edge_v{0, 0, 0};
  float radius = 0;
  std::array<float, 3> radiance{1, 1, 1};  ///< linear RGB, W / (m^2 sr) up to a common scale
};

/// Options of the path tracer.
struct PathTraceOptions {
  int samples_per_pixel = 24;  ///< paths per pixel (sub-pixel positions jittered)
  int max_bounces = 4;         ///< diffuse bounces after the camera hit (1 = direct light only)
  /// Edge-avoiding a-trous passes over the demodulated irradiance (0 = none): noise is filtered
  /// between pixels of one surface (same instance and class, similar normal and depth) and the
  /// albedo (textures, patterns) is multiplied back unfiltered.
  int denoise_passes = 4;
  /// Exposure: the image's mean luminance is scaled to `key` (before the tone curve).
  float key = 0.34f;
  float max_sample_radiance = 8.0f;  ///< indirect samples clamped (fireflies) relative to key = 1
  int threads = 1;
};

/// Linear radiance of every pixel ([H * W] RGB, row-major), and whether the pixel's centre sees
/// a surface (not a light, not nothing).
struct RadianceImage {
  int width = 0, height = 0;
  std::vector<std::array<float, 3>> radiance;
  std::vector<uint8_t> surface;
};

/// The path tracer's linear image (before exposure and tone curve) of the view below: per pixel
/// albedo x filtered irradiance / pi, plus the radiance of lights seen directly.
RadianceImage path_trace_radiance(const TriangleScene& scene, const std::vector<AreaLight>& lights,
                                  const RayCaster& caster, const geometry::Intrinsics& k,
                                  const geometry::Mat4& camera_to_world, const PathTraceOptions& options, uint64_t seed);

/// Renders RGB (sRGB-encoded) of the view of `render_triangle_view` with diffuse global
/// illumination: next-event estimation to every light at the camera hit and to one light drawn by
/// power at each bounce vertex, cosine-weighted
/// bounces, Russian roulette after the second. Each pixel draws from its own random stream of
/// (seed, pixel), so the image is the same for every thread count. Exposure scales the surfaces'
/// mean luminance to `key`; tone curve x (1 + x / 16) / (1 + x), gamma 2.2.
io::Image8 path_trace_view(const TriangleScene& scene, const std::vector<AreaLight>& lights, const RayCaster& caster,
                           const geometry::Intrinsics& k, const geometry::Mat4& camera_to_world,
                           const PathTraceOptions& options, uint64_t seed);

}  // namespace p3d::synth
