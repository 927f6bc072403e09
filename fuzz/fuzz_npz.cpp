// SPDX-License-Identifier: MIT
// libFuzzer target for the zip reader and the .npz decoder: arbitrary bytes must either decode
// or throw InputError; every member is tried on its own (raw and as .npy), then the whole archive.
#include <cstdint>
#include <cstdlib>
#include <string>
#include <vector>

#include "core/error.h"
#include "io/npy.h"
#include "io/npz.h"
#include "io/zip.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  try {
    const p3d::io::ZipReader zip(data, size, "<fuzz>");
    for (const std::string& name : zip.names()) {
      try {
        const std::vector<uint8_t> raw = zip.read(name);
        if (raw.size() != zip.entry(name).uncompressed_size) std::abort();
      } catch (const p3d::InputError&) {
      }
    }
    const p3d::io::NpzReader npz(data, size, "<fuzz>");
    for (const std::string& key : npz.keys()) {
      try {
        const p3d::io::NdArray a = npz.read(key);
        if (a.data.size() != static_cast<size_t>(a.numel()) * p3d::io::dtype_size(a.dtype))
          std::abort();
      } catch (const p3d::InputError&) {
      }
    }
    const auto all = p3d::io::decode_npz(data, size, "<fuzz>");
    // A decodable archive re-encodes to one that decodes to the same arrays.
    std::vector<p3d::io::NpzMember> members;
    for (const auto& [key, arr] : all) members.push_back({key, &arr, false});
    for (bool compressed : {false, true}) {
      const std::vector<uint8_t> bytes = p3d::io::encode_npz(members, compressed);
      const auto back = p3d::io::decode_npz(bytes.data(), bytes.size(), "<re-encoded>");
      if (back.size() != all.size()) std::abort();
      for (const auto& [key, arr] : all)
        if (back.at(key).data != arr.data || back.at(key).shape != arr.shape) std::abort();
    }
  } catch (const p3d::InputError&) {
  }
  return 0;
}
