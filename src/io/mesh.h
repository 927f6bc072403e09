// SPDX-License-Identifier: MIT
#pragma once

#include <array>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "core/error.h"

namespace p3d::io {

/// A triangle mesh or point cloud with optional per-vertex attributes, as read from and written
/// to PLY (see io/ply.h) and converted from OBJ (see io/obj.h).
///
/// Every attribute array is either empty (absent) or has exactly one row per vertex.
///
/// Example: a single triangle with colours
///   Mesh m;
///   m.positions = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}};
///   m.colors = {{255, 0, 0}, {0, 255, 0}, {0, 0, 255}};
///   m.faces = {{0, 1, 2}};
///   m.validate("triangle");
struct Mesh {
  /// V: #V x 3 float32, vertex positions in metres.
  std::vector<std::array<float, 3>> positions;
  /// N: empty or #V x 3 float32, per-vertex normals (not required to be unit length).
  std::vector<std::array<float, 3>> normals;
  /// C: empty or #V x 3 uint8, per-vertex RGB colour (0..255).
  std::vector<std::array<uint8_t, 3>> colors;
  /// S: empty or #V int32, semantic class id per vertex.
  std::vector<int32_t> semantic;
  /// I: empty or #V int32, instance id per vertex (0 = no instance).
  std::vector<int32_t> instance;
  /// F: #F x 3 int32, 0-based vertex indices of each triangle; empty = point cloud.
  std::vector<std::array<int32_t, 3>> faces;

  /// Checks the invariants above: every non-empty attribute has #V rows, #V fits in int32,
  /// every face index is in [0, #V) and every position is finite. Throws InputError whose message
  /// starts with `what` (a file name or "<memory>") and names the array and row at fault.
  void validate(const std::string& what) const;
};

inline void Mesh::validate(const std::string& what) const {
  const size_t n = positions.size();
  P3D_CHECK_INPUT(n <= static_cast<size_t>(INT32_MAX), what, ": mesh has ", n,
                  " vertices, more than the int32 index limit");
  auto check_rows = [&](size_t rows, const char* array) {
    P3D_CHECK_INPUT(rows == 0 || rows == n, what, ": mesh ", array, " has ", rows,
                    " rows but there are ", n, " vertices");
  };
  check_rows(normals.size(), "normals");
  check_rows(colors.size(), "colors");
  check_rows(semantic.size(), "semantic");
  check_rows(instance.size(), "instance");
  for (size_t i = 0; i < n; ++i) {
    const auto& p = positions[i];
    P3D_CHECK_INPUT(std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]), what,
                    ": mesh vertex ", i, ": position (", p[0], ", ", p[1], ", ", p[2],
                    ") is not finite");
  }
  for (size_t f = 0; f < faces.size(); ++f) {
    for (int32_t idx : faces[f]) {
      P3D_CHECK_INPUT(idx >= 0 && static_cast<size_t>(idx) < n, what, ": mesh face ", f,
                      ": vertex index ", idx, " out of range [0, ", n, ")");
    }
  }
}

}  // namespace p3d::io
