// SPDX-License-Identifier: MIT
// libFuzzer target for the PNG/JPEG readers: decode_image_rgb8 and decode_png_u16 must either
// succeed or throw p3d::InputError. A decoded image must survive a PNG round trip bit-exactly.
// exif_orientation (libexif on the JPEG's APP1 segment) must return 1..8 for any bytes.
#include <cstdint>
#include <cstdlib>

#include "core/error.h"
#include "io/image.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const int orientation = p3d::io::exif_orientation(data, size);
  if (orientation < 1 || orientation > 8) std::abort();
  try {
    const p3d::io::Image8 img = p3d::io::decode_image_rgb8(data, size, "<fuzz>");
    if (img.channels != 3 || img.data.size() != static_cast<size_t>(img.width) * img.height * 3) std::abort();
    if (img.data.size() <= (1u << 16)) {
      const std::vector<uint8_t> png = p3d::io::encode_png(img);
      if (p3d::io::decode_image_rgb8(png.data(), png.size(), "<re-encoded>").data != img.data) std::abort();
    }
  } catch (const p3d::InputError&) {
  }
  try {
    const p3d::io::Image16 img = p3d::io::decode_png_u16(data, size, "<fuzz>");
    if (img.channels != 1 || img.data.size() != static_cast<size_t>(img.width) * img.height) std::abort();
    if (img.data.size() <= (1u << 16)) {
      const std::vector<uint8_t> png = p3d::io::encode_png(img);
      if (p3d::io::decode_png_u16(png.data(), png.size(), "<re-encoded>").data != img.data) std::abort();
    }
  } catch (const p3d::InputError&) {
  }
  return 0;
}
