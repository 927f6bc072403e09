// SPDX-License-Identifier: MIT
#include "geometry/camera.h"

#include <cmath>

#include "core/error.h"

namespace p3d::geometry {

Intrinsics Intrinsics::front3d() {
  Intrinsics k;
  k.fx = k.fy = 277.1281435;
  k.cx = 159.5;
  k.cy = 119.5;
  k.width = 320;
  k.height = 240;
  return k;
}

Intrinsics Intrinsics::from_35mm_equivalent(double focal_mm, int width, int height) {
  P3D_CHECK_INPUT(std::isfinite(focal_mm) && focal_mm > 0 && width > 0 && height > 0, "a 35 mm equivalent focal length of ",
                  focal_mm, " mm for a ", width, "x", height, " photo");
  Intrinsics k;
  k.fx = k.fy = focal_mm * std::hypot(static_cast<double>(width), static_cast<double>(height)) / std::hypot(36.0, 24.0);
  k.cx = (width - 1) / 2.0;
  k.cy = (height - 1) / 2.0;
  k.width = width;
  k.height = height;
  return k;
}

Intrinsics Intrinsics::from_matrix(const Mat4& m, int width, int height, const std::string& what) {
  for (double v : m) P3D_CHECK_INPUT(std::isfinite(v), what, ": intrinsic matrix has a non-finite entry");
  P3D_CHECK_INPUT(m[0] > 0 && m[5] > 0, what, ": intrinsic matrix needs positive fx, fy, got fx=", m[0],
                  " fy=", m[5]);
  P3D_CHECK_INPUT(m[1] == 0 && m[4] == 0 && m[8] == 0 && m[9] == 0 && m[10] == 1, what,
                  ": not a pinhole intrinsic matrix [[fx,0,cx],[0,fy,cy],[0,0,1]]");
  P3D_CHECK_INPUT(width > 0 && height > 0, what, ": image size must be positive, got ", width, "x", height);
  Intrinsics k;
  k.fx = m[0];
  k.fy = m[5];
  k.cx = m[2];
  k.cy = m[6];
  k.width = width;
  k.height = height;
  return k;
}

Mat4 Intrinsics::to_matrix() const {
  return {fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0, 0, 0, 0, 1};
}

Intrinsics Intrinsics::rescaled(int new_width, int new_height) const {
  P3D_CHECK_INPUT(width > 1 && height > 1 && new_width > 1 && new_height > 1,
                  "cannot rescale intrinsics from ", width, "x", height, " to ", new_width, "x", new_height);
  Intrinsics k;
  k.fx = fx * new_width / width;
  k.fy = fy * new_height / height;
  k.cx = cx * (new_width - 1) / (width - 1);
  k.cy = cy * (new_height - 1) / (height - 1);
  k.width = new_width;
  k.height = new_height;
  return k;
}

Vec3 Intrinsics::unproject(double u, double v, double depth) const {
  return {(u - cx) * depth / fx, (v - cy) * depth / fy, depth};
}

std::array<double, 2> Intrinsics::project(const Vec3& p) const {
  return {fx * p[0] / p[2] + cx, fy * p[1] / p[2] + cy};
}

}  // namespace p3d::geometry
