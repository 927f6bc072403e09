// SPDX-License-Identifier: MIT
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <memory>
#include <vector>

#include "geometry/camera.h"
#include "geometry/frustum_grid.h"
#include "io/image.h"
#include "synth/box_scene.h"

namespace p3d::synth {

/// Surface appearance of scene triangles. The albedo is multiplied with the texture sampled at
/// the triangle's UVs (wrapping), or with a procedural pattern evaluated at the world position.
struct SceneMaterial {
  std::array<float, 3> albedo{0.8f, 0.8f, 0.8f};  ///< linear RGB 0..1
  std::shared_ptr<const io::Image8> texture;      ///< RGB, sRGB-encoded, or null
  int procedural = 0;  ///< 0 none, 1 wood planks (floor), 2 tiles (floor), 3 plaster (wall)
  float pattern_scale = 1.0f;  ///< size of the pattern's cell in metres
};

/// A triangle soup in world space (metres, y up) with per-triangle labels: what the synthetic
/// generator renders and voxelises. T triangles: vertices/uvs [3T, 3] / [3T, 2] float32,
/// material/semantic/instance [T].
struct TriangleScene {
  std::vector<std::array<float, 3>> vertices;
  std::vector<std::array<float, 2>> uvs;
  std::vector<int32_t> material;
  std::vector<int32_t> semantic;
  std::vector<uint32_t> instance;
  std::vector<SceneMaterial> materials;
  std::array<float, 3> light_position{0, 2.5f, 0};
  float light_intensity = 1.0f;  ///< point light, scale of the direct term
  float ambient = 0.3f;          ///< ambient term
  std::array<float, 3> light_tint{1, 1, 1};

  size_t num_triangles() const { return semantic.size(); }
  int32_t add_material(const SceneMaterial& m);
  void add_triangle(const std::array<float, 3>& a, const std::array<float, 3>& b, const std::array<float, 3>& c,
                    int32_t material_id, int32_t semantic_id, uint32_t instance_id,
                    const std::array<float, 2>& ua = {0, 0}, const std::array<float, 2>& ub = {0, 0},
                    const std::array<float, 2>& uc = {0, 0});
};

/// A ray-triangle hit.
struct TriangleHit {
  float t = 0;            ///< ray parameter
  int32_t triangle = -1;  ///< -1 = miss
  float b1 = 0, b2 = 0;   ///< barycentrics of vertices 1 and 2 (vertex 0 has 1 - b1 - b2)
};

/// Bounding volume hierarchy over a TriangleScene's triangles (median split on the longest
/// centroid axis, leaves of at most 4 triangles). Queries are const and thread-safe.
class TriangleBvh {
 public:
  explicit TriangleBvh(const TriangleScene& scene);
  /// Nearest hit with t in (t_min, t_max); ties go to the lower triangle index.
  TriangleHit intersect(const std::array<float, 3>& origin, const std::array<float, 3>& dir, float t_min,
                        float t_max) const;
  /// Whether any triangle is hit with t in (t_min, t_max).
  bool occluded(const std::array<float, 3>& origin, const std::array<float, 3>& dir, float t_min,
                float t_max) const;

 private:
  struct Node {
    std::array<float, 3> lo, hi;
    int32_t left = -1;  // inner: child indices left, left + 1... stored as left/right
    int32_t right = -1;
    int32_t first = 0, count = 0;  // leaf: range in order_
  };
  template <bool kAnyHit>
  TriangleHit traverse(const std::array<float, 3>& o, const std::array<float, 3>& d, float t_min, float t_max) const;
  const TriangleScene* scene_;
  std::vector<Node> nodes_;
  std::vector<int32_t> order_;
};

/// Albedo (linear RGB) of the hit triangle at the hit: the material's albedo x its texture at the
/// interpolated UVs (wrapping, nearest texel) x its procedural pattern at world point x with
/// normal n.
std::array<float, 3> surface_albedo(const TriangleScene& scene, const TriangleHit& hit, const std::array<float, 3>& x,
                                    const std::array<float, 3>& n);

/// Runs fn(begin, end) on `threads` contiguous chunks of [0, n) (inline when threads <= 1).
void parallel_for(int64_t n, int threads, const std::function<void(int64_t, int64_t)>& fn);

/// Renders the scene at integer pixel positions (pixel (u, v) looks along
/// ((u - cx) / fx, (v - cy) / fy, 1) in camera space): z-depth in metres (0 on a miss), segmap
/// (semantic, instance of the hit triangle) and RGB = albedo x texture x (ambient + hemisphere
/// term + point light with hard shadows and distance falloff), gamma 2.2. Deterministic for any
/// thread count.
BoxView render_triangle_view(const TriangleScene& scene, const TriangleBvh& bvh, const geometry::Intrinsics& k,
                             const geometry::Mat4& camera_to_world, int threads);

/// Exact unsigned distance from point p to triangle (a, b, c), and the closest point's
/// region. Double precision.
double point_triangle_distance(const geometry::Vec3& p, const geometry::Vec3& a, const geometry::Vec3& b,
                               const geometry::Vec3& c);

/// Options of the ground-truth voxelisation.
struct VolumeOptions {
  double truncation = 12.0;  ///< stored truncation, voxel units
  double band = 1.75;        ///< exact distances within this many voxels of a triangle
  int threads = 1;
};

/// Ground-truth volumes of a view in the frustum-grid convention (not flipped), layout as
/// grid.flat_index. Only voxels inside the frustum are computed; others keep the truncation.
///  - distance: within `band` of a triangle the exact point-triangle distance (voxel units,
///    the minimum over all triangles whose band covers the voxel); farther out the exact distance
///    to the nearest triangle of the nearest band voxel (found by a Euclidean distance transform),
///    which is exact for planar neighbourhoods and an upper bound elsewhere; min(., truncation).
///  - semantic/instance: labels of the nearest triangle where distance < 1, else 0.
///  - weighting: 0 outside the frustum, 8 where distance < 1, 4 where < 3, 1 elsewhere.
BoxVolumes compute_triangle_volumes(const TriangleScene& scene, const geometry::FrustumGrid& grid,
                                    const geometry::Mat4& camera_to_world, const VolumeOptions& options);
/// The same volumes written into `out`, whose vectors keep their storage from one view to the
/// next (the generator's 256^3 volumes: ~270 MB that would otherwise be faulted in afresh per view).
void compute_triangle_volumes(const TriangleScene& scene, const geometry::FrustumGrid& grid,
                              const geometry::Mat4& camera_to_world, const VolumeOptions& options, BoxVolumes& out);

}  // namespace p3d::synth
