// SPDX-License-Identifier: MIT
#include "io/npy.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "test_util.h"

#include <cmath>
#include <cstring>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include <unistd.h>

#include "core/atomic_file.h"
#include "core/error.h"

namespace p3d::io {
namespace {

using ::testing::HasSubstr;

const std::string kDir = std::string(P3D_TEST_DATA_DIR) + "/npz/";

const std::vector<DType> kAllDTypes = {DType::kBool,    DType::kUInt8,   DType::kInt16,
                                       DType::kInt32,   DType::kUInt32,  DType::kInt64,
                                       DType::kFloat16, DType::kFloat32, DType::kFloat64};

template <class T>
void put(NdArray& a, int64_t i, T v) {
  std::memcpy(a.data.data() + static_cast<size_t>(i) * sizeof(T), &v, sizeof(T));
}

// The arrays tests/data/npz/README.md describes: value of C-order element i, shape (2, 3, 4).
NdArray fixture_array(DType dtype) {
  NdArray a(dtype, {2, 3, 4});
  for (int64_t i = 0; i < 24; ++i) {
    switch (dtype) {
      case DType::kBool: put<uint8_t>(a, i, i % 3 == 0 ? 1 : 0); break;
      case DType::kUInt8: put<uint8_t>(a, i, static_cast<uint8_t>(i * 10)); break;
      case DType::kInt16: put<int16_t>(a, i, static_cast<int16_t>((i - 12) * 1000)); break;
      case DType::kInt32: put<int32_t>(a, i, static_cast<int32_t>((i - 12) * 100000000)); break;
      case DType::kUInt32: put<uint32_t>(a, i, static_cast<uint32_t>(i * 180000000)); break;
      case DType::kInt64: put<int64_t>(a, i, (i - 12) * 1000000000000000LL); break;
      case DType::kFloat16: put<uint16_t>(a, i, float_to_half((i - 12) * 0.25f)); break;
      case DType::kFloat32: put<float>(a, i, (i - 12) * 0.25f); break;
      case DType::kFloat64: put<double>(a, i, static_cast<double>(i - 12) * 0.1); break;
    }
  }
  return a;
}

using p3d::test::random_array;

std::vector<uint8_t> file_bytes(const std::string& name) { return read_file_bytes(kDir + name); }

// A .npy image with an arbitrary header dict (padded like numpy) and data bytes.
std::vector<uint8_t> make_npy(const std::string& dict, const std::vector<uint8_t>& data,
                              int major = 1) {
  std::string header = dict;
  const size_t prefix = major == 1 ? 10 : 12;
  while ((prefix + header.size() + 1) % 64 != 0) header += ' ';
  header += '\n';
  std::vector<uint8_t> out = {0x93, 'N', 'U', 'M', 'P', 'Y', static_cast<uint8_t>(major), 0};
  for (size_t i = 0; i < prefix - 8; ++i) out.push_back(static_cast<uint8_t>(header.size() >> (8 * i)));
  out.insert(out.end(), header.begin(), header.end());
  out.insert(out.end(), data.begin(), data.end());
  return out;
}

std::string decode_error(const std::vector<uint8_t>& bytes, const std::string& name = "t.npy") {
  try {
    decode_npy(bytes.data(), bytes.size(), name);
  } catch (const InputError& e) {
    return e.what();
  }
  return "no error";
}

std::string dtype_file(DType d, const char* order) {
  return std::string(dtype_name(d)) + "_" + order + ".npy";
}

std::string temp_path(const std::string& name) {
  return ::testing::TempDir() + "/p3d_npy_" + std::to_string(::getpid()) + "_" + name;
}

TEST(Npy, ReadsEveryNumpyDtypeInCAndFortranOrder) {
  for (DType d : kAllDTypes) {
    SCOPED_TRACE(dtype_name(d));
    const NdArray expected = fixture_array(d);
    for (const char* order : {"c", "f"}) {
      const NdArray a = read_npy(kDir + dtype_file(d, order));
      EXPECT_EQ(a.dtype, d);
      EXPECT_EQ(a.shape, (std::vector<int64_t>{2, 3, 4}));
      EXPECT_EQ(a.data, expected.data) << order;
    }
    // Spot-check values through the typed accessor too.
    const NdArray a = read_npy(kDir + dtype_file(d, "f"));
    EXPECT_EQ(a.value_as_double(23), expected.value_as_double(23));
    EXPECT_EQ(a.value_as_double(5), expected.value_as_double(5));
  }
  const NdArray f = read_npy(kDir + "float64_f.npy");
  EXPECT_DOUBLE_EQ(f.ptr<double>()[0], -1.2);
  EXPECT_DOUBLE_EQ(f.ptr<double>()[1 * 12 + 2 * 4 + 3], (23 - 12) * 0.1);
  const NdArray u = read_npy(kDir + "uint32_c.npy");
  EXPECT_EQ(u.ptr<uint32_t>()[23], 4140000000u);
  const NdArray b = read_npy(kDir + "bool_f.npy");
  EXPECT_EQ(b.ptr<bool>()[3], true);
  EXPECT_EQ(b.ptr<bool>()[4], false);
}

TEST(Npy, EncodeIsByteIdenticalToNumpySave) {
  for (DType d : kAllDTypes) {
    SCOPED_TRACE(dtype_name(d));
    const NdArray a = fixture_array(d);
    EXPECT_EQ(encode_npy(a, false), file_bytes(dtype_file(d, "c")));
    EXPECT_EQ(encode_npy(a, true), file_bytes(dtype_file(d, "f")));
  }
  EXPECT_EQ(encode_npy(read_npy(kDir + "scalar_f8.npy")), file_bytes("scalar_f8.npy"));
  EXPECT_EQ(encode_npy(read_npy(kDir + "empty_f4.npy")), file_bytes("empty_f4.npy"));
  EXPECT_EQ(encode_npy(read_npy(kDir + "float16_special.npy")), file_bytes("float16_special.npy"));
  // Header padded to 64 bytes, version 1.0.
  const std::vector<uint8_t> bytes = encode_npy(fixture_array(DType::kFloat32));
  EXPECT_EQ(bytes[6], 1);
  EXPECT_EQ(bytes[7], 0);
  EXPECT_EQ((bytes.size() - 24 * 4) % 64, 0u);
  EXPECT_EQ(bytes[bytes.size() - 24 * 4 - 1], '\n');
}

TEST(Npy, BigEndianIsByteSwapped) {
  EXPECT_EQ(read_npy(kDir + "big_endian_f8.npy").data, fixture_array(DType::kFloat64).data);
  EXPECT_EQ(read_npy(kDir + "big_endian_i4_f.npy").data, fixture_array(DType::kInt32).data);
  const NdArray h = read_npy(kDir + "big_endian_f2.npy");
  EXPECT_EQ(h.dtype, DType::kFloat16);
  EXPECT_EQ(h.data, fixture_array(DType::kFloat16).data);
  EXPECT_EQ(half_to_float(h.ptr<uint16_t>()[0]), -3.0f);
}

TEST(Npy, ReadsFormatVersions2And3) {
  const std::vector<uint8_t> v2 = file_bytes("v2_header.npy");
  ASSERT_EQ(v2[6], 2);
  const NdArray a = read_npy(kDir + "v2_header.npy");
  EXPECT_EQ(a.data, fixture_array(DType::kFloat32).data);
  EXPECT_EQ(a.shape, (std::vector<int64_t>{2, 3, 4}));
  const std::vector<uint8_t> v3 = file_bytes("v3_header.npy");
  ASSERT_EQ(v3[6], 3);
  const NdArray b = decode_npy(v3.data(), v3.size());
  EXPECT_EQ(b.data, fixture_array(DType::kInt16).data);
}

TEST(Npy, ScalarAndEmptyArrays) {
  const NdArray s = read_npy(kDir + "scalar_f8.npy");
  EXPECT_TRUE(s.shape.empty());
  EXPECT_EQ(s.numel(), 1);
  EXPECT_EQ(s.ptr<double>()[0], 3.5);
  const NdArray e = read_npy(kDir + "empty_f4.npy");
  EXPECT_EQ(e.shape, (std::vector<int64_t>{0, 3}));
  EXPECT_TRUE(e.data.empty());
  for (DType d : kAllDTypes) {
    for (bool fortran : {false, true}) {
      for (const std::vector<int64_t>& shape :
           {std::vector<int64_t>{}, {0}, {3, 0, 2}, {0, 0}, {1}, {1, 1, 1}}) {
        std::mt19937 rng(7);
        const NdArray a = random_array(d, shape, rng);
        const std::vector<uint8_t> bytes = encode_npy(a, fortran);
        const NdArray b = decode_npy(bytes.data(), bytes.size());
        EXPECT_EQ(b.shape, a.shape);
        EXPECT_EQ(b.dtype, d);
        EXPECT_EQ(b.data, a.data);
      }
    }
  }
}

TEST(Npy, Float16SpecialValues) {
  const NdArray h = read_npy(kDir + "float16_special.npy");
  ASSERT_EQ(h.shape, (std::vector<int64_t>{10}));
  const std::vector<uint16_t> bits = {0x0000, 0x8000, 0x0001, 0x03ff, 0x0400,
                                      0x7bff, 0x7c00, 0xfc00, 0x7e00, 0x3555};
  for (size_t i = 0; i < bits.size(); ++i) EXPECT_EQ(h.ptr<uint16_t>()[i], bits[i]) << i;
  EXPECT_EQ(half_to_float(h.ptr<uint16_t>()[2]), std::ldexp(1.0f, -24));  // smallest subnormal
  EXPECT_EQ(half_to_float(h.ptr<uint16_t>()[3]), std::ldexp(1.0f, -14) - std::ldexp(1.0f, -24));
  EXPECT_TRUE(std::isinf(half_to_float(h.ptr<uint16_t>()[6])));
  EXPECT_TRUE(std::isnan(half_to_float(h.ptr<uint16_t>()[8])));
  EXPECT_TRUE(std::signbit(half_to_float(h.ptr<uint16_t>()[1])));
  // Every one of the 65536 half bit patterns survives a round trip bit-exactly.
  NdArray all(DType::kFloat16, {256, 256});
  for (int i = 0; i < 65536; ++i) all.ptr<uint16_t>()[i] = static_cast<uint16_t>(i);
  for (bool fortran : {false, true}) {
    const std::vector<uint8_t> bytes = encode_npy(all, fortran);
    EXPECT_EQ(decode_npy(bytes.data(), bytes.size()).data, all.data);
  }
}

TEST(Npy, RoundTripEveryDtypeAndOrderBitExact) {
  std::mt19937 rng(1234);
  for (DType d : kAllDTypes) {
    for (bool fortran : {false, true}) {
      for (const std::vector<int64_t>& shape :
           {std::vector<int64_t>{17}, {3, 5}, {2, 3, 4, 5}, {4, 1, 6}, {2, 2, 2, 2, 2, 3}}) {
        SCOPED_TRACE(std::string(dtype_name(d)) + (fortran ? " F " : " C ") +
                     std::to_string(shape.size()));
        const NdArray a = random_array(d, shape, rng);
        const std::vector<uint8_t> bytes = encode_npy(a, fortran);
        const NdArray b = decode_npy(bytes.data(), bytes.size());
        EXPECT_EQ(b.dtype, d);
        EXPECT_EQ(b.shape, a.shape);
        EXPECT_EQ(b.data, a.data);
        const std::string path = temp_path("rt.npy");
        write_npy(path, a, fortran);
        EXPECT_EQ(read_file_bytes(path), bytes);
        const NdArray c = read_npy(path);
        EXPECT_EQ(c.data, a.data);
        std::filesystem::remove(path);
      }
    }
  }
}

TEST(Npy, FortranLayoutIsColumnMajor) {
  // Element (i, j, k) of a (2, 3, 4) array sits at i + 2 j + 6 k in Fortran order.
  NdArray a(DType::kInt32, {2, 3, 4});
  for (int i = 0; i < 24; ++i) a.ptr<int32_t>()[i] = i;
  const std::vector<uint8_t> bytes = encode_npy(a, true);
  const size_t header = bytes.size() - 24 * 4;
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 3; ++j)
      for (int k = 0; k < 4; ++k) {
        int32_t v;
        std::memcpy(&v, bytes.data() + header + 4 * (i + 2 * j + 6 * k), 4);
        EXPECT_EQ(v, i * 12 + j * 4 + k);
      }
}

TEST(Npy, HeaderParsingIsRobust) {
  const std::vector<uint8_t> data = {1, 0, 2, 0, 3, 0};  // int16 1, 2, 3
  for (const std::string& dict : {
           std::string("{'descr': '<i2', 'fortran_order': False, 'shape': (3,), }"),
           std::string("{'shape': (3,), 'fortran_order': False, 'descr': '<i2'}"),
           std::string("{ 'fortran_order' :False,'shape':( 3 , ),\t'descr':\"<i2\" , }"),
           std::string("  {\"descr\": \"<i2\", \"fortran_order\": False, \"shape\": (3L,)}  "),
           std::string("{'descr': '<i2', 'fortran_order': True, 'shape': (3,)}"),
           std::string("{'descr':'=i2','fortran_order':False,'shape':(1,3)}"),
       }) {
    SCOPED_TRACE(dict);
    const std::vector<uint8_t> bytes = make_npy(dict, data);
    const NdArray a = decode_npy(bytes.data(), bytes.size());
    EXPECT_EQ(a.dtype, DType::kInt16);
    EXPECT_EQ(a.numel(), 3);
    EXPECT_EQ(a.ptr<int16_t>()[2], 3);
  }
  // Byte-order characters: '|' and '>' for one-byte types; '>' swaps multi-byte ones.
  for (const char* descr : {"|u1", "<u1", ">u1", "=u1", "|b1", ">b1"}) {
    const std::vector<uint8_t> bytes =
        make_npy(std::string("{'descr': '") + descr + "', 'fortran_order': False, 'shape': (2,)}",
                 {7, 0});
    const NdArray a = decode_npy(bytes.data(), bytes.size());
    EXPECT_EQ(a.data, (std::vector<uint8_t>{descr[1] == 'b' ? uint8_t{1} : uint8_t{7}, 0}))
        << descr;
  }
  const std::vector<uint8_t> be =
      make_npy("{'descr': '>u4', 'fortran_order': False, 'shape': (1,)}", {1, 2, 3, 4});
  EXPECT_EQ(decode_npy(be.data(), be.size()).ptr<uint32_t>()[0], 0x01020304u);
  // Bool bytes other than 0/1 are normalised.
  const std::vector<uint8_t> b =
      make_npy("{'descr': '|b1', 'fortran_order': False, 'shape': (3,)}", {0, 2, 255});
  EXPECT_EQ(decode_npy(b.data(), b.size()).data, (std::vector<uint8_t>{0, 1, 1}));
  // Version 2.0 with a hand-made header.
  const std::vector<uint8_t> v2 = make_npy("{'descr': '<i2', 'fortran_order': False, 'shape': (3,)}", data, 2);
  EXPECT_EQ(decode_npy(v2.data(), v2.size()).ptr<int16_t>()[0], 1);
}

TEST(Npy, HeaderErrorsNameTheField) {
  const std::vector<uint8_t> d6(6, 0);
  auto err = [&](const std::string& dict, const std::vector<uint8_t>& data) {
    return decode_error(make_npy(dict, data));
  };
  EXPECT_THAT(err("{'fortran_order': False, 'shape': (3,)}", d6), HasSubstr("t.npy: .npy header has no 'descr' key"));
  EXPECT_THAT(err("{'descr': '<i2', 'shape': (3,)}", d6), HasSubstr("no 'fortran_order' key"));
  EXPECT_THAT(err("{'descr': '<i2', 'fortran_order': False}", d6), HasSubstr("no 'shape' key"));
  EXPECT_THAT(err("{'descr': '<c8', 'fortran_order': False, 'shape': (3,)}", d6),
              HasSubstr("t.npy: unsupported dtype descr '<c8'"));
  EXPECT_THAT(err("{'descr': '<u2', 'fortran_order': False, 'shape': (3,)}", d6),
              HasSubstr("unsupported dtype descr '<u2'"));
  EXPECT_THAT(err("{'descr': '|i1', 'fortran_order': False, 'shape': (3,)}", d6),
              HasSubstr("unsupported dtype descr '|i1'"));
  EXPECT_THAT(err("{'descr': 'O', 'fortran_order': False, 'shape': (3,)}", d6),
              HasSubstr("unsupported dtype descr 'O'"));
  EXPECT_THAT(err("{'descr': '|i2', 'fortran_order': False, 'shape': (3,)}", d6),
              HasSubstr("'|i2': byte order '|'"));
  EXPECT_THAT(err("{'descr': [('x', '<f4')], 'fortran_order': False, 'shape': (3,)}", d6),
              HasSubstr("unsupported dtype descr [('x', '<f4')]"));
  EXPECT_THAT(err("{'descr': '<i2', 'fortran_order': 0, 'shape': (3,)}", d6),
              HasSubstr("unsupported value for 'fortran_order'"));
  EXPECT_THAT(err("{'descr': '<i2', 'fortran_order': 'no', 'shape': (3,)}", d6),
              HasSubstr("'fortran_order' must be True or False"));
  EXPECT_THAT(err("{'descr': '<i2', 'fortran_order': False, 'shape': [3]}", d6),
              HasSubstr("'shape' must be a tuple"));
  EXPECT_THAT(err("{'descr': '<i2', 'fortran_order': False, 'shape': (3)}", d6),
              HasSubstr("'shape' is a parenthesised integer"));
  EXPECT_THAT(err("{'descr': '<i2', 'fortran_order': False, 'shape': (-3,)}", d6),
              HasSubstr("negative dimension -3 in 'shape'"));
  EXPECT_THAT(err("{'descr': '<i2', 'fortran_order': False, 'shape': (3,), 'x': 1}", d6),
              HasSubstr("malformed .npy header: unsupported value for 'x'"));
  EXPECT_THAT(err("{'descr': '<i2', 'fortran_order': False, 'shape': (3,), 'x': 'y'}", d6),
              HasSubstr("unexpected key 'x'"));
  EXPECT_THAT(err("{'descr': '<i2', 'fortran_order': False 'shape': (3,)}", d6),
              HasSubstr("expected ',' or '}' after the value of 'fortran_order'"));
  EXPECT_THAT(err("{'descr': '<i2', 'fortran_order': False, 'shape': (3,)", d6),
              HasSubstr("malformed .npy header"));
  EXPECT_THAT(err("'descr': '<i2'", d6), HasSubstr("expected '{'"));
  EXPECT_THAT(err("{'descr': '<i2', 'fortran_order': False, 'shape': (3,)} x", d6),
              HasSubstr("unexpected text after the header dict"));
  EXPECT_THAT(err("{'descr': '<i2', 'fortran_order': False, 'shape': (99999999999999999999,)}", d6),
              HasSubstr("integer too large in 'shape'"));
  // Shape/data size mismatch in both directions, and absurd shapes.
  EXPECT_THAT(err("{'descr': '<i2', 'fortran_order': False, 'shape': (4,)}", d6),
              HasSubstr("t.npy: data size mismatch: shape (4,) of '<i2' needs 8 bytes, the file holds 6"));
  EXPECT_THAT(err("{'descr': '<i2', 'fortran_order': False, 'shape': (2,)}", d6),
              HasSubstr("needs 4 bytes, the file holds 6"));
  EXPECT_THAT(err("{'descr': '<f8', 'fortran_order': False, 'shape': (1048576, 1048576)}", d6),
              HasSubstr("needs 8796093022208 bytes, the file holds 6"));
  EXPECT_THAT(err("{'descr': '<f8', 'fortran_order': False, 'shape': (4294967296, 4294967296, 4294967296)}", d6),
              HasSubstr("is too large"));
  EXPECT_THAT(err("{'descr': '<f8', 'fortran_order': False, 'shape': (0, 4294967296, 4294967296)}", d6),
              HasSubstr("is too large"));
  EXPECT_THAT(err("{'descr': '<f8', 'fortran_order': False, 'shape': (2147483648, 2147483648)}", d6),
              HasSubstr("needs more than 2^64 bytes"));
  std::string many = "{'descr': '<i2', 'fortran_order': False, 'shape': (";
  for (int i = 0; i < 65; ++i) many += "1, ";
  EXPECT_THAT(err(many + ")}", {}), HasSubstr("more than 64 dimensions"));
}

TEST(Npy, CorruptPreludeAndTruncation) {
  const std::vector<uint8_t> good = file_bytes("float32_c.npy");
  std::vector<uint8_t> bad = good;
  bad[1] = 'X';
  EXPECT_THAT(decode_error(bad), HasSubstr("t.npy: not a .npy file (bad magic)"));
  bad = good;
  bad[6] = 4;
  EXPECT_THAT(decode_error(bad), HasSubstr("unsupported .npy format version 4.0"));
  bad = good;
  bad[8] = 0xff;
  bad[9] = 0xff;
  EXPECT_THAT(decode_error(bad), HasSubstr("truncated .npy file (header length 65535"));
  bad = good;
  bad[8] = 0x30;  // header length shorter than the real one: the dict is cut off
  EXPECT_THAT(decode_error(bad), HasSubstr("malformed .npy header"));
  // Every truncation point fails cleanly with the name in the message.
  for (size_t n = 0; n < good.size(); ++n) {
    const std::vector<uint8_t> cut(good.begin(), good.begin() + static_cast<long>(n));
    EXPECT_THAT(decode_error(cut, "cut.npy"), HasSubstr("cut.npy: ")) << n;
  }
  EXPECT_THAT(decode_error({}), HasSubstr("t.npy: not a .npy file (0 bytes"));
  const std::vector<uint8_t> v2 = file_bytes("v2_header.npy");
  EXPECT_THAT(decode_error(std::vector<uint8_t>(v2.begin(), v2.begin() + 11)),
              HasSubstr("4-byte header length is missing"));
  std::vector<uint8_t> huge = v2;
  huge[11] = 0x10;
  EXPECT_THAT(decode_error(huge), HasSubstr("exceeds the limit"));
}

TEST(Npy, FileErrorsNameThePath) {
  const std::string missing = kDir + "does_not_exist.npy";
  try {
    read_npy(missing);
    FAIL() << "no exception";
  } catch (const InputError& e) {
    EXPECT_EQ(std::string(e.what()), missing + ": file not found");
  }
  try {
    read_npy(kDir);
    FAIL() << "no exception";
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("is a directory"));
  }
  const std::string path = temp_path("short.npy");
  std::vector<uint8_t> bytes = file_bytes("int64_c.npy");
  bytes.resize(bytes.size() - 1);
  write_file_atomic(path, bytes);
  try {
    read_npy(path);
    FAIL() << "no exception";
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr(path + ": data size mismatch"));
  }
  std::filesystem::remove(path);
}

TEST(Npy, WriterRejectsInconsistentArraysAndLeavesNoFile) {
  NdArray a(DType::kFloat32, {2, 3});
  a.data.resize(20);
  const std::string path = temp_path("bad.npy");
  EXPECT_THROW(write_npy(path, a), InputError);
  EXPECT_FALSE(std::filesystem::exists(path));
  try {
    encode_npy(a);
    FAIL() << "no exception";
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("array data has 20 bytes, shape (2, 3) of float32"));
  }
  NdArray neg;
  neg.shape = {-1};
  EXPECT_THROW(encode_npy(neg), InputError);
}

TEST(Npy, ReadIntoBufferGrowsOnlyAsDataArrives) {
  size_t pos = 0;
  std::vector<size_t> calls;
  auto source = [&](uint8_t* dst, size_t n) {
    calls.push_back(n);
    for (size_t i = 0; i < n; ++i) dst[i] = static_cast<uint8_t>((pos + i) * 7);
    pos += n;
  };
  std::vector<uint8_t> buf;
  detail::read_into_buffer(buf, 1000, source, 64);
  ASSERT_EQ(buf.size(), 1000u);
  for (size_t i = 0; i < buf.size(); ++i) ASSERT_EQ(buf[i], static_cast<uint8_t>(i * 7));
  EXPECT_EQ(calls, (std::vector<size_t>{64, 64, 128, 256, 488}));
  // A source that runs dry stops the growth with its own error.
  std::vector<uint8_t> dry;
  size_t delivered = 0;
  EXPECT_THROW(detail::read_into_buffer(dry, uint64_t{1} << 40,
                                        [&](uint8_t*, size_t n) {
                                          if (delivered + n > 4096) throw InputError("dry");
                                          delivered += n;
                                        },
                                        1024),
               InputError);
  std::vector<uint8_t> small;
  pos = 0;
  calls.clear();
  detail::read_into_buffer(small, 10, source);
  EXPECT_EQ(calls, (std::vector<size_t>{10}));
  std::vector<uint8_t> none;
  detail::read_into_buffer(none, 0, source);
  EXPECT_TRUE(none.empty());
}

TEST(Npy, DescrNames) {
  EXPECT_STREQ(npy_descr(DType::kBool), "|b1");
  EXPECT_STREQ(npy_descr(DType::kUInt8), "|u1");
  EXPECT_STREQ(npy_descr(DType::kInt16), "<i2");
  EXPECT_STREQ(npy_descr(DType::kFloat16), "<f2");
  EXPECT_STREQ(npy_descr(DType::kFloat64), "<f8");
}

}  // namespace
}  // namespace p3d::io
