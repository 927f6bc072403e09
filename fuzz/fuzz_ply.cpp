// SPDX-License-Identifier: MIT
// libFuzzer entry point for the PLY reader: decode, and re-encode whatever decodes (the writer
// must accept every mesh the reader returns).
#include <cstddef>
#include <cstdint>

#include "core/error.h"
#include "io/ply.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  try {
    const p3d::io::Mesh mesh = p3d::io::decode_ply(data, size, "<memory>");
    const std::vector<uint8_t> enc = p3d::io::encode_ply(mesh, p3d::io::PlyFormat::kAscii);
    p3d::io::decode_ply(enc.data(), enc.size(), "<memory>");
  } catch (const p3d::InputError&) {
  }
  return 0;
}
