// SPDX-License-Identifier: MIT
#pragma once

#include <array>
#include <string>

namespace p3d::geometry {

using Vec3 = std::array<double, 3>;
using Mat4 = std::array<double, 16>;  // row-major 4x4

/// Pinhole intrinsics of an image of `width` x `height` pixels. Camera space: x right, y down,
/// z forward, metres. Pixel (u, v) = integer column/row index; a camera point p projects to
/// u = fx * x / z + cx, v = fy * y / z + cy (no half-pixel shift: the reference back-projects
/// integer pixel indices).
struct Intrinsics {
  double fx = 0, fy = 0, cx = 0, cy = 0;
  int width = 0, height = 0;

  /// The fixed 3D-Front intrinsics at 320x240 (fx = fy = 277.1281435, cx = 159.5, cy = 119.5).
  static Intrinsics front3d();
  /// A photo's camera from its 35 mm equivalent focal length (Exif FocalLengthIn35mmFilm): the
  /// focal length that gives the photo's diagonal the angle of view a 36x24 mm frame has at
  /// `focal_mm` (the usual reading of "35 mm equivalent"): fx = fy = focal_mm * hypot(width,
  /// height) / hypot(36, 24); square pixels, principal point at the centre ((w-1)/2, (h-1)/2).
  static Intrinsics from_35mm_equivalent(double focal_mm, int width, int height);
  /// From a row-major 4x4 (or 3x3 embedded) matrix [[fx,0,cx,0],[0,fy,cy,0],[0,0,1,0],[0,0,0,1]]
  /// for an image of the given size. Throws InputError (naming `what`) if it is not a pinhole
  /// matrix with positive focal lengths.
  static Intrinsics from_matrix(const Mat4& m, int width, int height, const std::string& what);
  Mat4 to_matrix() const;

  /// Intrinsics for the same camera at another image size:
  /// fx * w1 / w0, fy * h1 / h0, cx * (w1 - 1) / (w0 - 1), cy * (h1 - 1) / (h0 - 1).
  Intrinsics rescaled(int new_width, int new_height) const;

  /// Camera point of pixel (u, v) at z-depth `depth`.
  Vec3 unproject(double u, double v, double depth) const;
  /// Pixel coordinates (u, v) of camera point p (p[2] must be > 0).
  std::array<double, 2> project(const Vec3& p) const;
};

}  // namespace p3d::geometry
