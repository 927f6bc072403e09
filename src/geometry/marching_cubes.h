// SPDX-License-Identifier: MIT
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include "io/mesh.h"

namespace p3d::geometry {

/// Marching cubes on a scalar volume `values` ([D0, D1, D2] float32, row-major, flat index
/// (x * D1 + y) * D2 + z). A grid point is inside when its value is < iso (the thin shell
/// |d| < 1 of an unsigned distance at iso 1; the negative side of a signed distance at iso 0).
/// Returns a mesh whose positions are continuous grid coordinates (voxel (i, j, k) at (i, j, k)),
/// with one vertex per intersected grid edge shared by its faces, triangles wound counter-clockwise
/// seen from outside (normals point towards larger values).
///
/// The case table is generated at start-up from first principles (no copied table): on every
/// cube face, the crossings are joined so that each run of inside corners is cut off by its own
/// segment (an ambiguous face separates its two inside corners), the segments are chained into
/// closed loops and each loop is triangulated (see MarchingCubesLoop). Since the face rule depends on the face's four
/// values only, neighbouring cubes agree on every shared face: the output is watertight (every edge
/// has exactly two faces) wherever the inside region does not reach the volume's border.
io::Mesh marching_cubes(const float* values, const std::array<int64_t, 3>& dims, float iso);

/// One closed loop of the generated case table: the cube edges (ids 0..11) its crossings lie on,
/// in order (counter-clockwise seen from outside). Triangulated as a fan from edges[0], unless
/// `centre`: then as a fan around an extra vertex at the mean of the loop's vertices. The apex
/// is chosen so that no fan diagonal joins two crossings on one cube face (such a diagonal lies
/// in the face and could be shared with the neighbouring cube's triangles: a non-manifold edge);
/// loops without such an apex take the centre vertex.
struct MarchingCubesLoop {
  std::vector<int8_t> edges;
  bool centre = false;
};

/// The generated case table: the loops for each of the 256 inside-corner masks (bit i = corner
/// (i & 1, (i >> 1) & 1, (i >> 2) & 1) inside). Edge e joins corners marching_cubes_edge_corners(e).
const std::vector<MarchingCubesLoop>& marching_cubes_case(int mask);
std::array<int, 2> marching_cubes_edge_corners(int edge);

}  // namespace p3d::geometry
