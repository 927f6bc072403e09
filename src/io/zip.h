// SPDX-License-Identifier: MIT
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <ostream>
#include <string>
#include <vector>

namespace p3d::io {

/// Compression methods the zip reader and writer support (the zip "method" field).
enum class ZipMethod : uint16_t {
  kStored = 0,
  kDeflated = 8,
};

/// One member as described by the central directory (zip64 fields already applied).
struct ZipEntry {
  std::string name;
  uint16_t method = 0;          // 0 stored, 8 deflated (anything else is rejected on read)
  uint16_t flags = 0;           // general-purpose bit flags (bit 3: data descriptor follows)
  uint32_t crc32 = 0;           // CRC-32 of the uncompressed bytes
  uint64_t compressed_size = 0;
  uint64_t uncompressed_size = 0;
  uint64_t local_header_offset = 0;
};

class ZipReader;

/// Sequential reader of one member's uncompressed bytes, obtained from ZipReader::open().
/// Inflates straight into the caller's buffer (no intermediate copy of the output) and updates
/// the CRC-32 as it goes; finish() checks that the member was consumed exactly and that the
/// CRC matches. The ZipReader must outlive the stream. Not thread-safe (one stream per thread;
/// several streams over one ZipReader may run concurrently).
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
  /// Checks that every byte was read, the deflate stream ends exactly there, and the CRC-32
  /// matches the central directory. Throws InputError otherwise.
  void finish();

 private:
  friend class ZipReader;
  struct Inflater;
  ZipMemberStream(const ZipReader* reader, ZipEntry entry, uint64_t data_offset);
  void read_stored(uint8_t* dst, size_t n);
  void read_deflated(uint8_t* dst, size_t n);
  void refill_input();
  std::string where() const;

  const ZipReader* reader_;
  ZipEntry entry_;
  uint64_t data_offset_;       // absolute offset of the member's (compressed) data
  uint64_t consumed_ = 0;      // compressed bytes handed to zlib (or copied, when stored)
  uint64_t produced_ = 0;      // uncompressed bytes returned to the caller
  uint32_t crc_ = 0;
  bool stream_end_ = false;    // zlib reported Z_STREAM_END
  std::unique_ptr<Inflater> inflater_;
};

/// Reads zip archives (what numpy's savez/savez_compressed and python's zipfile write):
/// stored and deflated members, ZIP64 (end-of-central-directory locator/record and zip64
/// extra fields), data descriptors (sizes are taken from the central directory), archive
/// comments. Every member is CRC-32 checked on extraction.
///
/// Over a file the archive is read with pread() on demand: only the central directory is
/// kept in memory, and members are decompressed straight into the caller's buffer. Over a
/// memory buffer nothing is copied (the caller keeps the buffer alive).
/// Const methods are safe to call from several threads at once.
///
///   ZipReader zip("sample.npz");
///   for (const std::string& n : zip.names()) std::vector<uint8_t> bytes = zip.read(n);
///
/// All malformed input throws InputError naming the archive (path or "<memory>") and the field.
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
  friend class ZipMemberStream;
  void parse_central_directory();
  /// Reads `n` bytes at absolute `offset`; throws InputError when out of range.
  void read_at(uint64_t offset, uint8_t* dst, size_t n, const char* what) const;
  /// Direct pointer into the archive when it is in memory, else nullptr.
  const uint8_t* memory_at(uint64_t offset) const { return mem_ ? mem_ + offset : nullptr; }

  std::string name_;
  int fd_ = -1;
  const uint8_t* mem_ = nullptr;
  uint64_t size_ = 0;
  uint64_t cd_offset_ = 0;  // members' data must lie before the central directory
  std::vector<ZipEntry> entries_;
  std::map<std::string, size_t> index_;
};

/// A contiguous run of bytes that a zip member is assembled from (no ownership).
struct ByteSpan {
  const uint8_t* data = nullptr;
  size_t size = 0;
};

/// Writes zip archives that python's zipfile, numpy.load and `unzip` read. Members are stored
/// or deflated (raw deflate, zlib level `level`); ZIP64 records are used automatically when a
/// size, an offset or the member count needs them (or always, with force_zip64). Timestamps are
/// fixed to 1980-01-01 00:00 so output is reproducible.
///
/// Two modes:
///  - ZipWriter(path): nothing is visible at `path` until finish(), which writes the whole
///    archive atomically with write_file_atomic (members are held in memory until then);
///  - ZipWriter(std::ostream&): members are streamed to `out` as they are added (use inside a
///    write_file_atomic callback to write large archives atomically without buffering).
/// A writer destroyed without finish() writes nothing at `path`.
///
///   ZipWriter zip(path);
///   zip.add("a.txt", text_bytes, ZipMethod::kDeflated);
///   zip.finish();
class ZipWriter {
 public:
  explicit ZipWriter(const std::string& path, bool force_zip64 = false);
  explicit ZipWriter(std::ostream& out, bool force_zip64 = false);
  ZipWriter(const ZipWriter&) = delete;
  ZipWriter& operator=(const ZipWriter&) = delete;
  ~ZipWriter();

  /// Adds member `name` whose content is the concatenation of `parts`. Deflated members are
  /// compressed in memory first (so the local header carries the real sizes and CRC).
  /// Throws InputError on a duplicate or empty name, or after finish().
  void add(const std::string& name, const std::vector<ByteSpan>& parts, ZipMethod method,
           int level = -1);
  void add(const std::string& name, const std::vector<uint8_t>& bytes, ZipMethod method,
           int level = -1);
  /// Writes the central directory (and, in path mode, the file). Call exactly once.
  void finish();

 private:
  void emit(const uint8_t* data, size_t n);
  void emit(const std::vector<uint8_t>& bytes) { emit(bytes.data(), bytes.size()); }

  std::string path_;
  std::ostream* out_ = nullptr;
  std::vector<uint8_t> buffer_;  // path mode: the archive so far
  bool force_zip64_;
  bool finished_ = false;
  uint64_t offset_ = 0;
  std::vector<ZipEntry> entries_;
  std::map<std::string, size_t> names_;
};

/// CRC-32 (zip/zlib polynomial) of `n` bytes, continuing from `crc` (start with 0).
uint32_t crc32_update(uint32_t crc, const uint8_t* data, size_t n);

}  // namespace p3d::io
