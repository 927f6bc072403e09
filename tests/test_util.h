// SPDX-License-Identifier: MIT
// Helpers shared by the test suites.
#pragma once

#include <gtest/gtest.h>

#include <sys/wait.h>

#include <array>
#include <cstdint>
#include <cstdio>
#include <initializer_list>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "core/error.h"
#include "io/ndarray.h"

namespace p3d::test {

/// The InputError message of f(); adds a test failure and returns "" when f() throws none.
template <class F>
std::string input_error_of(F&& f) {
  try {
    std::forward<F>(f)();
  } catch (const InputError& e) {
    return e.what();
  }
  ADD_FAILURE() << "expected InputError";
  return "";
}

/// An array of the given type with random bytes (bool as 0/1), float bit patterns included.
inline io::NdArray random_array(io::DType dtype, std::vector<int64_t> shape, std::mt19937& rng) {
  io::NdArray a(dtype, std::move(shape));
  for (uint8_t& b : a.data) b = static_cast<uint8_t>(rng());
  if (dtype == io::DType::kBool)
    for (uint8_t& b : a.data) b &= 1;
  return a;
}

/// A JPEG with an APP1 Exif segment (after the JFIF APP0) holding one IFD0 entry: tag 0x0112,
/// `type` (3 = SHORT), one component of `value`, in Intel ("II") or Motorola ("MM") byte order.
inline std::vector<uint8_t> with_exif_orientation(const std::vector<uint8_t>& jpg, uint16_t value, bool big_endian,
                                           uint16_t type = 3) {
  std::vector<uint8_t> tiff;
  auto u16 = [&](uint16_t v) {
    if (big_endian) tiff.insert(tiff.end(), {static_cast<uint8_t>(v >> 8), static_cast<uint8_t>(v)});
    else tiff.insert(tiff.end(), {static_cast<uint8_t>(v), static_cast<uint8_t>(v >> 8)});
  };
  auto u32 = [&](uint32_t v) {
    if (big_endian) { u16(static_cast<uint16_t>(v >> 16)); u16(static_cast<uint16_t>(v)); }
    else { u16(static_cast<uint16_t>(v)); u16(static_cast<uint16_t>(v >> 16)); }
  };
  tiff.insert(tiff.end(), big_endian ? std::initializer_list<uint8_t>{'M', 'M'} : std::initializer_list<uint8_t>{'I', 'I'});
  u16(42);
  u32(8);       // IFD0 right after the header
  u16(1);       // one entry
  u16(0x0112);  // Orientation
  u16(type);
  u32(1);
  u16(value);
  u16(0);  // the 4-byte value field's padding
  u32(0);  // no next IFD
  std::vector<uint8_t> payload{'E', 'x', 'i', 'f', 0, 0};
  payload.insert(payload.end(), tiff.begin(), tiff.end());
  const size_t length = payload.size() + 2;
  std::vector<uint8_t> segment{0xff, 0xe1, static_cast<uint8_t>(length >> 8), static_cast<uint8_t>(length)};
  segment.insert(segment.end(), payload.begin(), payload.end());
  EXPECT_TRUE(jpg.size() > 6 && jpg[2] == 0xff && jpg[3] == 0xe0) << "encode_jpeg writes a JFIF APP0 first";
  const size_t after_app0 = 4 + (size_t{jpg[4]} << 8 | jpg[5]);
  std::vector<uint8_t> out(jpg.begin(), jpg.begin() + static_cast<std::ptrdiff_t>(after_app0));
  out.insert(out.end(), segment.begin(), segment.end());
  out.insert(out.end(), jpg.begin() + static_cast<std::ptrdiff_t>(after_app0), jpg.end());
  return out;
}

/// Exit code and combined stdout + stderr of one run of the panoptic3d executable.
struct RunResult {
  int exit_code = -1;
  std::string output;
};

/// Runs `panoptic3d <args>` (the binary CMake built, P3D_CLI_PATH) through the shell.
inline RunResult run_cli(const std::string& args) {
  const std::string cmd = std::string(P3D_CLI_PATH) + " " + args + " 2>&1";
  RunResult r;
  FILE* pipe = ::popen(cmd.c_str(), "r");
  if (!pipe) return r;
  std::array<char, 4096> buf;
  size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), pipe)) > 0) r.output.append(buf.data(), n);
  const int status = ::pclose(pipe);
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

}  // namespace p3d::test
