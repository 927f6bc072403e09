// SPDX-License-Identifier: MIT
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "test_util.h"
#include <png.h>
#include <zlib.h>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include "core/atomic_file.h"
#include "core/error.h"
#include "io/image.h"

namespace p3d::io {
namespace {

using ::testing::HasSubstr;

std::string fixture(const std::string& name) { return std::string(P3D_TEST_DATA_DIR) + "/image/" + name; }

std::string temp_path(const std::string& name) {
  const std::string dir = ::testing::TempDir() + "p3d_test_image";
  make_directories(dir);
  return dir + "/" + name;
}

using p3d::test::input_error_of;

void put_be32(uint8_t* p, uint32_t v) {
  p[0] = static_cast<uint8_t>(v >> 24);
  p[1] = static_cast<uint8_t>(v >> 16);
  p[2] = static_cast<uint8_t>(v >> 8);
  p[3] = static_cast<uint8_t>(v);
}

// Rewrites the IHDR chunk's width and height (and its CRC) of a PNG byte stream.
std::vector<uint8_t> with_png_size(std::vector<uint8_t> png, uint32_t w, uint32_t h) {
  put_be32(&png[16], w);
  put_be32(&png[20], h);
  put_be32(&png[29], static_cast<uint32_t>(crc32(0, &png[12], 17)));
  return png;
}

// Rewrites the SOF0/SOF2 frame size of a JPEG byte stream.
std::vector<uint8_t> with_jpeg_size(std::vector<uint8_t> jpg, uint16_t w, uint16_t h) {
  for (size_t i = 2; i + 9 < jpg.size(); ++i) {
    if (jpg[i] == 0xff && (jpg[i + 1] == 0xc0 || jpg[i + 1] == 0xc2)) {
      jpg[i + 5] = static_cast<uint8_t>(h >> 8);
      jpg[i + 6] = static_cast<uint8_t>(h);
      jpg[i + 7] = static_cast<uint8_t>(w >> 8);
      jpg[i + 8] = static_cast<uint8_t>(w);
      return jpg;
    }
  }
  ADD_FAILURE() << "no SOF marker";
  return jpg;
}

uint8_t scale16(uint16_t v) { return static_cast<uint8_t>(std::lround(v * 255.0 / 65535.0)); }

// ------------------------------------------------------------------------------------------
// PNG fixtures written by Pillow / a zlib-based writer (tests/data/image/make_fixtures.py)
// ------------------------------------------------------------------------------------------

TEST(ImagePng, Rgb8ExactValues) {
  const Image8 img = read_image_rgb8(fixture("rgb8.png"));
  ASSERT_EQ(img.width, 4);
  ASSERT_EQ(img.height, 3);
  ASSERT_EQ(img.channels, 3);
  ASSERT_EQ(img.data.size(), 36u);
  for (int y = 0; y < 3; ++y) {
    for (int x = 0; x < 4; ++x) {
      EXPECT_EQ(img.at(y, x, 0), 10 + 60 * x);
      EXPECT_EQ(img.at(y, x, 1), 5 + 80 * y);
      EXPECT_EQ(img.at(y, x, 2), 200 - 30 * x - 40 * y);
    }
  }
}

TEST(ImagePng, PaletteExpandsToRgbAndDropsTransparency) {
  const uint8_t pal[4][3] = {{255, 0, 0}, {0, 255, 0}, {0, 0, 255}, {17, 34, 51}};
  const Image8 img = read_image_rgb8(fixture("palette.png"));
  ASSERT_EQ(img.width, 4);
  ASSERT_EQ(img.height, 3);
  ASSERT_EQ(img.channels, 3);
  for (int y = 0; y < 3; ++y)
    for (int x = 0; x < 4; ++x)
      for (int c = 0; c < 3; ++c) EXPECT_EQ(img.at(y, x, c), pal[(x + y) % 4][c]) << y << "," << x;
}

TEST(ImagePng, PaletteAsU16GivesIndices) {
  const Image16 img = read_png_u16(fixture("palette.png"));
  ASSERT_EQ(img.width, 4);
  ASSERT_EQ(img.height, 3);
  ASSERT_EQ(img.channels, 1);
  for (int y = 0; y < 3; ++y)
    for (int x = 0; x < 4; ++x) EXPECT_EQ(img.at(y, x), (x + y) % 4);
}

TEST(ImagePng, GrayAlphaToRgb) {
  const Image8 img = read_image_rgb8(fixture("gray_alpha.png"));
  ASSERT_EQ(img.width, 3);
  ASSERT_EQ(img.height, 2);
  for (int y = 0; y < 2; ++y)
    for (int x = 0; x < 3; ++x)
      for (int c = 0; c < 3; ++c) EXPECT_EQ(img.at(y, x, c), 40 * (3 * y + x));
}

TEST(ImagePng, GrayAlphaRejectedAsU16) {
  const std::string path = fixture("gray_alpha.png");
  const std::string msg = input_error_of([&] { read_png_u16(path); });
  EXPECT_THAT(msg, HasSubstr(path));
  EXPECT_THAT(msg, HasSubstr("2 channels (gray+alpha)"));
}

TEST(ImagePng, Gray16ValuesUnchanged) {
  const Image16 img = read_png_u16(fixture("gray16.png"));
  ASSERT_EQ(img.width, 3);
  ASSERT_EQ(img.height, 2);
  ASSERT_EQ(img.channels, 1);
  EXPECT_EQ(img.data, (std::vector<uint16_t>{0, 1, 255, 256, 4000, 65535}));
}

TEST(ImagePng, Gray16ToRgb8Rounds) {
  const Image8 img = read_image_rgb8(fixture("gray16.png"));
  ASSERT_EQ(img.channels, 3);
  const std::vector<uint8_t> expected = {0, 0, 1, 1, 16, 255};  // round(v * 255 / 65535)
  for (int i = 0; i < 6; ++i)
    for (int c = 0; c < 3; ++c) EXPECT_EQ(img.at(i / 3, i % 3, c), expected[i]) << i;
}

TEST(ImagePng, Gray8AsU16AndRgb) {
  const std::vector<uint16_t> values = {0, 7, 100, 128, 254, 255};
  const Image16 g = read_png_u16(fixture("gray8.png"));
  EXPECT_EQ(g.data, values);
  const Image8 rgb = read_image_rgb8(fixture("gray8.png"));
  for (int i = 0; i < 6; ++i)
    for (int c = 0; c < 3; ++c) EXPECT_EQ(rgb.at(i / 3, i % 3, c), values[i]);
}

TEST(ImagePng, Gray1BitUnpackedAndScaled) {
  const Image16 g = read_png_u16(fixture("gray1.png"));
  const Image8 rgb = read_image_rgb8(fixture("gray1.png"));
  ASSERT_EQ(g.width, 9);
  ASSERT_EQ(g.height, 2);
  ASSERT_EQ(rgb.width, 9);
  for (int y = 0; y < 2; ++y) {
    for (int x = 0; x < 9; ++x) {
      const bool on = (x + y) % 3 == 0;
      EXPECT_EQ(g.at(y, x), on ? 1 : 0);
      EXPECT_EQ(rgb.at(y, x, 1), on ? 255 : 0);
    }
  }
}

TEST(ImagePng, Rgba8DropsAlpha) {
  const Image8 img = read_image_rgb8(fixture("rgba8.png"));
  ASSERT_EQ(img.channels, 3);
  EXPECT_EQ(img.data, (std::vector<uint8_t>{1, 2, 3, 40, 50, 60, 70, 80, 90, 250, 251, 252}));
  EXPECT_THAT(input_error_of([] { read_png_u16(fixture("rgba8.png")); }), HasSubstr("4 channels (RGBA)"));
  EXPECT_THAT(input_error_of([] { read_png_u16(fixture("rgb8.png")); }), HasSubstr("3 channels (RGB)"));
}

TEST(ImagePng, Rgba16ScaledTo8) {
  const uint16_t rgba16[4][4] = {
      {0, 128, 65535, 0}, {257, 32896, 32767, 1000}, {65280, 65407, 65408, 65535}, {1, 2, 3, 4}};
  const Image8 img = read_image_rgb8(fixture("rgba16.png"));
  ASSERT_EQ(img.width, 2);
  ASSERT_EQ(img.height, 2);
  for (int i = 0; i < 4; ++i)
    for (int c = 0; c < 3; ++c) EXPECT_EQ(img.at(i / 2, i % 2, c), scale16(rgba16[i][c])) << i << "," << c;
  EXPECT_EQ(img.at(0, 1, 1), 128);  // 32896 = 128 * 257
  EXPECT_EQ(img.at(0, 1, 2), 127);  // 32767 -> 127.498
}

TEST(ImagePng, Adam7Interlaced) {
  const Image8 img = read_image_rgb8(fixture("interlaced.png"));
  ASSERT_EQ(img.width, 9);
  ASSERT_EQ(img.height, 7);
  for (int y = 0; y < 7; ++y) {
    for (int x = 0; x < 9; ++x) {
      EXPECT_EQ(img.at(y, x, 0), x * 20);
      EXPECT_EQ(img.at(y, x, 1), y * 30);
      EXPECT_EQ(img.at(y, x, 2), (x * y) % 256);
    }
  }
}

TEST(ImagePng, KindChosenByMagicNotExtension) {
  const std::vector<uint8_t> png = read_file_bytes(fixture("rgb8.png"));
  const std::string path = temp_path("actually_png.jpg");
  write_file_atomic(path, png);
  const Image8 a = read_image_rgb8(path);
  const Image8 b = decode_image_rgb8(png.data(), png.size(), "<memory>");
  EXPECT_EQ(a.data, read_image_rgb8(fixture("rgb8.png")).data);
  EXPECT_EQ(b.data, a.data);
  const std::vector<uint8_t> jpg = read_file_bytes(fixture("baseline.jpg"));
  const std::string jpath = temp_path("actually_jpeg.png");
  write_file_atomic(jpath, jpg);
  EXPECT_EQ(read_image_rgb8(jpath).width, 16);
}

TEST(ImagePng, BadAncillaryCrcIsSilentlyIgnored) {
  std::vector<uint8_t> png = read_file_bytes(fixture("rgb8.png"));
  // Insert a tEXt chunk with a wrong CRC right after IHDR (8 + 25 bytes).
  const std::vector<uint8_t> text = {0, 0, 0, 3, 't', 'E', 'X', 't', 'a', 0, 'b', 0xde, 0xad, 0xbe, 0xef};
  png.insert(png.begin() + 33, text.begin(), text.end());
  ::testing::internal::CaptureStderr();
  const Image8 img = decode_image_rgb8(png.data(), png.size(), "x.png");
  const std::string err = ::testing::internal::GetCapturedStderr();
  EXPECT_EQ(err, "");
  EXPECT_EQ(img.data, read_image_rgb8(fixture("rgb8.png")).data);
}

// ------------------------------------------------------------------------------------------
// JPEG fixtures (Pillow)
// ------------------------------------------------------------------------------------------

void expect_quadrants(const Image8& img, int tol) {
  const int quad[2][2][3] = {{{200, 30, 30}, {30, 200, 30}}, {{30, 30, 200}, {128, 128, 128}}};
  ASSERT_EQ(img.width, 16);
  ASSERT_EQ(img.height, 16);
  ASSERT_EQ(img.channels, 3);
  for (int y = 0; y < 16; ++y)
    for (int x = 0; x < 16; ++x)
      for (int c = 0; c < 3; ++c) EXPECT_NEAR(img.at(y, x, c), quad[y / 8][x / 8][c], tol) << y << "," << x;
}

TEST(ImageJpeg, Baseline) { expect_quadrants(read_image_rgb8(fixture("baseline.jpg")), 3); }

TEST(ImageJpeg, Progressive) { expect_quadrants(read_image_rgb8(fixture("progressive.jpg")), 3); }

TEST(ImageJpeg, GrayscaleToRgb) {
  const Image8 img = read_image_rgb8(fixture("gray.jpg"));
  ASSERT_EQ(img.width, 16);
  ASSERT_EQ(img.height, 8);
  for (int y = 0; y < 8; ++y) {
    for (int x = 0; x < 16; ++x) {
      EXPECT_NEAR(img.at(y, x, 0), x < 8 ? 50 : 180, 2);
      EXPECT_EQ(img.at(y, x, 0), img.at(y, x, 1));
      EXPECT_EQ(img.at(y, x, 0), img.at(y, x, 2));
    }
  }
}

TEST(ImageJpeg, AdobeCmykToRgb) {
  const Image8 img = read_image_rgb8(fixture("cmyk.jpg"));
  ASSERT_EQ(img.width, 16);
  ASSERT_EQ(img.height, 8);
  for (int y = 0; y < 8; ++y) {
    for (int x = 0; x < 16; ++x) {
      if (x < 8) {
        EXPECT_NEAR(img.at(y, x, 0), 255, 3);
        EXPECT_NEAR(img.at(y, x, 1), 0, 3);
        EXPECT_NEAR(img.at(y, x, 2), 0, 3);
      } else {
        for (int c = 0; c < 3; ++c) EXPECT_NEAR(img.at(y, x, c), 127, 3);
      }
    }
  }
}

TEST(ImageJpeg, JpegRejectedAsU16) {
  const std::string path = fixture("baseline.jpg");
  const std::string msg = input_error_of([&] { read_png_u16(path); });
  EXPECT_THAT(msg, HasSubstr(path));
  EXPECT_THAT(msg, HasSubstr("is a JPEG file"));
}

// ------------------------------------------------------------------------------------------
// Round trips
// ------------------------------------------------------------------------------------------

Image8 random_image8(int w, int h, int c, uint32_t seed) {
  std::mt19937 rng(seed);
  Image8 img(w, h, c);
  for (auto& v : img.data) v = static_cast<uint8_t>(rng() & 0xff);
  return img;
}

TEST(ImageRoundTrip, Png8RgbBitExact) {
  const Image8 img = random_image8(37, 23, 3, 1);
  const std::string path = temp_path("rt_rgb.png");
  write_png(path, img);
  const Image8 back = read_image_rgb8(path);
  EXPECT_EQ(back.width, 37);
  EXPECT_EQ(back.height, 23);
  EXPECT_EQ(back.data, img.data);
  EXPECT_EQ(encode_png(img), read_file_bytes(path));
  // No temporary file is left next to the output.
  for (const auto& entry : std::filesystem::directory_iterator(std::filesystem::path(path).parent_path())) {
    EXPECT_EQ(entry.path().string().find(".tmp."), std::string::npos) << entry.path();
  }
}

TEST(ImageRoundTrip, Png8GrayBitExact) {
  const Image8 img = random_image8(19, 31, 1, 2);
  const std::vector<uint8_t> png = encode_png(img);
  const Image16 back = decode_png_u16(png.data(), png.size(), "<memory>");
  ASSERT_EQ(back.width, 19);
  ASSERT_EQ(back.height, 31);
  for (size_t i = 0; i < img.data.size(); ++i) ASSERT_EQ(back.data[i], img.data[i]) << i;
}

// The alpha channel is checked with libpng's simplified API, independent of our decoder.
TEST(ImageRoundTrip, Png8RgbaAndGrayAlphaBitExact) {
  for (int channels : {2, 4}) {
    const Image8 img = random_image8(13, 7, channels, 3 + channels);
    const std::vector<uint8_t> png = encode_png(img);
    png_image pi{};
    pi.version = PNG_IMAGE_VERSION;
    ASSERT_TRUE(png_image_begin_read_from_memory(&pi, png.data(), png.size())) << pi.message;
    EXPECT_EQ(pi.width, 13u);
    EXPECT_EQ(pi.height, 7u);
    pi.format = channels == 4 ? PNG_FORMAT_RGBA : PNG_FORMAT_GA;
    std::vector<uint8_t> back(PNG_IMAGE_SIZE(pi));
    ASSERT_TRUE(png_image_finish_read(&pi, nullptr, back.data(), 0, nullptr)) << pi.message;
    EXPECT_EQ(back, img.data) << channels;
    png_image_free(&pi);
  }
}

TEST(ImageRoundTrip, Png16GrayBitExact) {
  std::mt19937 rng(5);
  Image16 img(41, 17, 1);
  for (auto& v : img.data) v = static_cast<uint16_t>(rng() & 0xffff);
  img.at(0, 0) = 0;
  img.at(0, 1) = 65535;
  const std::string path = temp_path("rt_gray16.png");
  write_png(path, img);
  const std::vector<uint8_t> bytes = read_file_bytes(path);
  EXPECT_EQ(bytes[24], 16);  // IHDR bit depth
  EXPECT_EQ(bytes[25], 0);   // IHDR colour type gray
  const Image16 back = read_png_u16(path);
  EXPECT_EQ(back.width, 41);
  EXPECT_EQ(back.height, 17);
  EXPECT_EQ(back.data, img.data);
}

TEST(ImageRoundTrip, Png16RgbReadAs8Bit) {
  std::mt19937 rng(6);
  Image16 img(5, 4, 3);
  for (auto& v : img.data) v = static_cast<uint16_t>(rng() & 0xffff);
  const std::vector<uint8_t> png = encode_png(img);
  EXPECT_EQ(png[24], 16);
  EXPECT_EQ(png[25], 2);  // RGB
  const Image8 back = decode_image_rgb8(png.data(), png.size(), "<memory>");
  ASSERT_EQ(back.data.size(), img.data.size());
  for (size_t i = 0; i < img.data.size(); ++i) EXPECT_EQ(back.data[i], scale16(img.data[i])) << i;
}

TEST(ImageRoundTrip, JpegRgbWithinTolerance) {
  Image8 img(48, 32, 3);
  for (int y = 0; y < 32; ++y) {
    for (int x = 0; x < 48; ++x) {
      img.at(y, x, 0) = static_cast<uint8_t>(x * 5);
      img.at(y, x, 1) = static_cast<uint8_t>(y * 7);
      img.at(y, x, 2) = static_cast<uint8_t>(128 + 60 * std::sin(0.2 * (x + y)));
    }
  }
  const std::string path = temp_path("rt.jpg");
  write_jpeg(path, img, 95);
  const Image8 back = read_image_rgb8(path);
  ASSERT_EQ(back.width, 48);
  ASSERT_EQ(back.height, 32);
  double sum = 0;
  int worst = 0;
  for (size_t i = 0; i < img.data.size(); ++i) {
    const int d = std::abs(int{back.data[i]} - int{img.data[i]});
    sum += d;
    worst = std::max(worst, d);
  }
  EXPECT_LT(sum / static_cast<double>(img.data.size()), 1.5);
  EXPECT_LE(worst, 10);
  // Lower quality gives a smaller file.
  EXPECT_LT(encode_jpeg(img, 30).size(), encode_jpeg(img, 95).size());
}

TEST(ImageRoundTrip, JpegGray) {
  Image8 img(16, 16, 1);
  for (int y = 0; y < 16; ++y)
    for (int x = 0; x < 16; ++x) img.at(y, x) = static_cast<uint8_t>(x < 8 ? 60 : 190);
  const std::vector<uint8_t> jpg = encode_jpeg(img, 95);
  const Image8 back = decode_image_rgb8(jpg.data(), jpg.size(), "<memory>");
  for (int y = 0; y < 16; ++y)
    for (int x = 0; x < 16; ++x)
      for (int c = 0; c < 3; ++c) EXPECT_NEAR(back.at(y, x, c), img.at(y, x), 2);
}

// ------------------------------------------------------------------------------------------
// EXIF orientation of photos
// ------------------------------------------------------------------------------------------

std::vector<int> gray_rows(const Image8& img) {
  std::vector<int> v;
  for (const uint8_t s : img.data) v.push_back(s);
  return v;
}

TEST(ImageExif, EveryOrientationShowsTheStoredPixelsWhereTheTagSaysRowAndColumnZeroGo) {
  // Stored 3 x 2: 1 2 3 / 4 5 6. Expected by the EXIF definition of where stored row 0 and
  // column 0 appear (1: top / left, 2: top / right, 3: bottom / right, 4: bottom / left,
  // 5: left / top, 6: right / top, 7: right / bottom, 8: left / bottom).
  Image8 img(3, 2, 1);
  for (int i = 0; i < 6; ++i) img.data[i] = static_cast<uint8_t>(i + 1);
  const std::vector<std::vector<int>> expected{
      {1, 2, 3, 4, 5, 6}, {3, 2, 1, 6, 5, 4}, {6, 5, 4, 3, 2, 1}, {4, 5, 6, 1, 2, 3},
      {1, 4, 2, 5, 3, 6}, {4, 1, 5, 2, 6, 3}, {6, 3, 5, 2, 4, 1}, {3, 6, 2, 5, 1, 4}};
  for (int o = 1; o <= 8; ++o) {
    const Image8 out = apply_exif_orientation(img, o);
    EXPECT_EQ(out.width, o >= 5 ? 2 : 3) << o;
    EXPECT_EQ(out.height, o >= 5 ? 3 : 2) << o;
    EXPECT_EQ(gray_rows(out), expected[o - 1]) << "orientation " << o;
  }
  // Channels move together.
  Image8 rgb(2, 1, 3);
  rgb.data = {10, 11, 12, 20, 21, 22};
  EXPECT_EQ(apply_exif_orientation(rgb, 6).data, (std::vector<uint8_t>{10, 11, 12, 20, 21, 22}));
  EXPECT_EQ(apply_exif_orientation(rgb, 2).data, (std::vector<uint8_t>{20, 21, 22, 10, 11, 12}));
  EXPECT_THROW(apply_exif_orientation(img, 0), std::invalid_argument);
  EXPECT_THROW(apply_exif_orientation(img, 9), std::invalid_argument);
}

TEST(ImageExif, APortraitPhoneJpegIsReadUpright) {
  // 16 x 8 stored: left half red, right half blue; orientation 6 shows it turned clockwise, so
  // red is on top of an 8 x 16 photo; orientation 8 (counter-clockwise) puts blue on top.
  Image8 img(16, 8, 3);
  for (int y = 0; y < 8; ++y)
    for (int x = 0; x < 16; ++x) {
      img.at(y, x, 0) = x < 8 ? 220 : 20;
      img.at(y, x, 2) = x < 8 ? 20 : 220;
    }
  const std::vector<uint8_t> plain = encode_jpeg(img, 100);
  for (const bool big_endian : {false, true}) {
    for (const int o : {6, 8}) {
      const std::string path = temp_path("exif_" + std::to_string(o) + (big_endian ? "_mm" : "_ii") + ".jpg");
      write_file_atomic(path, test::with_exif_orientation(plain, static_cast<uint16_t>(o), big_endian));
      int orientation = 0;
      const Image8 photo = read_photo_rgb8(path, &orientation);
      EXPECT_EQ(orientation, o);
      ASSERT_EQ(photo.width, 8);
      ASSERT_EQ(photo.height, 16);
      const bool red_on_top = o == 6;
      EXPECT_GT(photo.at(3, 4, red_on_top ? 0 : 2), 150) << o << (red_on_top ? ": red" : ": blue") << " on top expected";
      EXPECT_EQ(photo.at(3, 4, 0) > photo.at(3, 4, 2), red_on_top);
      EXPECT_EQ(photo.at(12, 4, 0) > photo.at(12, 4, 2), !red_on_top);
      // The pixels as stored, for datasets and tools that want them.
      const Image8 stored = read_image_rgb8(path);
      EXPECT_EQ(stored.width, 16);
      EXPECT_EQ(photo.data, apply_exif_orientation(stored, o).data);
    }
  }
}

TEST(ImageExif, NoTagABrokenTagOrAPngIsAsStored) {
  Image8 img(8, 8, 3, 90);
  const std::vector<uint8_t> plain = encode_jpeg(img, 90);
  EXPECT_EQ(exif_orientation(plain.data(), plain.size()), 1);
  const std::vector<uint8_t> png = encode_png(img);
  EXPECT_EQ(exif_orientation(png.data(), png.size()), 1);
  const std::vector<uint8_t> three = test::with_exif_orientation(plain, 3, false);
  EXPECT_EQ(exif_orientation(three.data(), three.size()), 3);
  // Out of range, of the wrong type (LONG), or a garbled TIFF header: ignored, as browsers do.
  const std::vector<uint8_t> nine = test::with_exif_orientation(plain, 9, true);
  EXPECT_EQ(exif_orientation(nine.data(), nine.size()), 1);
  const std::vector<uint8_t> as_long = test::with_exif_orientation(plain, 6, false, /*type=*/4);
  EXPECT_EQ(exif_orientation(as_long.data(), as_long.size()), 1);
  std::vector<uint8_t> cut = test::with_exif_orientation(plain, 6, false);
  const size_t app1 = 4 + (size_t{plain[4]} << 8 | plain[5]);
  std::fill(cut.begin() + static_cast<std::ptrdiff_t>(app1 + 10), cut.begin() + static_cast<std::ptrdiff_t>(app1 + 30), 0xee);
  EXPECT_EQ(exif_orientation(cut.data(), cut.size()), 1);
  const std::string path = temp_path("exif_cut.jpg");
  write_file_atomic(path, cut);
  int orientation = 0;
  EXPECT_EQ(read_photo_rgb8(path, &orientation).width, 8);
  EXPECT_EQ(orientation, 1);
  EXPECT_EQ(exif_orientation(nullptr, 0), 1);
}

// FocalLengthIn35mmFilm: read from the Exif sub-IFD (where the standard puts it), in either byte
// order, beside the orientation; absent, 0 ("unknown"), not a SHORT or in IFD0: no focal length.
TEST(ImageExif, TheFocalLengthIn35mmFilmIsReadBesideTheOrientation) {
  const std::vector<uint8_t> plain = encode_jpeg(Image8(8, 8, 3, 90), 90);
  EXPECT_FALSE(read_exif(plain.data(), plain.size()).focal_length_35mm);
  for (bool big_endian : {false, true})
    for (bool in_ifd0 : {false, true}) {
      test::ExifTags tags;
      tags.orientation = 6;
      tags.focal_35mm = 26;
      tags.focal_in_ifd0 = in_ifd0;
      tags.big_endian = big_endian;
      const std::vector<uint8_t> jpg = test::with_exif(plain, tags);
      const PhotoExif exif = read_exif(jpg.data(), jpg.size());
      EXPECT_EQ(exif.orientation, 6) << big_endian << in_ifd0;
      EXPECT_EQ(exif.focal_length_35mm, in_ifd0 ? std::nullopt : std::optional<double>(26)) << big_endian << in_ifd0;
    }
  test::ExifTags only_focal;
  only_focal.focal_35mm = 120;
  const std::vector<uint8_t> tele = test::with_exif(plain, only_focal);
  const std::string path = temp_path("exif_focal.jpg");
  write_file_atomic(path, tele);
  PhotoExif exif;
  EXPECT_EQ(read_photo_rgb8(path, &exif).width, 8);
  EXPECT_EQ(exif.orientation, 1);
  EXPECT_EQ(exif.focal_length_35mm, std::optional<double>(120));
  test::ExifTags unknown = only_focal;
  unknown.focal_35mm = 0;
  const std::vector<uint8_t> zero = test::with_exif(plain, unknown);
  EXPECT_FALSE(read_exif(zero.data(), zero.size()).focal_length_35mm);
  test::ExifTags as_long = only_focal;
  as_long.focal_type = 4;
  const std::vector<uint8_t> wrong_type = test::with_exif(plain, as_long);
  EXPECT_FALSE(read_exif(wrong_type.data(), wrong_type.size()).focal_length_35mm);
  const std::vector<uint8_t> png = encode_png(Image8(8, 8, 3, 90));
  EXPECT_FALSE(read_exif(png.data(), png.size()).focal_length_35mm);
}

TEST(ImageWrite, RejectsBadImages) {
  EXPECT_THAT(input_error_of([] { encode_png(Image8()); }), HasSubstr("out of range"));
  Image8 bad(4, 4, 3);
  bad.data.pop_back();
  EXPECT_THAT(input_error_of([&] { write_png(temp_path("bad.png"), bad); }),
              HasSubstr("bad.png: cannot write PNG: data has 47 samples, expected 4x4x3 = 48"));
  EXPECT_THAT(input_error_of([] { encode_png(Image8(2, 2, 5)); }), HasSubstr("5 channels"));
  EXPECT_THAT(input_error_of([] { encode_png(Image16(2, 2, 0)); }), HasSubstr("0 channels"));
  EXPECT_THAT(input_error_of([] { encode_jpeg(Image8(2, 2, 4)); }), HasSubstr("4 channels"));
  EXPECT_THAT(input_error_of([] { encode_jpeg(Image8(2, 2, 2)); }), HasSubstr("2 channels"));
  EXPECT_THAT(input_error_of([] { encode_jpeg(Image8(2, 2, 3), 0); }), HasSubstr("quality 0 out of range"));
  EXPECT_THAT(input_error_of([] { encode_jpeg(Image8(2, 2, 3), 101); }), HasSubstr("quality 101"));
  EXPECT_THAT(input_error_of([] { write_png(temp_path("no_such_dir/x.png"), Image8(2, 2, 3)); }),
              HasSubstr("no_such_dir/x.png"));
}

// ------------------------------------------------------------------------------------------
// Corrupt, truncated and wrong-kind input
// ------------------------------------------------------------------------------------------

TEST(ImageErrors, MissingFile) {
  const std::string path = fixture("does_not_exist.png");
  EXPECT_THAT(input_error_of([&] { read_image_rgb8(path); }), HasSubstr(path + ": file not found"));
  EXPECT_THAT(input_error_of([&] { read_png_u16(path); }), HasSubstr(path + ": file not found"));
}

TEST(ImageErrors, NotAnImage) {
  const std::string path = temp_path("text.png");
  write_file_atomic(path, std::string("hello, world"));
  const std::string msg = input_error_of([&] { read_image_rgb8(path); });
  EXPECT_THAT(msg, HasSubstr(path + ": not a PNG or JPEG file (12 bytes, starting 68 65 6c 6c 6f 2c 20 77)"));
  EXPECT_THAT(input_error_of([] { decode_image_rgb8(nullptr, 0, "<memory>"); }),
              HasSubstr("<memory>: not a PNG or JPEG file (0 bytes, starting <empty>)"));
  EXPECT_THAT(input_error_of([&] { read_png_u16(path); }), HasSubstr(path + ": not a PNG file"));
  // An OpenEXR file is neither.
  const std::string exr = std::string(P3D_TEST_DATA_DIR) + "/image/rgb_float_zip.exr";
  EXPECT_THAT(input_error_of([&] { read_image_rgb8(exr); }), HasSubstr("starting 76 2f 31 01"));
}

TEST(ImageErrors, TruncatedFilesThrow) {
  for (const char* name : {"rgb8.png", "palette.png", "gray16.png", "interlaced.png", "rgba16.png", "baseline.jpg",
                           "progressive.jpg", "gray.jpg", "cmyk.jpg"}) {
    const std::vector<uint8_t> full = read_file_bytes(fixture(name));
    // Every prefix that lacks image data must fail. Trailing markers are not required: a PNG
    // without its IEND chunk (12 bytes) or a JPEG without its EOI marker (2 bytes) decodes.
    const size_t end = full.size() - (full[0] == 0xff ? 2 : 12);
    for (size_t n = 0; n < end; ++n) {
      const std::string msg = input_error_of([&] { decode_image_rgb8(full.data(), n, "cut.img"); });
      ASSERT_THAT(msg, HasSubstr("cut.img: ")) << name << " cut at " << n;
    }
  }
  const std::vector<uint8_t> png = read_file_bytes(fixture("gray16.png"));
  EXPECT_THAT(input_error_of([&] { decode_png_u16(png.data(), png.size() - 20, "g.png"); }),
              HasSubstr("g.png: corrupt PNG: "));
  const std::vector<uint8_t> jpg = read_file_bytes(fixture("baseline.jpg"));
  EXPECT_THAT(input_error_of([&] { decode_image_rgb8(jpg.data(), jpg.size() - 100, "b.jpg"); }),
              HasSubstr("b.jpg: corrupt JPEG: "));
}

TEST(ImageErrors, CorruptPngCrc) {
  std::vector<uint8_t> png = read_file_bytes(fixture("rgb8.png"));
  png[45] ^= 0x55;  // inside the IDAT chunk's data (chunk starts at byte 33)
  const std::string msg = input_error_of([&] { decode_image_rgb8(png.data(), png.size(), "crc.png"); });
  EXPECT_THAT(msg, HasSubstr("crc.png: corrupt PNG: "));
  EXPECT_THAT(msg, HasSubstr("IDAT"));
  std::vector<uint8_t> ihdr = read_file_bytes(fixture("rgb8.png"));
  ihdr[30] ^= 1;  // IHDR CRC
  EXPECT_THAT(input_error_of([&] { decode_image_rgb8(ihdr.data(), ihdr.size(), "crc.png"); }),
              HasSubstr("crc.png: corrupt PNG: IHDR: CRC error"));
}

TEST(ImageErrors, PngDeclaredSizeChecked) {
  const std::vector<uint8_t> png = read_file_bytes(fixture("rgb8.png"));
  const std::vector<uint8_t> big = with_png_size(png, 16384, 16384);
  EXPECT_THAT(input_error_of([&] { decode_image_rgb8(big.data(), big.size(), "big.png"); }),
              HasSubstr("big.png: PNG header declares 16384x16384 pixels, which needs at least"));
  const std::vector<uint8_t> wide = with_png_size(png, 20000, 1);
  EXPECT_THAT(input_error_of([&] { decode_image_rgb8(wide.data(), wide.size(), "wide.png"); }),
              HasSubstr("wide.png: corrupt PNG: "));
  // Declared larger than the data, but within the deflate bound: missing rows are an error.
  const std::vector<uint8_t> tall = with_png_size(png, 4, 30);
  EXPECT_THAT(input_error_of([&] { decode_image_rgb8(tall.data(), tall.size(), "tall.png"); }),
              HasSubstr("tall.png: corrupt PNG: "));
}

TEST(ImageErrors, JpegDeclaredSizeChecked) {
  const std::vector<uint8_t> jpg = read_file_bytes(fixture("baseline.jpg"));
  const std::vector<uint8_t> big = with_jpeg_size(jpg, 16000, 16000);
  EXPECT_THAT(input_error_of([&] { decode_image_rgb8(big.data(), big.size(), "big.jpg"); }),
              HasSubstr("big.jpg: JPEG header declares 16000x16000 pixels, implausibly many"));
  const std::vector<uint8_t> huge = with_jpeg_size(jpg, 65000, 20);
  EXPECT_THAT(input_error_of([&] { decode_image_rgb8(huge.data(), huge.size(), "huge.jpg"); }),
              HasSubstr("huge.jpg: JPEG size 65000x20 out of range (max 16384)"));
  // More rows declared than coded: the missing data is an error, not gray fill.
  const std::vector<uint8_t> tall = with_jpeg_size(jpg, 16, 64);
  EXPECT_THAT(input_error_of([&] { decode_image_rgb8(tall.data(), tall.size(), "tall.jpg"); }),
              HasSubstr("tall.jpg: corrupt JPEG: "));
}

TEST(ImageErrors, GarbageAfterMagic) {
  std::vector<uint8_t> png = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n', 1, 2, 3, 4, 5, 6, 7, 8};
  EXPECT_THAT(input_error_of([&] { decode_image_rgb8(png.data(), png.size(), "g.png"); }),
              HasSubstr("g.png: corrupt PNG: "));
  std::vector<uint8_t> jpg = {0xff, 0xd8, 0xff, 0xe0, 0, 2, 0xff, 0xd9};
  EXPECT_THAT(input_error_of([&] { decode_image_rgb8(jpg.data(), jpg.size(), "g.jpg"); }),
              HasSubstr("g.jpg: corrupt JPEG: "));
}

}  // namespace
}  // namespace p3d::io
