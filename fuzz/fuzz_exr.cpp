// SPDX-License-Identifier: MIT
// libFuzzer target for the OpenEXR depth reader: decode_exr_depth must either succeed or throw
// p3d::InputError. A decoded image must survive a FLOAT round trip bit-exactly.
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <string>

#include "core/error.h"
#include "io/exr.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  try {
    std::string channel;
    const p3d::io::ImageF img = p3d::io::decode_exr_depth(data, size, "<fuzz>", &channel);
    if (img.channels != 1 || img.data.size() != static_cast<size_t>(img.width) * img.height || channel.empty()) {
      std::abort();
    }
    if (img.data.size() <= (1u << 16)) {
      const std::vector<uint8_t> exr = p3d::io::encode_exr_depth(img, channel);
      std::string channel2;
      const p3d::io::ImageF back = p3d::io::decode_exr_depth(exr.data(), exr.size(), "<re-encoded>", &channel2);
      if (channel2 != channel || back.data.size() != img.data.size() ||
          std::memcmp(back.data.data(), img.data.data(), img.data.size() * sizeof(float)) != 0) {
        std::abort();
      }
    }
  } catch (const p3d::InputError&) {
  }
  return 0;
}
