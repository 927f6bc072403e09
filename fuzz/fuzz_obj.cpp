// SPDX-License-Identifier: MIT
// libFuzzer entry point for the OBJ and MTL parsers. The input is split at the first NUL byte:
// the part before is the OBJ text, the part after is served as every mtllib file (and also
// parsed directly as MTL). Parsed models are converted with to_mesh.
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <string>

#include "core/error.h"
#include "io/obj.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const char* text = reinterpret_cast<const char*>(data);
  const void* nul = std::memchr(data, 0, size);
  const size_t split = nul ? static_cast<size_t>(static_cast<const uint8_t*>(nul) - data) : size;
  const std::string obj(text, split);
  const std::string mtl = split < size ? std::string(text + split + 1, size - split - 1) : "";
  try {
    p3d::io::parse_mtl(mtl, "<memory>.mtl");
  } catch (const p3d::InputError&) {
  }
  try {
    const p3d::io::ObjModel model =
        p3d::io::parse_obj(obj, "<memory>", [&](const std::string&) { return mtl; });
    p3d::io::to_mesh(model);
  } catch (const p3d::InputError&) {
  }
  return 0;
}
