// SPDX-License-Identifier: MIT
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <ostream>
#include <string>
#include <vector>

// libzip's handles, kept out of this header (only zip.cpp includes <zip.h>).
struct zip;
struct zip_file;
struct zip_source;

namespace p3d::io {

/// Compression methods the zip reader and writer support (the zip "method" field).
enum class ZipMethod : uint16_t {
  kStored = 0,
  kDeflated = 8,
};

/// One member as described by the central directory (zip64 fields already applied).
struct ZipEntry {
  std::string name;
  uint16_t method = 0;     // 0 stored, 8 deflated (anything else is rejected on read)
  bool encrypted = false;  // rejected on read
  uint32_t crc32 = 0;   // CRC-32 of the uncompressed bytes
  uint64_t compressed_size = 0;
  uint64_t uncompressed_size = 0;
};

class ZipReader;

/// Sequential reader of one member's uncompressed bytes, obtained from ZipReader::open().
/// libzip inflates straight into the caller's buffer (no intermediate copy of the output) and
/// checks the CRC-32 and the size when the member's end is reached, which finish() does. The
/// ZipReader must outlive the stream; a reader's streams are used from one thread at a time.
class ZipMemberStream {
 public:
  ZipMemberStream(ZipMemberStream&&) noexcept;
  ZipMemberStream& operator=(ZipMemberStream&&) noexcept;
  ZipMemberStream(const ZipMemberStream&) = delete;
  ZipMemberStream& operator=(const ZipMemberStream&) = delete;
  ~ZipMemberStream();

  /// Uncompressed size from the central directory.
  uint64_t size() const { return entry_.uncompressed_size; }
  /// Uncompressed bytes not read yet.
  uint64_t remaining() const { return entry_.uncompressed_size - produced_; }
  const ZipEntry& entry() const { return entry_; }

  /// Reads exactly `n` bytes into `dst`; throws InputError naming the archive and member when
  /// fewer remain or the compressed data is corrupt or truncated.
  void read(uint8_t* dst, size_t n);
  /// Checks that every byte was read, the member ends exactly there, and its CRC-32 matches the
  /// central directory. Throws InputError otherwise.
  void finish();

 private:
  friend class ZipReader;
  ZipMemberStream(std::string where, ZipEntry entry, zip_file* file);
  void close();
  /// Throws the InputError of a failed zip_fread (CRC mismatch or corrupt data), `at` saying where.
  [[noreturn]] void throw_read_error(const std::string& at) const;

  std::string where_;  // "<archive>: member '<name>'"
  ZipEntry entry_;
  zip_file* file_ = nullptr;
  uint64_t produced_ = 0;  // uncompressed bytes returned to the caller
};

/// Reads zip archives (what numpy's savez/savez_compressed and python's zipfile write) with
/// libzip: stored and deflated members, ZIP64, data descriptors, archive comments. Every member
/// is CRC-32 checked on extraction.
///
/// Over a file, libzip reads the central directory, then each member on demand. Over a memory
/// buffer nothing is copied (the caller keeps the buffer alive). A reader and its streams
/// are used from one thread at a time (libzip's archive handle is not thread-safe).
///
///   ZipReader zip("sample.npz");
///   for (const std::string& n : zip.names()) std::vector<uint8_t> bytes = zip.read(n);
///
/// All malformed input throws InputError naming the archive (path or "<memory>") and, for a
/// member's data, the member.
class ZipReader {
 public:
  /// Opens the archive at `path` and parses its central directory.
  explicit ZipReader(const std::string& path);
  /// Parses an archive held in memory; `data` must outlive the reader. `name` is used in errors.
  ZipReader(const uint8_t* data, size_t size, std::string name = "<memory>");
  ZipReader(ZipReader&&) noexcept;
  ZipReader& operator=(ZipReader&&) noexcept;
  ZipReader(const ZipReader&) = delete;
  ZipReader& operator=(const ZipReader&) = delete;
  ~ZipReader();

  /// Member names in central-directory order.
  std::vector<std::string> names() const;
  bool contains(const std::string& name) const;
  /// Central-directory record of `name`; throws InputError when absent.
  const ZipEntry& entry(const std::string& name) const;
  const std::vector<ZipEntry>& entries() const { return entries_; }
  /// The archive's path or the in-memory name given to the constructor.
  const std::string& archive_name() const { return name_; }

  /// Whole uncompressed content of member `name` (CRC checked).
  std::vector<uint8_t> read(const std::string& name) const;
  /// A sequential stream over member `name`, for decoding without an intermediate buffer.
  ZipMemberStream open(const std::string& name) const;

 private:
  void open_source(zip_source* source);  // takes the source; frees it on failure
  void list_entries();
  void release();

  std::string name_;
  uint64_t size_ = 0;          // archive bytes
  zip* archive_ = nullptr;
  std::vector<ZipEntry> entries_;
  std::map<std::string, size_t> index_;  // name -> position in entries_ (= libzip's index)
};

/// A contiguous run of bytes that a zip member is assembled from (no ownership).
struct ByteSpan {
  const uint8_t* data = nullptr;
  size_t size = 0;
};

/// Writes zip archives that python's zipfile, numpy.load and `unzip` read, with libzip. Members
/// are stored or deflated (zlib level `level`); libzip adds ZIP64 records where a size, an
/// offset or the member count needs them. Timestamps are fixed to 1980-01-01 00:00 so output is
/// reproducible.
///
/// Members are read from their parts when finish() writes the archive, so the parts given to
/// add() must stay alive and unchanged until then (nothing is copied).
/// Two modes:
///  - ZipWriter(path): nothing is visible at `path` until finish(), which writes the whole
///    archive atomically with write_file_atomic;
///  - ZipWriter(std::ostream&): finish() streams the archive to `out`, which must be seekable
///    (libzip rewrites each local header once the member's compressed size is known); use it
///    inside a write_file_atomic callback to write large archives atomically without buffering.
/// A writer destroyed without finish() writes nothing.
///
///   ZipWriter zip(path);
///   zip.add("a.txt", text_bytes, ZipMethod::kDeflated);
///   zip.finish();
class ZipWriter {
 public:
  explicit ZipWriter(const std::string& path);
  explicit ZipWriter(std::ostream& out);
  ZipWriter(const ZipWriter&) = delete;
  ZipWriter& operator=(const ZipWriter&) = delete;
  ~ZipWriter();

  /// Adds member `name` whose content is the concatenation of `parts` (kept by reference until
  /// finish()). Throws InputError on a duplicate or empty name, a bad level, or after finish().
  void add(const std::string& name, const std::vector<ByteSpan>& parts, ZipMethod method,
           int level = -1);
  void add(const std::string& name, const std::vector<uint8_t>& bytes, ZipMethod method,
           int level = -1);
  /// Writes the archive (in path mode, the file). Call exactly once.
  void finish();

 private:
  struct Sink;
  void write_archive(std::ostream& out);

  struct Member {
    std::string name;
    std::vector<ByteSpan> parts;
    ZipMethod method;
    int level;
  };
  std::string path_;
  std::ostream* out_ = nullptr;
  bool finished_ = false;
  std::vector<Member> members_;
  std::map<std::string, size_t> names_;
};

/// CRC-32 (zip/zlib polynomial) of `n` bytes, continuing from `crc` (start with 0).
uint32_t crc32_update(uint32_t crc, const uint8_t* data, size_t n);

}  // namespace p3d::io
