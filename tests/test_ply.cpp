// SPDX-License-Identifier: MIT
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <random>
#include <string>

#include "core/atomic_file.h"
#include "core/error.h"
#include "io/ply.h"

namespace p3d::io {
namespace {

using ::testing::HasSubstr;

const std::string kData = std::string(P3D_TEST_DATA_DIR) + "/mesh/";

Mesh decode_text(const std::string& s, const std::string& name = "t.ply") {
  return decode_ply(reinterpret_cast<const uint8_t*>(s.data()), s.size(), name);
}

std::string error_of(const std::string& s, const std::string& name = "bad.ply") {
  try {
    decode_text(s, name);
  } catch (const InputError& e) {
    return e.what();
  }
  return "<no error>";
}

uint32_t bits(float f) {
  uint32_t u;
  std::memcpy(&u, &f, 4);
  return u;
}

void expect_same_floats(const std::vector<std::array<float, 3>>& a,
                        const std::vector<std::array<float, 3>>& b) {
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) {
    for (int k = 0; k < 3; ++k) ASSERT_EQ(bits(a[i][k]), bits(b[i][k])) << "row " << i;
  }
}

void expect_same_mesh(const Mesh& a, const Mesh& b) {
  expect_same_floats(a.positions, b.positions);
  expect_same_floats(a.normals, b.normals);
  EXPECT_EQ(a.colors, b.colors);
  EXPECT_EQ(a.semantic, b.semantic);
  EXPECT_EQ(a.instance, b.instance);
  EXPECT_EQ(a.faces, b.faces);
}

/// Random mesh with awkward float values (negative zero, denormals, extremes).
Mesh random_mesh(uint32_t seed, bool normals, bool colors, bool labels, bool faces) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> uni(-100.0f, 100.0f);
  Mesh m;
  const int n = 37;
  for (int i = 0; i < n; ++i) m.positions.push_back({uni(rng), uni(rng), uni(rng)});
  m.positions[0] = {-0.0f, std::numeric_limits<float>::denorm_min(),
                    std::numeric_limits<float>::max()};
  m.positions[1] = {std::numeric_limits<float>::lowest(), 1e-30f, 0.1f};
  if (normals) {
    for (int i = 0; i < n; ++i) m.normals.push_back({uni(rng), uni(rng), uni(rng)});
  }
  if (colors) {
    for (int i = 0; i < n; ++i) {
      m.colors.push_back(
          {static_cast<uint8_t>(rng()), static_cast<uint8_t>(rng()), static_cast<uint8_t>(rng())});
    }
    m.colors[0] = {0, 255, 128};
  }
  if (labels) {
    for (int i = 0; i < n; ++i) {
      m.semantic.push_back(static_cast<int32_t>(rng() % 41) - 1);
      m.instance.push_back(static_cast<int32_t>(rng() % 9));
    }
    m.semantic[0] = std::numeric_limits<int32_t>::min();
    m.instance[1] = std::numeric_limits<int32_t>::max();
  }
  if (faces) {
    for (int i = 0; i < 50; ++i) {
      m.faces.push_back({static_cast<int32_t>(rng() % n), static_cast<int32_t>(rng() % n),
                         static_cast<int32_t>(rng() % n)});
    }
    m.faces[0] = {0, 1, n - 1};
  }
  return m;
}

struct Combo {
  bool normals, colors, labels, faces;
};

TEST(Ply, RoundTripEveryAttributeCombinationBothFormats) {
  const Combo combos[] = {{false, false, false, false}, {false, true, false, false},
                          {false, false, true, false},  {false, false, false, true},
                          {true, false, false, false},  {false, true, true, true},
                          {true, true, true, true},     {true, false, true, false}};
  uint32_t seed = 0;
  for (const Combo& c : combos) {
    const Mesh m = random_mesh(++seed, c.normals, c.colors, c.labels, c.faces);
    for (PlyFormat f : {PlyFormat::kAscii, PlyFormat::kBinaryLittleEndian}) {
      SCOPED_TRACE(::testing::Message()
                   << "combo " << seed << " ascii " << (f == PlyFormat::kAscii));
      const std::vector<uint8_t> enc = encode_ply(m, f);
      const Mesh back = decode_ply(enc.data(), enc.size(), "<memory>");
      expect_same_mesh(m, back);
    }
  }
}

TEST(Ply, SemanticWithoutInstanceRoundTrips) {
  Mesh m = random_mesh(99, false, false, true, false);
  m.instance.clear();
  for (PlyFormat f : {PlyFormat::kAscii, PlyFormat::kBinaryLittleEndian}) {
    const std::vector<uint8_t> enc = encode_ply(m, f);
    const Mesh back = decode_ply(enc.data(), enc.size(), "<memory>");
    expect_same_mesh(m, back);
    EXPECT_TRUE(back.instance.empty());
  }
}

TEST(Ply, WriteAndReadFile) {
  const Mesh m = random_mesh(7, true, true, true, true);
  const std::string path = ::testing::TempDir() + "/p3d_ply_roundtrip.ply";
  for (PlyFormat f : {PlyFormat::kAscii, PlyFormat::kBinaryLittleEndian}) {
    write_ply(path, m, f);
    expect_same_mesh(m, read_ply(path));
    EXPECT_EQ(read_file_bytes(path), encode_ply(m, f));
  }
}

TEST(Ply, HeaderLayout) {
  Mesh m;
  m.positions = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}};
  m.colors = {{1, 2, 3}, {4, 5, 6}, {7, 8, 9}};
  m.semantic = {1, 2, 3};
  m.instance = {0, 0, 1};
  m.faces = {{0, 1, 2}};
  const std::vector<uint8_t> enc = encode_ply(m, PlyFormat::kAscii);
  const std::string text(enc.begin(), enc.end());
  EXPECT_EQ(text,
            "ply\nformat ascii 1.0\ncomment written by panoptic3d\nelement vertex 3\n"
            "property float x\nproperty float y\nproperty float z\n"
            "property uchar red\nproperty uchar green\nproperty uchar blue\n"
            "property int semantic\nproperty int instance\n"
            "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
            "0 0 0 1 2 3 1 0\n1 0 0 4 5 6 2 0\n0 1 0 7 8 9 3 1\n3 0 1 2\n");
  const std::vector<uint8_t> bin = encode_ply(m, PlyFormat::kBinaryLittleEndian);
  const std::string header = "end_header\n";
  const std::string all(bin.begin(), bin.end());
  const size_t body = all.find(header) + header.size();
  EXPECT_EQ(bin.size() - body, 3 * (12 + 3 + 8) + 13u);
  // The face row: count 3 then three little-endian int32.
  const uint8_t face[13] = {3, 0, 0, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0};
  EXPECT_EQ(std::memcmp(bin.data() + bin.size() - 13, face, 13), 0);
}

TEST(Ply, PointCloudHasNoFaceElement) {
  Mesh m;
  m.positions = {{1, 2, 3}};
  const std::vector<uint8_t> enc = encode_ply(m, PlyFormat::kBinaryLittleEndian);
  const std::string text(enc.begin(), enc.end());
  EXPECT_EQ(text.find("element face"), std::string::npos);
  const float expect[3] = {1, 2, 3};
  EXPECT_EQ(std::memcmp(enc.data() + enc.size() - 12, expect, 12), 0);
}

TEST(Ply, WriterRejectsInvalidMesh) {
  Mesh m;
  m.positions = {{0, 0, 0}, {1, 1, 1}};
  m.faces = {{0, 1, 2}};
  try {
    write_ply(::testing::TempDir() + "/p3d_bad_mesh.ply", m);
    FAIL() << "no error";
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("p3d_bad_mesh.ply: mesh face 0: vertex index 2 out of range"));
  }
  m.faces.clear();
  m.colors = {{1, 2, 3}};
  EXPECT_THROW(encode_ply(m), InputError);
}

TEST(Ply, ReadsHandWrittenAsciiWithUnusualLayout) {
  const Mesh m = read_ply(kData + "ascii_mixed.ply");
  ASSERT_EQ(m.positions.size(), 4u);
  EXPECT_EQ(m.positions[0], (std::array<float, 3>{-1.25f, 2.0f, 0.5f}));
  EXPECT_EQ(m.positions[1], (std::array<float, 3>{1.5f, 2.0f, 0.5f}));
  EXPECT_EQ(m.positions[2], (std::array<float, 3>{1.5f, -350.0f, -0.25f}));
  EXPECT_EQ(m.positions[3], (std::array<float, 3>{-1.25f, -350.0f, 1e-3f}));
  EXPECT_TRUE(m.normals.empty());
  ASSERT_EQ(m.colors.size(), 4u);
  EXPECT_EQ(m.colors[0], (std::array<uint8_t, 3>{255, 0, 10}));
  EXPECT_EQ(m.colors[1], (std::array<uint8_t, 3>{0, 128, 20}));
  EXPECT_EQ(m.colors[2], (std::array<uint8_t, 3>{1, 255, 30}));
  EXPECT_EQ(m.colors[3], (std::array<uint8_t, 3>{12, 64, 40}));
  EXPECT_EQ(m.semantic, (std::vector<int32_t>{3, 3, -7, 2147483647}));
  EXPECT_EQ(m.instance, (std::vector<int32_t>{0, 1, 2, 5}));
  EXPECT_EQ(m.faces, (std::vector<std::array<int32_t, 3>>{{0, 1, 2}, {0, 2, 3}, {3, 2, 0}}));
}

TEST(Ply, ReadsBigEndianWithCrlfHeader) {
  const Mesh m = read_ply(kData + "big_endian.ply");
  ASSERT_EQ(m.positions.size(), 5u);
  EXPECT_EQ(m.positions[1], (std::array<float, 3>{1.5f, 0.0f, 0.0f}));
  EXPECT_EQ(m.positions[3], (std::array<float, 3>{0.0f, 2.25f, -0.125f}));
  EXPECT_EQ(m.positions[4], (std::array<float, 3>{0.5f, 0.5f, 0.5f}));
  EXPECT_EQ(m.semantic, (std::vector<int32_t>{1, 2, -3, 40, 7}));
  EXPECT_EQ(m.instance, (std::vector<int32_t>{10, 11, 12, 0, 1852516352}));
  // ushort colours are scaled by 1/257 and rounded.
  EXPECT_EQ(m.colors, (std::vector<std::array<uint8_t, 3>>{
                          {255, 0, 128}, {0, 255, 1}, {2, 4, 0}, {255, 128, 1}, {0, 0, 0}}));
  ASSERT_EQ(m.normals.size(), 5u);
  EXPECT_EQ(m.normals[2], (std::array<float, 3>{0, 1, 0}));
  EXPECT_EQ(m.normals[4], (std::array<float, 3>{0.6f, 0.8f, 0.0f}));
  EXPECT_EQ(m.faces, (std::vector<std::array<int32_t, 3>>{{0, 1, 2}, {0, 2, 3}, {4, 0, 2}}));
}

TEST(Ply, ReadsOpen3dStyleDoublesAndUintIndices) {
  const Mesh m = read_ply(kData + "open3d_style.ply");
  ASSERT_EQ(m.positions.size(), 4u);
  EXPECT_EQ(m.positions[2], (std::array<float, 3>{1, 1, 0}));
  ASSERT_EQ(m.normals.size(), 4u);
  EXPECT_EQ(m.normals[3], (std::array<float, 3>{0, 0, 1}));
  EXPECT_EQ(m.colors[3], (std::array<uint8_t, 3>{10, 20, 30}));
  EXPECT_TRUE(m.semantic.empty());
  EXPECT_EQ(m.faces, (std::vector<std::array<int32_t, 3>>{{0, 1, 2}, {0, 2, 3}}));
}

TEST(Ply, ReadsFloatColoursAndVertexIndexList) {
  const Mesh m = read_ply(kData + "float_colors.ply");
  ASSERT_EQ(m.positions.size(), 3u);
  EXPECT_EQ(m.positions[0], (std::array<float, 3>{0.1f, 0.2f, 0.3f}));
  // float colours: round(v * 255), clamped to 0..255.
  EXPECT_EQ(m.colors,
            (std::vector<std::array<uint8_t, 3>>{{255, 128, 0}, {51, 255, 0}, {0, 64, 191}}));
  EXPECT_EQ(m.faces, (std::vector<std::array<int32_t, 3>>{{2, 1, 0}}));
}

TEST(Ply, TypeAliasesAndPolygons) {
  const std::string text =
      "ply\nformat ascii 1.0\nelement vertex 5\nproperty int8 x\nproperty uint16 y\n"
      "property float64 z\nproperty uint32 semantic\nproperty int16 instance\n"
      "element face 2\nproperty list uint16 uint8 vertex_indices\nend_header\n"
      "-128 65535 1e300 4294967 -32768\n1 2 3 0 0\n0 0 0 0 0\n5 5 5 1 1\n+7 8 9 2 2\n"
      "5 0 1 2 3 4\n2 0 1\n";
  // 1e300 overflows float: the position check reports it.
  EXPECT_THAT(
      error_of(text),
      HasSubstr("bad.ply: element 'vertex' row 0: position (-128, 65535, inf) is not finite"));
  std::string ok = text;
  ok.replace(ok.find("1e300"), 5, "0.25");
  const Mesh m = decode_text(ok);
  EXPECT_EQ(m.positions[0], (std::array<float, 3>{-128, 65535, 0.25f}));
  EXPECT_EQ(m.positions[4], (std::array<float, 3>{7, 8, 9}));
  EXPECT_EQ(m.semantic[0], 4294967);
  EXPECT_EQ(m.instance[0], -32768);
  // Pentagon fanned into 3 triangles; the 2-corner row makes none.
  EXPECT_EQ(m.faces, (std::vector<std::array<int32_t, 3>>{{0, 1, 2}, {0, 2, 3}, {0, 3, 4}}));
}

TEST(Ply, AlternativePropertyNames) {
  const std::string text =
      "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
      "property float z\nproperty float normal_x\nproperty float normal_y\nproperty float "
      "normal_z\n"
      "property uchar r\nproperty uchar g\nproperty uchar b\nproperty int semantic_label\n"
      "property int object_id\nend_header\n1 2 3 0 0 1 9 8 7 12 4\n";
  const Mesh m = decode_text(text);
  EXPECT_EQ(m.normals[0], (std::array<float, 3>{0, 0, 1}));
  EXPECT_EQ(m.colors[0], (std::array<uint8_t, 3>{9, 8, 7}));
  EXPECT_EQ(m.semantic[0], 12);
  EXPECT_EQ(m.instance[0], 4);
}

const std::string kHeader3 =
    "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
    "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n";

TEST(Ply, CorruptHeaders) {
  EXPECT_THAT(error_of(""), HasSubstr("bad.ply: PLY header has no 'end_header' line"));
  EXPECT_THAT(error_of("plx\nformat ascii 1.0\nend_header\n"),
              HasSubstr("bad.ply: not a PLY file"));
  EXPECT_THAT(error_of("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"),
              HasSubstr("no 'end_header'"));
  EXPECT_THAT(error_of("ply\nformat ascii 1.0\nelement vertex 1\nproperty flot x\nend_header\n"),
              HasSubstr("bad.ply: header line 4: unknown property type 'flot'"));
  EXPECT_THAT(error_of("ply\nformat binary_middle_endian 1.0\nend_header\n"),
              HasSubstr("header line 2: unknown format 'binary_middle_endian'"));
  EXPECT_THAT(error_of("ply\nelement vertex 0\nproperty float x\nend_header\n"),
              HasSubstr("no 'format' line"));
  EXPECT_THAT(error_of("ply\nformat ascii 1.0\nproperty float x\nend_header\n"),
              HasSubstr("header line 3: 'property' before any 'element'"));
  EXPECT_THAT(error_of("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                       "property float y\nend_header\n1 2\n"),
              HasSubstr("bad.ply: element 'vertex' has no property 'z'"));
  EXPECT_THAT(
      error_of("ply\nformat ascii 1.0\nelement vertex 1\nproperty list float int x\nend_header\n"),
      HasSubstr("list count type must be an integer type"));
  EXPECT_THAT(error_of("ply\nformat ascii 1.0\nelement vertex -1\nend_header\n"),
              HasSubstr("element 'vertex': invalid count '-1'"));
  EXPECT_THAT(error_of("ply\nformat ascii 1.0\nelement face 0\nend_header\n"),
              HasSubstr("bad.ply: PLY file has no 'vertex' element"));
  EXPECT_THAT(error_of("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float "
                       "x\nend_header\n"),
              HasSubstr("duplicate property 'x'"));
  EXPECT_THAT(
      error_of("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
               "property float z\nproperty uchar red\nend_header\n"),
      HasSubstr("incomplete set of colour properties"));
}

TEST(Ply, AbsurdCountsAreRejectedBeforeAllocating) {
  EXPECT_THAT(error_of("ply\nformat binary_little_endian 1.0\nelement vertex 99999999999999\n"
                       "property float x\nproperty float y\nproperty float z\nend_header\n"),
              HasSubstr("absurd count 99999999999999"));
  EXPECT_THAT(error_of("ply\nformat binary_little_endian 1.0\nelement vertex 2000000000\n"
                       "property float x\nproperty float y\nproperty float z\nend_header\nabc"),
              HasSubstr("bad.ply: element 'vertex' declares 2000000000 rows of at least 12 bytes, "
                        "but only 3 body bytes exist"));
  EXPECT_THAT(error_of("ply\nformat ascii 1.0\nelement vertex 3000000000\nproperty float x\n"
                       "property float y\nproperty float z\nend_header\n1 2 3\n"),
              HasSubstr("exceed the int32 index limit"));
  // A huge list length inside a skipped element.
  EXPECT_THAT(
      error_of("ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\n"
               "property float y\nproperty float z\nelement edge 1\n"
               "property list uint double ids\nend_header\n\xff\xff\xff\xff"),
      HasSubstr("element 'edge' row 0 property 'ids': truncated body (list of 4294967295 double"));
}

TEST(Ply, WrongCountsAndTruncation) {
  Mesh m;
  m.positions = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}};
  m.faces = {{0, 1, 2}};
  std::vector<uint8_t> bin = encode_ply(m, PlyFormat::kBinaryLittleEndian);
  std::string s(bin.begin(), bin.end());
  // Truncated: last index missing two bytes.
  EXPECT_THAT(error_of(s.substr(0, s.size() - 2)),
              HasSubstr("bad.ply: element 'face' row 0 property 'vertex_indices': truncated body"));
  // Count too small: bytes left over.
  std::string fewer = s;
  fewer.replace(fewer.find("element face 1"), 14, "element face 0");
  EXPECT_THAT(error_of(fewer), HasSubstr("13 unexpected bytes after the last element 'vertex'"));
  // Count too large.
  std::string more = s;
  more.replace(more.find("element face 1"), 14, "element face 2");
  EXPECT_THAT(error_of(more),
              HasSubstr("element 'face' row 1 property 'vertex_indices': truncated body"));
  std::string many = s;
  many.replace(many.find("element vertex 3"), 16, "element vertex 5");
  EXPECT_THAT(
      error_of(many),
      HasSubstr("element 'vertex' declares 5 rows of at least 12 bytes, but only 49 body bytes"));
  // ASCII: a missing token and an extra one.
  EXPECT_THAT(error_of(kHeader3 + "0 0 0\n1 0 0\n0 1 0\n3 0 1\n"),
              HasSubstr("element 'face' row 0 property 'vertex_indices': truncated body "
                        "(unexpected end of data)"));
  EXPECT_THAT(error_of(kHeader3 + "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n7\n"),
              HasSubstr("unexpected data after the last element 'face'"));
}

TEST(Ply, BadValues) {
  EXPECT_THAT(error_of(kHeader3 + "0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n"),
              HasSubstr("bad.ply: element 'face' row 0 property 'vertex_indices': vertex index 3 "
                        "out of range [0, 3)"));
  EXPECT_THAT(error_of(kHeader3 + "0 0 0\n1 0 0\n0 1 0\n3 0 -1 2\n"),
              HasSubstr("vertex index -1 out of range"));
  EXPECT_THAT(error_of(kHeader3 + "0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n"),
              HasSubstr("bad.ply: element 'vertex' row 1: position (1, nan, 0) is not finite"));
  EXPECT_THAT(error_of(kHeader3 + "0 0 0\n1 0 0\n0 1 -inf\n3 0 1 2\n"),
              HasSubstr("element 'vertex' row 2: position (0, 1, -inf) is not finite"));
  EXPECT_THAT(error_of(kHeader3 + "0 0 0\n1 0 zero\n0 1 0\n3 0 1 2\n"),
              HasSubstr("element 'vertex' row 1 property 'z': invalid float 'zero'"));
  EXPECT_THAT(error_of(kHeader3 + "0 0 0\n1 0 0\n0 1 0\n256 0 1 2\n"),
              HasSubstr("property 'vertex_indices': out of range for uchar '256'"));
  EXPECT_THAT(error_of(kHeader3 + "0 0 0\n1 0 0\n0 1 0\n3 0 1.5 2\n"),
              HasSubstr("invalid int '1.5'"));
  // NaN in a binary body.
  Mesh m;
  m.positions = {{0, 0, 0}};
  std::vector<uint8_t> bin = encode_ply(m);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  std::memcpy(bin.data() + bin.size() - 4, &nan, 4);
  EXPECT_THAT(error_of(std::string(bin.begin(), bin.end())),
              HasSubstr("element 'vertex' row 0: position (0, 0, nan) is not finite"));
  // Labels must be int32 integers; float colours must be finite.
  EXPECT_THAT(
      error_of("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
               "property float z\nproperty float label\nend_header\n0 0 0 1.5\n"),
      HasSubstr("property 'label': label value 1.5 is not an int32 integer"));
  EXPECT_THAT(
      error_of("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
               "property float z\nproperty uint instance\nend_header\n0 0 0 4000000000\n"),
      HasSubstr("label value 4e+09 is not an int32 integer"));
  EXPECT_THAT(
      error_of("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
               "property float z\nproperty float red\nproperty float green\nproperty float blue\n"
               "end_header\n0 0 0 nan 0 0\n"),
      HasSubstr("property 'red': colour value nan is not finite"));
}

TEST(Ply, MissingFileNamesPath) {
  try {
    read_ply(::testing::TempDir() + "/p3d_no_such.ply");
    FAIL();
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("p3d_no_such.ply: file not found"));
  }
}

}  // namespace
}  // namespace p3d::io
