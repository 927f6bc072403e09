// SPDX-License-Identifier: MIT
#include "core/labels.h"

namespace p3d {
namespace {
constexpr const char* kNames[kNumClasses] = {"free",  "cabinet", "bed",  "chair", "sofa",
                                             "table", "desk",    "dresser", "lamp", "other",
                                             "wall",  "floor",   "ceiling"};
// Chosen for contrast between neighbouring things; stuff in muted tones so objects stand out.
constexpr uint8_t kPalette[kNumClasses][3] = {
    {0, 0, 0},        // free
    {174, 199, 232},  // cabinet
    {255, 127, 14},   // bed
    {44, 160, 44},    // chair
    {214, 39, 40},    // sofa
    {148, 103, 189},  // table
    {140, 86, 75},    // desk
    {227, 119, 194},  // dresser
    {255, 221, 51},   // lamp
    {23, 190, 207},   // other
    {190, 190, 190},  // wall
    {120, 110, 100},  // floor
    {235, 235, 215},  // ceiling
};
}  // namespace

const char* class_name(int32_t c) { return (c >= 0 && c < kNumClasses) ? kNames[c] : "unknown"; }

std::array<uint8_t, 3> class_color(int32_t c) {
  if (c < 0 || c >= kNumClasses) return {255, 0, 255};
  return {kPalette[c][0], kPalette[c][1], kPalette[c][2]};
}

std::array<uint8_t, 3> instance_color(int32_t id) {
  if (id == 0) return {128, 128, 128};
  // Golden-ratio hue steps give well separated colours for small consecutive ids.
  const double hue = static_cast<double>((static_cast<uint32_t>(id) * 0.618033988749895)) -
                     static_cast<double>(static_cast<uint64_t>(static_cast<uint32_t>(id) * 0.618033988749895));
  const double h6 = hue * 6.0;
  const int sector = static_cast<int>(h6) % 6;
  const double f = h6 - static_cast<int>(h6);
  const double v = 0.95, s = 0.75;
  const double p = v * (1 - s), q = v * (1 - s * f), t = v * (1 - s * (1 - f));
  double r = v, g = t, b = p;
  switch (sector) {
    case 0: r = v; g = t; b = p; break;
    case 1: r = q; g = v; b = p; break;
    case 2: r = p; g = v; b = t; break;
    case 3: r = p; g = q; b = v; break;
    case 4: r = t; g = p; b = v; break;
    default: r = v; g = p; b = q; break;
  }
  return {static_cast<uint8_t>(r * 255), static_cast<uint8_t>(g * 255), static_cast<uint8_t>(b * 255)};
}

}  // namespace p3d
