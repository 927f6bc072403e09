// SPDX-License-Identifier: MIT
#pragma once

#include <array>
#include <cstdint>
#include <string>

namespace p3d {

/// Class ids of the 3D-Front / Matterport label set (paper, section "Data").
/// 0 is free space; 1..9 are "things" (objects with instances); 10..12 are "stuff".
enum ClassId : int32_t {
  kFreeSpace = 0,
  kCabinet = 1,
  kBed = 2,
  kChair = 3,
  kSofa = 4,
  kTable = 5,
  kDesk = 6,
  kDresser = 7,
  kLamp = 8,
  kOtherFurniture = 9,
  kWall = 10,
  kFloor = 11,
  kCeiling = 12,
};

constexpr int kNumClasses = 13;
constexpr int kFirstThingClass = 1;
constexpr int kLastThingClass = 9;

inline bool is_thing_class(int32_t c) { return c >= kFirstThingClass && c <= kLastThingClass; }
inline bool is_stuff_class(int32_t c) { return c >= kWall && c <= kCeiling; }

/// Lower-case class name ("free", "cabinet", ..., "ceiling"); "unknown" outside 0..12.
const char* class_name(int32_t c);

/// Fixed RGB palette for semantic classes (documented in the README). Ids outside 0..12 map to
/// magenta so that bad labels are visible.
std::array<uint8_t, 3> class_color(int32_t c);

/// A distinct colour for an instance id (deterministic hash; id 0 = grey).
std::array<uint8_t, 3> instance_color(int32_t id);

}  // namespace p3d
