// SPDX-License-Identifier: MIT
// Helpers shared by the test suites.
#pragma once

#include <gtest/gtest.h>

#include <sys/wait.h>

#include <array>
#include <cstdint>
#include <cstdio>
#include <fstream>
#include <initializer_list>
#include <iterator>
#include <optional>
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

/// The bytes of a file as a string ("" when it cannot be opened).
inline std::string file_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

/// An array of the given type with random bytes (bool as 0/1), float bit patterns included.
inline io::NdArray random_array(io::DType dtype, std::vector<int64_t> shape, std::mt19937& rng) {
  io::NdArray a(dtype, std::move(shape));
  for (uint8_t& b : a.data) b = static_cast<uint8_t>(rng());
  if (dtype == io::DType::kBool)
    for (uint8_t& b : a.data) b &= 1;
  return a;
}

/// Tags for with_exif; each absent one is not written. `*_type`: the TIFF type written (3 =
/// SHORT, the standard's; others test readers that check it), one component either way.
struct ExifTags {
  std::optional<uint16_t> orientation;  // 0x0112, IFD0
  uint16_t orientation_type = 3;
  std::optional<uint16_t> focal_35mm;  // FocalLengthIn35mmFilm 0xA405, in the Exif sub-IFD
  uint16_t focal_type = 3;
  bool focal_in_ifd0 = false;  // instead, where the standard does not put it
  bool big_endian = false;     // Motorola ("MM") instead of Intel ("II") byte order
};

/// A JPEG with an APP1 Exif segment (after the JFIF APP0): IFD0 holding the orientation and,
/// when the focal length goes to the Exif sub-IFD, the ExifIFDPointer (0x8769) to it.
inline std::vector<uint8_t> with_exif(const std::vector<uint8_t>& jpg, const ExifTags& tags) {
  std::vector<uint8_t> tiff;
  const bool be = tags.big_endian;
  auto u16 = [&](uint16_t v) {
    if (be) tiff.insert(tiff.end(), {static_cast<uint8_t>(v >> 8), static_cast<uint8_t>(v)});
    else tiff.insert(tiff.end(), {static_cast<uint8_t>(v), static_cast<uint8_t>(v >> 8)});
  };
  auto u32 = [&](uint32_t v) {
    if (be) { u16(static_cast<uint16_t>(v >> 16)); u16(static_cast<uint16_t>(v)); }
    else { u16(static_cast<uint16_t>(v)); u16(static_cast<uint16_t>(v >> 16)); }
  };
  struct Entry { uint16_t tag, type; uint32_t value; };  // one component; a SHORT left in the field
  auto entry = [&](const Entry& e) {
    u16(e.tag);
    u16(e.type);
    u32(1);
    if (e.type == 4) u32(e.value);
    else { u16(static_cast<uint16_t>(e.value)); u16(0); }
  };
  const bool sub_ifd = tags.focal_35mm && !tags.focal_in_ifd0;
  std::vector<Entry> ifd0;  // ascending tags, as TIFF wants
  if (tags.orientation) ifd0.push_back({0x0112, tags.orientation_type, *tags.orientation});
  const uint32_t sub_offset = 8 + 2 + 12 * static_cast<uint32_t>(ifd0.size() + (sub_ifd ? 1 : 0)) + 4;
  if (sub_ifd) ifd0.push_back({0x8769, 4, sub_offset});
  if (tags.focal_35mm && tags.focal_in_ifd0) ifd0.push_back({0xA405, tags.focal_type, *tags.focal_35mm});
  tiff.insert(tiff.end(), be ? std::initializer_list<uint8_t>{'M', 'M'} : std::initializer_list<uint8_t>{'I', 'I'});
  u16(42);
  u32(8);  // IFD0 right after the header
  u16(static_cast<uint16_t>(ifd0.size()));
  for (const Entry& e : ifd0) entry(e);
  u32(0);  // no next IFD
  if (sub_ifd) {
    EXPECT_EQ(tiff.size(), sub_offset);
    u16(1);
    entry({0xA405, tags.focal_type, *tags.focal_35mm});
    u32(0);
  }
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

/// A JPEG whose Exif data holds only the orientation `value` (as TIFF type `type`).
inline std::vector<uint8_t> with_exif_orientation(const std::vector<uint8_t>& jpg, uint16_t value, bool big_endian,
                                                  uint16_t type = 3) {
  ExifTags tags;
  tags.orientation = value;
  tags.orientation_type = type;
  tags.big_endian = big_endian;
  return with_exif(jpg, tags);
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
