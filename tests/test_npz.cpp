// SPDX-License-Identifier: MIT
#include "io/npz.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "test_util.h"
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <functional>
#include <map>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "core/atomic_file.h"
#include "core/error.h"
#include "io/npy.h"
#include "io/zip.h"

namespace p3d::io {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;

const std::string kDir = std::string(P3D_TEST_DATA_DIR) + "/npz/";

const std::vector<DType> kAllDTypes = {DType::kBool,    DType::kUInt8,   DType::kInt16,
                                       DType::kInt32,   DType::kUInt32,  DType::kInt64,
                                       DType::kFloat16, DType::kFloat32, DType::kFloat64};

std::string temp_path(const std::string& name) {
  return ::testing::TempDir() + "/p3d_npz_" + std::to_string(::getpid()) + "_" + name;
}

using p3d::test::random_array;

uint32_t rd32(const std::vector<uint8_t>& b, size_t off) {
  return static_cast<uint32_t>(b[off]) | (static_cast<uint32_t>(b[off + 1]) << 8) |
         (static_cast<uint32_t>(b[off + 2]) << 16) | (static_cast<uint32_t>(b[off + 3]) << 24);
}
void wr16(std::vector<uint8_t>& b, size_t off, uint16_t v) {
  b[off] = static_cast<uint8_t>(v);
  b[off + 1] = static_cast<uint8_t>(v >> 8);
}
void wr32(std::vector<uint8_t>& b, size_t off, uint32_t v) {
  for (int i = 0; i < 4; ++i) b[off + i] = static_cast<uint8_t>(v >> (8 * i));
}
// Offsets in an archive without comment: the EOCD and the first central directory entry.
size_t eocd_of(const std::vector<uint8_t>& z) { return z.size() - 22; }
size_t central_of(const std::vector<uint8_t>& z) { return rd32(z, eocd_of(z) + 16); }


std::string npz_error(const std::vector<uint8_t>& z, const std::string& name = "t.npz") {
  return p3d::test::input_error_of([&] { decode_npz(z.data(), z.size(), name); });
}

std::vector<uint8_t> zip_of(const std::string& member, const std::vector<uint8_t>& content,
                            ZipMethod method) {
  std::ostringstream out;
  ZipWriter zip(out);
  zip.add(member, content, method);
  zip.finish();
  const std::string s = out.str();
  return std::vector<uint8_t>(s.begin(), s.end());
}

void expect_savez_content(const std::map<std::string, NdArray>& m) {
  ASSERT_EQ(m.size(), 2u);
  const NdArray& a = m.at("a");
  EXPECT_EQ(a.dtype, DType::kFloat32);
  EXPECT_EQ(a.shape, (std::vector<int64_t>{2, 3}));
  for (int i = 0; i < 6; ++i) EXPECT_EQ(a.ptr<float>()[i], static_cast<float>(i));
  const NdArray& b = m.at("b");
  EXPECT_EQ(b.dtype, DType::kInt64);
  EXPECT_EQ(b.shape, (std::vector<int64_t>{4}));
  for (int i = 0; i < 4; ++i) EXPECT_EQ(b.ptr<int64_t>()[i], i - 2);
}

TEST(Npz, ReadsNumpySavezAndSavezCompressed) {
  expect_savez_content(read_npz(kDir + "savez.npz"));
  expect_savez_content(read_npz(kDir + "savez_compressed.npz"));
  ZipReader stored(kDir + "savez.npz");
  EXPECT_THAT(stored.names(), ElementsAre("a.npy", "b.npy"));
  EXPECT_EQ(stored.entry("a.npy").method, 0);
  EXPECT_TRUE(stored.contains("b.npy"));
  EXPECT_FALSE(stored.contains("b"));
  ZipReader deflated(kDir + "savez_compressed.npz");
  EXPECT_EQ(deflated.entry("a.npy").method, 8);
  EXPECT_EQ(deflated.entry("a.npy").uncompressed_size, 128u + 24u);
  // The raw member is exactly the .npy numpy.save would write.
  const std::vector<uint8_t> raw = deflated.read("b.npy");
  const NdArray b = decode_npy(raw.data(), raw.size());
  EXPECT_EQ(encode_npy(b), raw);
  const NpzReader npz(kDir + "savez_compressed.npz");
  EXPECT_THAT(npz.keys(), ElementsAre("a", "b"));
  EXPECT_TRUE(npz.contains("a"));
  EXPECT_TRUE(npz.contains("a.npy"));
  EXPECT_FALSE(npz.contains("c"));
}

TEST(Npz, ReadsOneArrayByKey) {
  for (const char* file : {"savez.npz", "savez_compressed.npz"}) {
    const NdArray b = read_npz_array(kDir + file, "b");
    EXPECT_EQ(b.ptr<int64_t>()[3], 1);
    EXPECT_EQ(read_npz_array(kDir + file, "b.npy").data, b.data);
    const std::string err = p3d::test::input_error_of([&] { read_npz_array(kDir + file, "c"); });
    EXPECT_EQ(err, kDir + file + ": no array 'c' (available keys: a, b)");
  }
}

TEST(Npz, ReadIntoAReusedBufferFillsItInPlaceAndReadsTheSame) {
  NdArray a(DType::kFloat32, {64, 64, 65});
  std::mt19937 rng(3);
  for (int64_t i = 0; i < a.numel(); ++i) a.ptr<float>()[i] = static_cast<float>(rng() % 1000) / 7.0f;
  NdArray small(DType::kInt16, {7, 3});
  for (int64_t i = 0; i < small.numel(); ++i) small.ptr<int16_t>()[i] = static_cast<int16_t>(i * 11 - 50);
  const std::string path = temp_path("reuse.npz");
  write_npz(path, {{"a", a}, {"small", small}}, true);
  // A buffer of exactly the array's bytes (an earlier array's), filled with other bytes.
  std::vector<uint8_t> storage(a.data.size(), 0xab);
  const uint8_t* where = storage.data();
  const NdArray back = read_npz_array(path, "a", std::move(storage));
  EXPECT_EQ(back.data, a.data);
  EXPECT_EQ(back.data.data(), where) << "the buffer was not reused";
  // Larger and smaller buffers than the array still read it exactly.
  EXPECT_EQ(read_npz_array(path, "small", std::vector<uint8_t>(1000, 0xcd)).data, small.data);
  EXPECT_EQ(read_npz_array(path, "a", std::vector<uint8_t>(10, 0xcd)).data, a.data);
  EXPECT_EQ(read_npz_array(path, "small", std::vector<uint8_t>(1000, 0xcd)).shape, (std::vector<int64_t>{7, 3}));
}

TEST(BufferPoolTest, TakesTheSmallestThatFitsElseTheLargestAndKeepsTheLargest) {
  BufferPool pool(2);
  EXPECT_TRUE(pool.take(10).empty());
  pool.give(std::vector<uint8_t>(100));
  pool.give(std::vector<uint8_t>(300));
  pool.give(std::vector<uint8_t>(200));  // a third: the least capacity (100) is freed
  EXPECT_EQ(pool.kept(), 2u);
  EXPECT_EQ(pool.take(150).size(), 200u);  // smallest >= 150
  pool.give(std::vector<uint8_t>(200));
  EXPECT_EQ(pool.take(1000).size(), 300u);  // none fits: the largest
  EXPECT_EQ(pool.take(1).size(), 200u);
  // By capacity, not by the size of the array it last held.
  std::vector<uint8_t> shrunk(500);
  shrunk.resize(50);
  pool.give(std::move(shrunk));
  pool.give(std::vector<uint8_t>(400));
  EXPECT_EQ(pool.take(450).capacity(), 500u);
  EXPECT_EQ(pool.take(1).size(), 400u);
  EXPECT_EQ(pool.kept(), 0u);
  pool.give(std::vector<uint8_t>());  // nothing to keep
  EXPECT_EQ(pool.kept(), 0u);
}

TEST(Npz, RoundTripEveryDtypeOrderAndMethodBitExact) {
  std::mt19937 rng(42);
  std::vector<NdArray> arrays;
  std::vector<NpzMember> members;
  arrays.reserve(kAllDTypes.size() * 2);
  for (DType d : kAllDTypes) {
    for (bool fortran : {false, true}) {
      arrays.push_back(random_array(d, {3, 4, 5}, rng));
      members.push_back({std::string(dtype_name(d)) + (fortran ? "_f" : "_c"), &arrays.back(), fortran});
    }
  }
  NdArray scalar = random_array(DType::kFloat64, {}, rng);
  NdArray empty = random_array(DType::kInt32, {0, 7}, rng);
  members.push_back({"scalar", &scalar, false});
  members.push_back({"empty", &empty, true});
  for (bool compressed : {false, true}) {
    SCOPED_TRACE(compressed ? "deflated" : "stored");
    const std::string path = temp_path("rt.npz");
    write_npz(path, members, compressed);
    const std::map<std::string, NdArray> back = read_npz(path);
    ASSERT_EQ(back.size(), members.size());
    for (const NpzMember& m : members) {
      const NdArray& got = back.at(m.key);
      EXPECT_EQ(got.dtype, m.array->dtype) << m.key;
      EXPECT_EQ(got.shape, m.array->shape) << m.key;
      EXPECT_EQ(got.data, m.array->data) << m.key;
      EXPECT_EQ(read_npz_array(path, m.key).data, m.array->data) << m.key;
    }
    // Deterministic output; the in-memory and file forms agree; members are numpy .npy images.
    const std::vector<uint8_t> bytes = read_file_bytes(path);
    EXPECT_EQ(encode_npz(members, compressed), bytes);
    const ZipReader zip(bytes.data(), bytes.size());
    EXPECT_EQ(zip.entry("int16_f.npy").method, compressed ? 8 : 0);
    EXPECT_EQ(zip.read("int16_f.npy"), encode_npy(*members[5].array, true));
    EXPECT_EQ(decode_npz(bytes.data(), bytes.size()).size(), members.size());
    std::filesystem::remove(path);
  }
  // Map overload.
  const std::map<std::string, NdArray> m = {{"x", arrays[0]}, {"y", arrays[13]}};
  const std::string path = temp_path("map.npz");
  write_npz(path, m, true);
  const std::map<std::string, NdArray> back = read_npz(path);
  EXPECT_EQ(back.at("x").data, arrays[0].data);
  EXPECT_EQ(back.at("y").data, arrays[13].data);
  std::filesystem::remove(path);
}

TEST(Npz, LargeMembersStreamThroughSeveralChunks) {
  // ~6 MiB of poorly compressible data: several 1 MiB preads and 256 KiB inflate chunks.
  std::mt19937 rng(5);
  NdArray noisy(DType::kFloat32, {24, 256, 256});
  for (int64_t i = 0; i < noisy.numel(); ++i)
    noisy.ptr<float>()[i] = static_cast<float>(rng() % 1000) * 0.5f;
  NdArray zeros(DType::kInt32, {64, 128, 128});
  const std::string path = temp_path("big.npz");
  write_npz(path, {{"noisy", &noisy, false}, {"zeros", &zeros, true}}, true);
  EXPECT_EQ(read_npz_array(path, "noisy").data, noisy.data);
  EXPECT_EQ(read_npz_array(path, "zeros").data, zeros.data);
  const std::vector<uint8_t> bytes = read_file_bytes(path);
  EXPECT_EQ(NpzReader(bytes.data(), bytes.size()).read("noisy").data, noisy.data);
  std::filesystem::remove(path);
}

TEST(Npz, DeflateLevelsTradeSizeAndReadBackEqual) {
  // A distance-like volume: a smooth band in a constant background.
  NdArray vol(DType::kFloat32, {64, 64, 64});
  for (int64_t i = 0; i < vol.numel(); ++i)
    vol.ptr<float>()[i] = std::min(12.0f, std::abs(static_cast<float>(i % 64) - 32.0f) * 0.37f);
  std::map<int, size_t> sizes;
  for (int level : {1, 6, 9}) {
    const std::string path = temp_path("level.npz");
    write_npz(path, {{"data", &vol, false}}, true, level);
    EXPECT_EQ(read_npz_array(path, "data").data, vol.data) << level;
    sizes[level] = read_file_bytes(path).size();
    std::filesystem::remove(path);
  }
  EXPECT_GE(sizes[1], sizes[6]);
  EXPECT_GE(sizes[6], sizes[9]);
  EXPECT_THROW(write_npz(temp_path("bad_level.npz"), {{"data", &vol, false}}, true, 12), InputError);
}

// A one-member stored archive in the ZIP64 form a writer uses past 4 GiB: 0xffffffff sizes and
// offsets with the real values in zip64 extra fields, an EOCD64 record and its locator.
std::vector<uint8_t> zip64_archive(const std::string& name, const std::vector<uint8_t>& content) {
  std::vector<uint8_t> z;
  auto put = [&](uint64_t v, int bytes) {
    for (int i = 0; i < bytes; ++i) z.push_back(static_cast<uint8_t>(v >> (8 * i)));
  };
  const uint32_t crc = crc32_update(0, content.data(), content.size());
  const uint64_t n = content.size();
  put(0x04034b50, 4), put(45, 2), put(0, 2), put(0, 2), put(0, 2), put(0x21, 2), put(crc, 4);
  put(0xffffffff, 4), put(0xffffffff, 4), put(name.size(), 2), put(20, 2);
  z.insert(z.end(), name.begin(), name.end());
  put(1, 2), put(16, 2), put(n, 8), put(n, 8);
  z.insert(z.end(), content.begin(), content.end());
  const uint64_t cd_start = z.size();
  put(0x02014b50, 4), put(0x031e, 2), put(45, 2), put(0, 2), put(0, 2), put(0, 2), put(0x21, 2);
  put(crc, 4), put(0xffffffff, 4), put(0xffffffff, 4), put(name.size(), 2), put(28, 2);
  put(0, 2), put(0, 2), put(0, 2), put(0, 4), put(0xffffffff, 4);
  z.insert(z.end(), name.begin(), name.end());
  put(1, 2), put(24, 2), put(n, 8), put(n, 8), put(0, 8);
  const uint64_t cd_size = z.size() - cd_start;
  const uint64_t eocd64 = z.size();
  put(0x06064b50, 4), put(44, 8), put(45, 2), put(45, 2), put(0, 4), put(0, 4);
  put(1, 8), put(1, 8), put(cd_size, 8), put(cd_start, 8);
  put(0x07064b50, 4), put(0, 4), put(eocd64, 8), put(1, 4);
  put(0x06054b50, 4), put(0, 2), put(0, 2), put(0xffff, 2), put(0xffff, 2);
  put(0xffffffff, 4), put(0xffffffff, 4), put(0, 2);
  return z;
}

TEST(Zip, Zip64RecordsAreRead) {
  std::mt19937 rng(7);
  const std::vector<uint8_t> npy = encode_npy(random_array(DType::kFloat32, {3, 5}, rng));
  const std::vector<uint8_t> z = zip64_archive("v.npy", npy);
  const std::string path = temp_path("z64.zip");
  write_file_atomic(path, z);
  const ZipReader zip(path);
  ASSERT_THAT(zip.names(), ElementsAre("v.npy"));
  EXPECT_EQ(zip.entry("v.npy").uncompressed_size, npy.size());
  EXPECT_EQ(zip.entry("v.npy").compressed_size, npy.size());
  EXPECT_EQ(zip.read("v.npy"), npy);
  const ZipReader mem(z.data(), z.size());
  EXPECT_EQ(mem.read("v.npy"), npy);
  EXPECT_EQ(decode_npz(z.data(), z.size()).at("v").shape, (std::vector<int64_t>{3, 5}));
  std::filesystem::remove(path);
}

TEST(Zip, NumpysForcedZip64LocalHeadersAreRead) {
  // numpy's savez opens every member with force_zip64: local headers of version 45 with
  // 0xffffffff sizes and a zip64 extra field, a plain central directory.
  const std::vector<uint8_t> z = read_file_bytes(kDir + "savez.npz");
  ASSERT_EQ(rd32(z, 28) & 0xffff, 20u);          // extra field length
  ASSERT_EQ(rd32(z, 30 + 5) & 0xffff, 0x0001u);  // after "a.npy": the zip64 extra field
  expect_savez_content(decode_npz(z.data(), z.size()));
}

TEST(Zip, WriterIsReproducibleAndDeflates) {
  const std::vector<uint8_t> text(1000, 'z');
  auto archive = [&] {
    std::ostringstream out;
    ZipWriter zip(out);
    zip.add("stored.txt", text, ZipMethod::kStored);
    zip.add("deflated.txt", text, ZipMethod::kDeflated, 9);
    zip.add("empty", std::vector<uint8_t>(), ZipMethod::kDeflated);
    zip.finish();
    return out.str();
  };
  const std::string s = archive();
  EXPECT_EQ(archive(), s);  // fixed timestamps: byte-identical
  const std::vector<uint8_t> bytes(s.begin(), s.end());
  const ZipReader zip(bytes.data(), bytes.size());
  EXPECT_THAT(zip.names(), ElementsAre("stored.txt", "deflated.txt", "empty"));
  EXPECT_EQ(zip.entry("stored.txt").method, 0);
  EXPECT_EQ(zip.entry("deflated.txt").method, 8);
  EXPECT_EQ(zip.read("stored.txt"), text);
  EXPECT_EQ(zip.read("deflated.txt"), text);
  EXPECT_LT(zip.entry("deflated.txt").compressed_size, 100u);
  EXPECT_TRUE(zip.read("empty").empty());
  // The first local header: stored, CRC and sizes filled in (no data descriptor), 1980-01-01.
  EXPECT_EQ(rd32(bytes, 0), 0x04034b50u);
  EXPECT_EQ(bytes[6] & 0x08, 0);
  EXPECT_EQ(rd32(bytes, 14), crc32_update(0, text.data(), text.size()));
  EXPECT_EQ(rd32(bytes, 18), 1000u);
  EXPECT_EQ(rd32(bytes, 10), uint32_t{(1 << 5) | 1} << 16);
}

TEST(Zip, WriterWithoutFinishWritesNothing) {
  const std::string path = temp_path("unfinished.zip");
  {
    ZipWriter zip(path);
    zip.add("a", std::vector<uint8_t>{1, 2, 3}, ZipMethod::kStored);
    EXPECT_THAT(p3d::test::input_error_of([&] { zip.add("a", std::vector<uint8_t>{}, ZipMethod::kStored); }),
                HasSubstr("duplicate member name 'a'"));
  }
  EXPECT_FALSE(std::filesystem::exists(path));
}

TEST(Zip, ArchiveCommentIsSkipped) {
  std::vector<uint8_t> z = read_file_bytes(kDir + "savez_compressed.npz");
  // A comment that itself contains an EOCD signature must not confuse the search.
  const std::string comment = "comment PK\x05\x06 with a fake signature";
  wr16(z, eocd_of(z) + 20, static_cast<uint16_t>(comment.size()));
  z.insert(z.end(), comment.begin(), comment.end());
  expect_savez_content(decode_npz(z.data(), z.size()));
}

TEST(Zip, DataDescriptorSizesComeFromTheCentralDirectory) {
  const std::vector<uint8_t> content = encode_npy(NdArray(DType::kUInt8, {5}));
  std::vector<uint8_t> z = zip_of("x.npy", content, ZipMethod::kDeflated);
  const size_t cd = central_of(z);
  const uint32_t crc = rd32(z, cd + 16), csize = rd32(z, cd + 20), usize = rd32(z, cd + 24);
  // Set bit 3, zero the local header's CRC and sizes, append a signed data descriptor.
  wr16(z, 6, 0x0008);
  wr32(z, 14, 0);
  wr32(z, 18, 0);
  wr32(z, 22, 0);
  wr16(z, cd + 8, 0x0008);
  std::vector<uint8_t> desc(16);
  wr32(desc, 0, 0x08074b50);
  wr32(desc, 4, crc);
  wr32(desc, 8, csize);
  wr32(desc, 12, usize);
  z.insert(z.begin() + static_cast<long>(cd), desc.begin(), desc.end());
  wr32(z, eocd_of(z) + 16, static_cast<uint32_t>(cd + 16));
  const ZipReader zip(z.data(), z.size());
  EXPECT_EQ(zip.read("x.npy"), content);
  EXPECT_EQ(decode_npz(z.data(), z.size()).at("x").shape, (std::vector<int64_t>{5}));
}

TEST(Zip, CorruptArchivesThrowNamingTheMember) {
  const std::vector<uint8_t> stored = read_file_bytes(kDir + "savez.npz");
  // Bad CRC: flip the last data byte of b.npy (the npy itself stays valid).
  std::vector<uint8_t> z = stored;
  const size_t cd = central_of(z);
  z[cd - 1] ^= 0x01;
  EXPECT_THAT(npz_error(z), HasSubstr("t.npz: member 'b.npy': CRC-32 mismatch (central directory 0x"));
  // Unsupported method and encryption flag in the central directory.
  z = stored;
  wr16(z, cd + 10, 12);
  EXPECT_THAT(npz_error(z), HasSubstr("t.npz: member 'a.npy': unsupported compression method 12"));
  z = stored;
  wr16(z, cd + 8, 1);
  EXPECT_THAT(npz_error(z), HasSubstr("member 'a.npy': encrypted members are not supported"));
  // A local header whose name length moves the data, or an offset pointing past the data.
  // (libzip reads the data where the local header says without checking its signature; the
  // CRC-32 still guards the bytes.)
  z = stored;
  wr16(z, 26, 200);
  EXPECT_THAT(npz_error(z), HasSubstr("t.npz: member 'a.npy': "));
  z = stored;
  wr32(z, cd + 42, 0x7fffffff);
  EXPECT_THAT(npz_error(z), HasSubstr("t.npz: member 'a.npy': cannot open its data ("));
  // Stored member whose sizes disagree, or reach into the central directory.
  z = stored;
  wr32(z, cd + 20, rd32(z, cd + 20) + 1);
  EXPECT_THAT(npz_error(z), HasSubstr("stored member has compressed size 153 != uncompressed size 152"));
  z = stored;
  wr32(z, cd + 20, 100000);
  wr32(z, cd + 24, 100000);
  EXPECT_THAT(npz_error(z), HasSubstr("member 'a.npy': data (100000 bytes) extends past the end of the archive"));
  // Not a zip at all, and a broken central directory.
  const std::vector<uint8_t> npy = read_file_bytes(kDir + "float32_c.npy");
  EXPECT_THAT(npz_error(npy), HasSubstr("t.npz: not a readable zip archive (Not a zip archive)"));
  EXPECT_THAT(npz_error({1, 2, 3}), HasSubstr("t.npz: not a zip archive (3 bytes"));
  z = stored;
  z[cd] = 'X';
  EXPECT_THAT(npz_error(z), HasSubstr("t.npz: not a readable zip archive ("));
  z = stored;
  wr16(z, eocd_of(z) + 10, 60000);
  wr16(z, eocd_of(z) + 8, 60000);
  EXPECT_THAT(npz_error(z), HasSubstr("t.npz: not a readable zip archive (Zip archive inconsistent)"));
  z = stored;
  wr32(z, eocd_of(z) + 16, 0xfffffff0u);
  EXPECT_THAT(npz_error(z), HasSubstr("t.npz: not a readable zip archive (Zip archive inconsistent)"));
}

TEST(Zip, CorruptDeflateData) {
  const std::vector<uint8_t> text(5000, 'q');
  const std::vector<uint8_t> z = zip_of("t.txt", text, ZipMethod::kDeflated);
  const size_t cd = central_of(z);
  const size_t data_start = 30 + 5;
  auto read_err = [](const std::vector<uint8_t>& bytes) {
    return p3d::test::input_error_of([&] { ZipReader(bytes.data(), bytes.size(), "d.zip").read("t.txt"); });
  };
  // Declared size larger / smaller than the stream's real content.
  std::vector<uint8_t> bad = z;
  wr32(bad, cd + 24, 6000);
  EXPECT_THAT(read_err(bad), HasSubstr("d.zip: member 't.txt': data ends after 5000 bytes, central directory says 6000"));
  bad = z;
  wr32(bad, cd + 24, 4000);
  EXPECT_THAT(read_err(bad), HasSubstr("d.zip: member 't.txt': data is longer than the declared 4000 bytes"));
  bad = z;
  wr32(bad, cd + 24, 0x7fffffff);
  EXPECT_THAT(read_err(bad), HasSubstr("declared size 2147483647 is impossible"));
  // Compressed size cut short: the stream is truncated.
  bad = z;
  wr32(bad, cd + 20, rd32(bad, cd + 20) - 2);
  EXPECT_THAT(read_err(bad), HasSubstr("d.zip: member 't.txt': "));
  // Garbage deflate data.
  bad = z;
  bad[data_start] = 0xff;
  EXPECT_THAT(read_err(bad), HasSubstr("d.zip: member 't.txt': corrupt or truncated data after 0 of 5000 bytes (Zlib error"));
  // Every single-byte corruption of the compressed data is caught (inflate error or CRC).
  for (size_t i = data_start; i < cd; ++i) {
    bad = z;
    bad[i] ^= 0x5a;
    EXPECT_THAT(read_err(bad), HasSubstr("d.zip: member 't.txt': ")) << i;
  }
}

TEST(Zip, TruncatedArchivesThrowAtEveryOffset) {
  for (const char* file : {"savez.npz", "savez_compressed.npz"}) {
    const std::vector<uint8_t> z = read_file_bytes(kDir + file);
    for (size_t n = 0; n < z.size(); ++n) {
      const std::vector<uint8_t> cut(z.begin(), z.begin() + static_cast<long>(n));
      EXPECT_THAT(npz_error(cut, "cut.npz"), HasSubstr("cut.npz: ")) << file << " at " << n;
    }
  }
}

TEST(Npz, MemberErrorsNameArchiveAndMember) {
  // A member that is not a .npy.
  const std::string text = "hello, this is not numpy data";
  std::vector<uint8_t> z = zip_of("x.npy", std::vector<uint8_t>(text.begin(), text.end()),
                                  ZipMethod::kDeflated);
  EXPECT_EQ(npz_error(z), "t.npz: member 'x.npy': not a .npy file (bad magic)");
  // A .npy whose shape needs more data than the member holds.
  std::vector<uint8_t> npy = encode_npy(NdArray(DType::kInt16, {3}));
  npy.resize(npy.size() - 2);
  z = zip_of("y.npy", npy, ZipMethod::kStored);
  EXPECT_THAT(npz_error(z), HasSubstr("t.npz: member 'y.npy': data size mismatch: shape (3,) of '<i2' needs 6 bytes, the file holds 4"));
  // Unknown dtype inside a member.
  npy = encode_npy(NdArray(DType::kInt16, {3}));
  npy[22] = 'c';  // '<i2' -> '<c2'
  z = zip_of("z.npy", npy, ZipMethod::kDeflated);
  EXPECT_THAT(npz_error(z), HasSubstr("t.npz: member 'z.npy': unsupported dtype descr '<c2'"));
  // Two members mapping to the same key.
  std::ostringstream out;
  {
    const std::vector<uint8_t> good = encode_npy(NdArray(DType::kUInt8, {1}));
    ZipWriter w(out);
    w.add("k", good, ZipMethod::kStored);
    w.add("k.npy", good, ZipMethod::kStored);
    w.finish();
  }
  const std::string s = out.str();
  z.assign(s.begin(), s.end());
  EXPECT_THAT(npz_error(z), HasSubstr("both map to key 'k'"));
}

TEST(Npz, MissingFilesNameThePath) {
  const std::string missing = kDir + "no_such.npz";
  EXPECT_EQ(p3d::test::input_error_of([&] { read_npz(missing); }), missing + ": file not found");
  EXPECT_EQ(p3d::test::input_error_of([&] { read_npz_array(missing, "a"); }), missing + ": file not found");
  EXPECT_THAT(p3d::test::input_error_of([&] { read_npz(kDir); }), HasSubstr("is a directory"));
}

TEST(Npz, EmptyArchive) {
  const std::string path = temp_path("empty.npz");
  write_npz(path, std::vector<NpzMember>{}, true);
  EXPECT_TRUE(read_npz(path).empty());
  EXPECT_EQ(p3d::test::input_error_of([&] { read_npz_array(path, "a"); }),
            path + ": no array 'a' (available keys: none)");
  std::filesystem::remove(path);
}

TEST(Npz, FailedWriteKeepsTheOldFile) {
  const std::string path = temp_path("keep.npz");
  NdArray good(DType::kFloat32, {2});
  write_npz(path, {{"g", &good, false}}, false);
  const std::vector<uint8_t> before = read_file_bytes(path);
  NdArray bad(DType::kFloat32, {4});
  bad.data.resize(3);
  EXPECT_THAT(p3d::test::input_error_of([&] { write_npz(path, {{"g", &good, false}, {"bad", &bad, false}}, true); }),
              HasSubstr(path + ": key 'bad': npy header: array data has 3 bytes"));
  EXPECT_THAT(p3d::test::input_error_of([&] { write_npz(path, {{"g", &good, false}, {"g", &good, false}}, true); }),
              HasSubstr(path + ": duplicate key 'g'"));
  EXPECT_EQ(read_file_bytes(path), before);
  for (const auto& entry : std::filesystem::directory_iterator(::testing::TempDir()))
    EXPECT_EQ(entry.path().string().find("keep.npz.tmp"), std::string::npos);
  std::filesystem::remove(path);
}

TEST(Zip, Crc32MatchesKnownValue) {
  const std::string s = "123456789";
  EXPECT_EQ(crc32_update(0, reinterpret_cast<const uint8_t*>(s.data()), s.size()), 0xcbf43926u);
}

}  // namespace
}  // namespace p3d::io
