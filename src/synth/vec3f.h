// SPDX-License-Identifier: MIT
// Float 3-vectors of the synthetic generator's ray casting and shading (mesh_scene, path_tracer).
#pragma once
#include <array>
#include <cmath>

namespace p3d::synth::vec3f {

using F3 = std::array<float, 3>;

inline F3 add(const F3& a, const F3& b) { return {a[0] + b[0], a[1] + b[1], a[2] + b[2]}; }
inline F3 sub(const F3& a, const F3& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
inline F3 mul(const F3& a, float s) { return {a[0] * s, a[1] * s, a[2] * s}; }
inline F3 cross(const F3& a, const F3& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
inline float dot(const F3& a, const F3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
/// a / |a|, or +y for a zero vector.
inline F3 normalized(const F3& a) {
  const float l = std::sqrt(dot(a, a));
  return l > 0 ? mul(a, 1.0f / l) : F3{0, 1, 0};
}

}  // namespace p3d::synth::vec3f
