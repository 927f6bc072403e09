// SPDX-License-Identifier: MIT
#pragma once

#include <cstdint>

#include "core/labels.h"

namespace p3d {

/// The kinds of surface the diagnostics split errors by: things (classes 1..9, one kind), then
/// each stuff class (wall, floor, ceiling). evaluate's visible-surface recall and evaluate-2d's
/// depth errors use the same kinds, so the two tables line up.
constexpr int kSurfaceKinds = 4;
inline constexpr const char* kSurfaceKindNames[kSurfaceKinds] = {"things", "wall", "floor", "ceiling"};

/// The kind of class `c` (index into kSurfaceKindNames), or -1 for free space and unknown ids.
inline int surface_kind(int32_t c) {
  if (is_thing_class(c)) return 0;
  if (is_stuff_class(c)) return 1 + (c - kWall);
  return -1;
}

}  // namespace p3d
