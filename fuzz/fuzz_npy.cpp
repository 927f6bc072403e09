// SPDX-License-Identifier: MIT
// libFuzzer target for the .npy decoder: arbitrary bytes must either decode or throw InputError;
// whatever decodes must survive an encode/decode round trip unchanged.
#include <cstdint>
#include <cstdlib>
#include <vector>

#include "core/error.h"
#include "io/npy.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  p3d::io::NdArray a;
  try {
    a = p3d::io::decode_npy(data, size, "<fuzz>");
  } catch (const p3d::InputError&) {
    return 0;
  }
  if (a.data.size() != static_cast<size_t>(a.numel()) * p3d::io::dtype_size(a.dtype)) std::abort();
  for (bool fortran : {false, true}) {
    const std::vector<uint8_t> bytes = p3d::io::encode_npy(a, fortran);
    const p3d::io::NdArray b = p3d::io::decode_npy(bytes.data(), bytes.size(), "<re-encoded>");
    if (b.dtype != a.dtype || b.shape != a.shape || b.data != a.data) std::abort();
  }
  return 0;
}
