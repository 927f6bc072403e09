// SPDX-License-Identifier: MIT
#include <ImfChannelList.h>
#include <ImfCompression.h>
#include <ImfFrameBuffer.h>
#include <ImfHeader.h>
#include <ImfInputFile.h>
#include <ImfOutputFile.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "test_util.h"
#include <half.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "core/atomic_file.h"
#include "core/error.h"
#include "io/exr.h"

namespace p3d::io {
namespace {

using ::testing::HasSubstr;

std::string fixture(const std::string& name) { return std::string(P3D_TEST_DATA_DIR) + "/image/" + name; }

std::string temp_path(const std::string& name) {
  const std::string dir = ::testing::TempDir() + "p3d_test_exr";
  make_directories(dir);
  return dir + "/" + name;
}

using p3d::test::input_error_of;

uint32_t float_bits(float f) {
  uint32_t u = 0;
  std::memcpy(&u, &f, 4);
  return u;
}

// Offset of the value of header attribute `name` in an EXR byte stream (single-part).
size_t attribute_value_offset(const std::vector<uint8_t>& exr, const std::string& name) {
  const std::string key = name + '\0';
  for (size_t i = 8; i + key.size() < exr.size(); ++i) {
    if (std::memcmp(&exr[i], key.data(), key.size()) == 0) {
      size_t p = i + key.size();
      while (p < exr.size() && exr[p] != 0) ++p;  // type name
      return p + 1 + 4;                           // NUL, 4-byte size
    }
  }
  ADD_FAILURE() << "attribute " << name << " not found";
  return 0;
}

int32_t load_size(const std::vector<uint8_t>& b, size_t at) {
  return static_cast<int32_t>(uint32_t{b[at]} | uint32_t{b[at + 1]} << 8 | uint32_t{b[at + 2]} << 16 |
                              uint32_t{b[at + 3]} << 24);
}

void put_le32(std::vector<uint8_t>& b, size_t at, int32_t v) {
  const uint32_t u = static_cast<uint32_t>(v);
  for (int i = 0; i < 4; ++i) b[at + static_cast<size_t>(i)] = static_cast<uint8_t>(u >> (8 * i));
}

// ------------------------------------------------------------------------------------------
// Fixtures written with the OpenEXR API / exrmaketiled / exrmultipart (see README.md)
// ------------------------------------------------------------------------------------------

void expect_z_half_window(const ImageF& img) {
  ASSERT_EQ(img.width, 5);
  ASSERT_EQ(img.height, 4);
  ASSERT_EQ(img.channels, 1);
  for (int y = 0; y < 4; ++y) {
    for (int x = 0; x < 5; ++x) {
      const float expected = (x == 4 && y == 3) ? 65504.0f : 0.5f + 0.25f * x + 1.0f * y;
      EXPECT_EQ(img.at(y, x), expected) << y << "," << x;
    }
  }
}

TEST(Exr, HalfZPizWithDataWindowOffset) {
  std::string channel;
  const ImageF img = read_exr_depth(fixture("z_half_piz_window.exr"), &channel);
  EXPECT_EQ(channel, "Z");
  expect_z_half_window(img);
}

TEST(Exr, TiledRle) {
  std::string channel;
  const ImageF img = read_exr_depth(fixture("z_half_tiled_rle.exr"), &channel);
  EXPECT_EQ(channel, "Z");
  expect_z_half_window(img);
}

TEST(Exr, RgbFloatZipPicksR) {
  std::string channel;
  const ImageF img = read_exr_depth(fixture("rgb_float_zip.exr"), &channel);
  EXPECT_EQ(channel, "R");
  ASSERT_EQ(img.width, 4);
  ASSERT_EQ(img.height, 3);
  for (int y = 0; y < 3; ++y)
    for (int x = 0; x < 4; ++x) EXPECT_EQ(img.at(y, x), 1.5f + x + 10.0f * y + 0.001f);
}

TEST(Exr, BlenderLayerPrefixedDepth) {
  std::string channel;
  const ImageF img = read_exr_depth(fixture("blender_layers_none.exr"), &channel);
  EXPECT_EQ(channel, "View Layer.Depth.Z");  // preferred over "View Layer.Combined.R"
  ASSERT_EQ(img.width, 3);
  ASSERT_EQ(img.height, 2);
  for (int y = 0; y < 2; ++y)
    for (int x = 0; x < 3; ++x) EXPECT_EQ(img.at(y, x), 2.0f + x + 0.5f * y);
}

TEST(Exr, SingleUintChannelWhateverItsName) {
  std::string channel;
  const ImageF img = read_exr_depth(fixture("uint_pxr24.exr"), &channel);
  EXPECT_EQ(channel, "object_index");
  EXPECT_EQ(img.data, (std::vector<float>{0.0f, 1.0f, 123456.0f, 16777216.0f}));
}

TEST(Exr, NoDepthChannelListsNames) {
  const std::string path = fixture("no_depth.exr");
  const std::string msg = input_error_of([&] { read_exr_depth(path); });
  EXPECT_THAT(msg, HasSubstr(path + ": OpenEXR file has no depth channel"));
  EXPECT_THAT(msg, HasSubstr("channels found: 'B', 'G'"));
}

TEST(Exr, MultiPartRejected) {
  const std::string path = fixture("multipart.exr");
  EXPECT_THAT(input_error_of([&] { read_exr_depth(path); }),
              HasSubstr(path + ": multi-part OpenEXR files are not supported"));
}

// Writes a 2x1 FLOAT file with the given channels (channel i holds the value i) with the OpenEXR
// API, to test channel selection independently of write_exr_depth.
std::string write_channels(const std::string& file, const std::vector<std::string>& names) {
  const std::string path = temp_path(file);
  Imf::Header header(2, 1);
  std::vector<std::vector<float>> values;
  for (size_t i = 0; i < names.size(); ++i) {
    header.channels().insert(names[i], Imf::Channel(Imf::FLOAT));
    values.emplace_back(2, static_cast<float>(i));
  }
  Imf::OutputFile out(path.c_str(), header);
  Imf::FrameBuffer fb;
  for (size_t i = 0; i < names.size(); ++i) {
    fb.insert(names[i], Imf::Slice(Imf::FLOAT, reinterpret_cast<char*>(values[i].data()), 4, 8));
  }
  out.setFrameBuffer(fb);
  out.writePixels(1);
  return path;
}

TEST(Exr, ChannelPreferenceOrder) {
  struct Case {
    std::vector<std::string> names;
    std::string expected;
  };
  const std::vector<Case> cases = {
      {{"V", "Y", "depth"}, "Y"},
      {{"R", "layer.Z"}, "layer.Z"},
      {{"B", "G", "V"}, "V"},
      {{"depth", "V"}, "depth"},
      {{"b.depth", "a.depth", "G"}, "a.depth"},
      {{"A", "View Layer.Depth"}, "View Layer.Depth"},
      {{"Y", "R"}, "R"},
  };
  int n = 0;
  for (const Case& c : cases) {
    const std::string path = write_channels("pref" + std::to_string(n++) + ".exr", c.names);
    std::string used;
    const ImageF img = read_exr_depth(path, &used);
    EXPECT_EQ(used, c.expected);
    size_t index = 0;
    while (c.names[index] != c.expected) ++index;
    EXPECT_EQ(img.data, (std::vector<float>{static_cast<float>(index), static_cast<float>(index)}));
  }
  // Names are case-sensitive and only whole components match.
  const std::string path = write_channels("pref_none.exr", {"z", "Zed", "r"});
  EXPECT_THAT(input_error_of([&] { read_exr_depth(path); }), HasSubstr("channels found: 'Zed', 'r', 'z'"));
}

// ------------------------------------------------------------------------------------------
// Round trips through write_exr_depth
// ------------------------------------------------------------------------------------------

ImageF random_depth(int w, int h, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> dist(-10.0f, 1000.0f);
  ImageF img(w, h, 1);
  for (auto& v : img.data) v = dist(rng);
  img.data[0] = std::numeric_limits<float>::infinity();
  img.data[1] = 0.0f;
  img.data[2] = std::numeric_limits<float>::denorm_min();
  img.data[3] = std::numeric_limits<float>::quiet_NaN();
  return img;
}

TEST(ExrRoundTrip, FloatBitExact) {
  const ImageF img = random_depth(37, 29, 1);
  const std::string path = temp_path("depth.exr");
  write_exr_depth(path, img);
  std::string channel;
  const ImageF back = read_exr_depth(path, &channel);
  EXPECT_EQ(channel, "Z");
  ASSERT_EQ(back.width, 37);
  ASSERT_EQ(back.height, 29);
  ASSERT_EQ(back.channels, 1);
  for (size_t i = 0; i < img.data.size(); ++i) ASSERT_EQ(float_bits(back.data[i]), float_bits(img.data[i])) << i;
  // The file is what the API documents: one FLOAT channel, ZIP, scanline, window at the origin.
  Imf::InputFile file(path.c_str());
  EXPECT_EQ(file.header().compression(), Imf::ZIP_COMPRESSION);
  EXPECT_FALSE(file.header().hasTileDescription());
  EXPECT_EQ(file.header().dataWindow().min, Imath::V2i(0, 0));
  EXPECT_EQ(file.header().dataWindow().max, Imath::V2i(36, 28));
  ASSERT_NE(file.header().channels().findChannel("Z"), nullptr);
  EXPECT_EQ(file.header().channels().findChannel("Z")->type, Imf::FLOAT);
  for (const auto& entry : std::filesystem::directory_iterator(std::filesystem::path(path).parent_path())) {
    EXPECT_EQ(entry.path().string().find(".tmp."), std::string::npos) << entry.path();
  }
}

TEST(ExrRoundTrip, HalfWithinHalfPrecision) {
  ImageF img = random_depth(16, 9, 2);
  img.data[4] = 1e6f;  // beyond half range
  const std::string path = temp_path("depth_half.exr");
  write_exr_depth(path, img, "depth", true);
  std::string channel;
  const ImageF back = read_exr_depth(path, &channel);
  EXPECT_EQ(channel, "depth");
  ASSERT_EQ(back.data.size(), img.data.size());
  for (size_t i = 0; i < img.data.size(); ++i) {
    const float v = img.data[i];
    if (std::isnan(v)) {
      EXPECT_TRUE(std::isnan(back.data[i]));
      continue;
    }
    EXPECT_EQ(back.data[i], static_cast<float>(half(v))) << i;  // round to nearest half
    if (std::isfinite(v) && std::fabs(v) <= 65504.0f && std::fabs(v) >= 6.1e-5f) {
      EXPECT_LE(std::fabs(back.data[i] - v), std::fabs(v) * (1.0f / 2048.0f)) << i;
    }
  }
  EXPECT_TRUE(std::isinf(back.data[4]));
  Imf::InputFile file(path.c_str());
  EXPECT_EQ(file.header().channels().findChannel("depth")->type, Imf::HALF);
}

TEST(ExrRoundTrip, EncodeMatchesWrittenFile) {
  const ImageF img = random_depth(8, 8, 3);
  const std::string path = temp_path("same.exr");
  write_exr_depth(path, img);
  EXPECT_EQ(read_file_bytes(path), encode_exr_depth(img));
}

TEST(ExrWrite, RejectsBadInput) {
  EXPECT_THAT(input_error_of([] { encode_exr_depth(ImageF()); }), HasSubstr("image size 0x0 out of range"));
  EXPECT_THAT(input_error_of([] { write_exr_depth(temp_path("rgb.exr"), ImageF(2, 2, 3)); }),
              HasSubstr("rgb.exr: cannot write OpenEXR depth: 3 channels (expected 1)"));
  ImageF short_data(3, 3, 1);
  short_data.data.resize(5);
  EXPECT_THAT(input_error_of([&] { encode_exr_depth(short_data); }), HasSubstr("data has 5 samples, expected 3x3"));
  EXPECT_THAT(input_error_of([] { encode_exr_depth(ImageF(2, 2, 1), ""); }), HasSubstr("invalid OpenEXR channel"));
  EXPECT_THAT(input_error_of([] { write_exr_depth(temp_path("missing_dir/d.exr"), ImageF(2, 2, 1)); }),
              HasSubstr("missing_dir/d.exr"));
}

// ------------------------------------------------------------------------------------------
// Corrupt, truncated and wrong-kind input
// ------------------------------------------------------------------------------------------

TEST(ExrErrors, MissingFile) {
  const std::string path = fixture("missing.exr");
  EXPECT_THAT(input_error_of([&] { read_exr_depth(path); }), HasSubstr(path + ": file not found"));
}

TEST(ExrErrors, WrongKind) {
  const std::string png = fixture("rgb8.png");
  EXPECT_THAT(input_error_of([&] { read_exr_depth(png); }), HasSubstr(png + ": not an OpenEXR file"));
  const std::string jpg = fixture("baseline.jpg");
  EXPECT_THAT(input_error_of([&] { read_exr_depth(jpg); }), HasSubstr(jpg + ": not an OpenEXR file"));
  EXPECT_THAT(input_error_of([] { decode_exr_depth(nullptr, 0, "<memory>"); }),
              HasSubstr("<memory>: not an OpenEXR file (0 bytes)"));
}

TEST(ExrErrors, TruncatedFilesThrow) {
  for (const char* name : {"z_half_piz_window.exr", "rgb_float_zip.exr", "blender_layers_none.exr", "uint_pxr24.exr",
                           "z_half_tiled_rle.exr"}) {
    const std::vector<uint8_t> full = read_file_bytes(fixture(name));
    for (size_t n = 0; n < full.size(); ++n) {
      const std::string msg = input_error_of([&] { decode_exr_depth(full.data(), n, "cut.exr"); });
      ASSERT_THAT(msg, HasSubstr("cut.exr: ")) << name << " cut at " << n;
    }
  }
}

TEST(ExrErrors, CorruptPixelData) {
  std::vector<uint8_t> exr = read_file_bytes(fixture("rgb_float_zip.exr"));
  // Overwrite the tail of the single ZIP chunk (the last bytes of the file).
  for (size_t i = exr.size() - 16; i < exr.size(); ++i) exr[i] ^= 0xa5;
  EXPECT_THAT(input_error_of([&] { decode_exr_depth(exr.data(), exr.size(), "bad.exr"); }),
              HasSubstr("bad.exr: corrupt OpenEXR file: "));
}

TEST(ExrErrors, HugeDataWindowRejected) {
  const std::vector<uint8_t> orig = read_file_bytes(fixture("rgb_float_zip.exr"));
  const size_t dw = attribute_value_offset(orig, "dataWindow");
  std::vector<uint8_t> exr = orig;
  put_le32(exr, dw + 8, 99999);  // max.x
  EXPECT_THAT(input_error_of([&] { decode_exr_depth(exr.data(), exr.size(), "wide.exr"); }), HasSubstr("wide.exr: "));
  exr = orig;
  put_le32(exr, dw + 8, 16383);   // max.x: 16384 wide
  put_le32(exr, dw + 12, 16383);  // max.y: 16384 high
  EXPECT_THAT(input_error_of([&] { decode_exr_depth(exr.data(), exr.size(), "big.exr"); }),
              HasSubstr("big.exr: OpenEXR data window 16384x16384 needs 1024 chunks, more than a file of"));
  // A wider window over the same one-chunk pixel data passes the size checks; OpenEXR 3.1
  // zero-fills what the short chunk lacks rather than throwing. Either outcome is acceptable,
  // a crash or an over-read is not (the sanitizer build and the fuzzer check that).
  exr = orig;
  put_le32(exr, dw + 0, 5);      // min.x
  put_le32(exr, dw + 8, 16383);  // max.x: 16379 x 3
  try {
    const ImageF img = decode_exr_depth(exr.data(), exr.size(), "mid.exr");
    EXPECT_EQ(img.width, 16379);
    EXPECT_EQ(img.height, 3);
  } catch (const InputError& e) {
    EXPECT_THAT(std::string(e.what()), HasSubstr("mid.exr: "));
  }
  exr = orig;
  put_le32(exr, dw + 0, 10);  // min.x = 10 > max.x = 3
  EXPECT_THAT(input_error_of([&] { decode_exr_depth(exr.data(), exr.size(), "neg.exr"); }), HasSubstr("neg.exr: "));
}

TEST(ExrErrors, HeaderAttributeSizesChecked) {
  const std::vector<uint8_t> orig = read_file_bytes(fixture("rgb_float_zip.exr"));
  const size_t value = attribute_value_offset(orig, "pixelAspectRatio");
  std::vector<uint8_t> exr = orig;
  put_le32(exr, value - 4, 0x7fffffff);  // declared value size
  EXPECT_THAT(input_error_of([&] { decode_exr_depth(exr.data(), exr.size(), "attr.exr"); }),
              HasSubstr("attr.exr: OpenEXR header attribute 'pixelAspectRatio' declares 2147483647 bytes, but only"));
  exr = orig;
  put_le32(exr, value - 4, 5);
  EXPECT_THAT(input_error_of([&] { decode_exr_depth(exr.data(), exr.size(), "attr.exr"); }),
              HasSubstr("attr.exr: OpenEXR header attribute 'pixelAspectRatio' of type float (5 bytes): wrong size"));
  exr = orig;
  const size_t channels = attribute_value_offset(orig, "channels");
  put_le32(exr, channels - 4, load_size(orig, channels - 4) - 1);
  EXPECT_THAT(input_error_of([&] { decode_exr_depth(exr.data(), exr.size(), "ch.exr"); }),
              HasSubstr("ch.exr: OpenEXR header truncated in channel name in attribute 'channels'"));
}

TEST(ExrErrors, ZeroTileSizeRejected) {
  std::vector<uint8_t> exr = read_file_bytes(fixture("z_half_tiled_rle.exr"));
  const size_t tiles = attribute_value_offset(exr, "tiles");
  put_le32(exr, tiles, 0);  // xSize
  EXPECT_THAT(input_error_of([&] { decode_exr_depth(exr.data(), exr.size(), "tile.exr"); }), HasSubstr("tile.exr: "));
}

}  // namespace
}  // namespace p3d::io
