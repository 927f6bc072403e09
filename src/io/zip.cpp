// SPDX-License-Identifier: MIT
#include "io/zip.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zip.h>
#include <zlib.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <new>

#include "core/atomic_file.h"
#include "core/error.h"
#include "io/npy.h"

namespace p3d::io {

namespace {

// The smallest zip archive is its 22-byte end-of-central-directory record.
constexpr uint64_t kEocdBytes = 22;
// Deflate cannot expand data by more than 1032:1 (a 258-byte match coded in 2 bits); a larger
// declared size is corrupt, and refusing it bounds the allocation a hostile header can cause.
constexpr uint64_t kMaxDeflateRatio = 1032;
constexpr uint16_t kDosDate1980 = (0 << 9) | (1 << 5) | 1;  // 1980-01-01
constexpr uint32_t kUnixFileAttr = 0100644u << 16;
// zlib's default level, as numpy's savez_compressed uses (libzip's own default is 9).
constexpr int kDefaultDeflateLevel = 6;
constexpr size_t kReadChunk = size_t{1} << 20;

std::string hex32(uint32_t v) {
  static const char* digits = "0123456789abcdef";
  std::string s = "0x";
  for (int i = 7; i >= 0; --i) s += digits[(v >> (4 * i)) & 0xf];
  return s;
}

// A libzip error as one phrase, e.g. "Not a zip archive" or "Read error: No such file".
std::string describe(zip_error_t* error) { return zip_error_strerror(error); }

// Owns a zip_error_t (libzip allocates its message string lazily).
struct ErrorHolder {
  zip_error_t error;
  ErrorHolder() { zip_error_init(&error); }
  ~ErrorHolder() { zip_error_fini(&error); }
  ErrorHolder(const ErrorHolder&) = delete;
  ErrorHolder& operator=(const ErrorHolder&) = delete;
};

}  // namespace

uint32_t crc32_update(uint32_t crc, const uint8_t* data, size_t n) {
  uLong c = crc;
  while (n > 0) {
    const uInt chunk = static_cast<uInt>(std::min<size_t>(n, size_t{1} << 30));
    c = ::crc32(c, data, chunk);
    data += chunk;
    n -= chunk;
  }
  return static_cast<uint32_t>(c);
}

// ---------------------------------------------------------------------------------------------
// ZipReader

ZipReader::ZipReader(const std::string& path) : name_(path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    const int err = errno;
    P3D_CHECK_INPUT(err != ENOENT, path, ": file not found");
    throw InputError(str_cat(path, ": cannot open: ", std::strerror(err)));
  }
  struct stat st {};
  const bool stat_ok = ::fstat(fd, &st) == 0;
  const int stat_errno = errno;
  if (!stat_ok || S_ISDIR(st.st_mode) || static_cast<uint64_t>(st.st_size) < kEocdBytes) {
    ::close(fd);
    P3D_CHECK_INPUT(stat_ok, path, ": cannot stat: ", std::strerror(stat_errno));
    P3D_CHECK_INPUT(!S_ISDIR(st.st_mode), path, ": is a directory, expected a zip archive");
    throw InputError(str_cat(path, ": not a zip archive (", st.st_size,
                             " bytes, too small for an end-of-central-directory record)"));
  }
  size_ = static_cast<uint64_t>(st.st_size);
  std::FILE* file = ::fdopen(fd, "rb");
  if (file == nullptr) {
    ::close(fd);
    throw std::bad_alloc();
  }
  // libzip inflates a member from 8 KiB reads, each after a seek: a 1 MiB stdio buffer (seeks
  // inside it are free) makes that one read(2) per MiB.
  std::setvbuf(file, nullptr, _IOFBF, size_t{1} << 20);
  ErrorHolder e;
  zip_source_t* source = zip_source_filep_create(file, 0, -1, &e.error);  // owns `file`
  if (source == nullptr) {
    std::fclose(file);
    throw InputError(str_cat(path, ": cannot open: ", describe(&e.error)));
  }
  open_source(source);
}

void ZipReader::open_source(zip_source* source) {
  ErrorHolder e;
  archive_ = zip_open_from_source(source, ZIP_RDONLY, &e.error);
  if (archive_ == nullptr) {
    zip_source_free(source);
    throw InputError(str_cat(name_, ": not a readable zip archive (", describe(&e.error), ")"));
  }
  list_entries();
}

ZipReader::ZipReader(const uint8_t* data, size_t size, std::string name)
    : name_(std::move(name)), size_(size) {
  P3D_CHECK_INPUT(data != nullptr || size == 0, name_, ": null buffer of ", size, " bytes");
  P3D_CHECK_INPUT(size >= kEocdBytes, name_, ": not a zip archive (", size,
                  " bytes, too small for an end-of-central-directory record)");
  ErrorHolder e;
  zip_source_t* source = zip_source_buffer_create(data, size, /*freep=*/0, &e.error);
  if (source == nullptr) throw std::bad_alloc();
  open_source(source);
}

ZipReader::ZipReader(ZipReader&& o) noexcept
    : name_(std::move(o.name_)), size_(o.size_), archive_(o.archive_),
      entries_(std::move(o.entries_)), index_(std::move(o.index_)) {
  o.archive_ = nullptr;
}

ZipReader& ZipReader::operator=(ZipReader&& o) noexcept {
  if (this != &o) {
    release();
    name_ = std::move(o.name_);
    size_ = o.size_;
    archive_ = o.archive_;
    entries_ = std::move(o.entries_);
    index_ = std::move(o.index_);
    o.archive_ = nullptr;
  }
  return *this;
}

ZipReader::~ZipReader() { release(); }

void ZipReader::release() {
  if (archive_ != nullptr) zip_discard(archive_);
  archive_ = nullptr;
}

void ZipReader::list_entries() {
  try {
    const zip_int64_t n = zip_get_num_entries(archive_, 0);
    P3D_CHECK_INPUT(n >= 0, name_, ": cannot count the members");
    entries_.reserve(static_cast<size_t>(n));
    for (zip_int64_t i = 0; i < n; ++i) {
      zip_stat_t st;
      zip_stat_init(&st);
      // ZIP_FL_ENC_RAW: names exactly as stored, as python's zipfile gives them for UTF-8 names.
      P3D_CHECK_INPUT(zip_stat_index(archive_, static_cast<zip_uint64_t>(i), ZIP_FL_ENC_RAW, &st) == 0,
                      name_, ": central directory entry ", i, " is unreadable (",
                      describe(zip_get_error(archive_)), ")");
      const zip_uint64_t need = ZIP_STAT_NAME | ZIP_STAT_SIZE | ZIP_STAT_COMP_SIZE | ZIP_STAT_CRC |
                                ZIP_STAT_COMP_METHOD | ZIP_STAT_ENCRYPTION_METHOD;
      P3D_CHECK_INPUT((st.valid & need) == need, name_, ": central directory entry ", i,
                      " is incomplete");
      ZipEntry entry;
      entry.name = st.name;
      entry.method = st.comp_method;
      entry.crc32 = st.crc;
      entry.compressed_size = st.comp_size;
      entry.uncompressed_size = st.size;
      entry.encrypted = st.encryption_method != ZIP_EM_NONE;  // refused by open()
      P3D_CHECK_INPUT(index_.emplace(entry.name, entries_.size()).second, name_,
                      ": duplicate member name '", entry.name, "'");
      entries_.push_back(std::move(entry));
    }
  } catch (...) {
    zip_discard(archive_);
    archive_ = nullptr;
    throw;
  }
}

std::vector<std::string> ZipReader::names() const {
  std::vector<std::string> out;
  out.reserve(entries_.size());
  for (const ZipEntry& e : entries_) out.push_back(e.name);
  return out;
}

bool ZipReader::contains(const std::string& name) const { return index_.count(name) != 0; }

const ZipEntry& ZipReader::entry(const std::string& name) const {
  const auto it = index_.find(name);
  P3D_CHECK_INPUT(it != index_.end(), name_, ": no member named '", name, "'");
  return entries_[it->second];
}

ZipMemberStream ZipReader::open(const std::string& name) const {
  const size_t index = [&] {
    const auto it = index_.find(name);
    P3D_CHECK_INPUT(it != index_.end(), name_, ": no member named '", name, "'");
    return it->second;
  }();
  const ZipEntry& e = entries_[index];
  std::string where = str_cat(name_, ": member '", e.name, "'");
  P3D_CHECK_INPUT(!e.encrypted, where, ": encrypted members are not supported");
  P3D_CHECK_INPUT(e.method == 0 || e.method == 8, where, ": unsupported compression method ",
                  e.method, " (only stored and deflated are supported)");
  // Checked before anything is allocated for the member: a hostile directory cannot make a
  // tiny archive claim gigabytes.
  P3D_CHECK_INPUT(e.compressed_size <= size_, where, ": data (", e.compressed_size,
                  " bytes) extends past the end of the archive (", size_, " bytes)");
  if (e.method == 0) {
    P3D_CHECK_INPUT(e.compressed_size == e.uncompressed_size, where, ": stored member has ",
                    "compressed size ", e.compressed_size, " != uncompressed size ",
                    e.uncompressed_size);
  } else {
    P3D_CHECK_INPUT(e.uncompressed_size <= e.compressed_size * kMaxDeflateRatio + 1024, where,
                    ": declared size ", e.uncompressed_size, " is impossible for ",
                    e.compressed_size, " bytes of deflate data");
  }
  zip_file_t* file = zip_fopen_index(archive_, index, 0);
  P3D_CHECK_INPUT(file != nullptr, where, ": cannot open its data (", describe(zip_get_error(archive_)), ")");
  return ZipMemberStream(std::move(where), e, file);
}

std::vector<uint8_t> ZipReader::read(const std::string& name) const {
  ZipMemberStream s = open(name);
  std::vector<uint8_t> out;
  detail::read_into_buffer(out, s.size(), [&](uint8_t* dst, size_t n) { s.read(dst, n); });
  s.finish();
  return out;
}

// ---------------------------------------------------------------------------------------------
// ZipMemberStream

ZipMemberStream::ZipMemberStream(std::string where, ZipEntry entry, zip_file* file)
    : where_(std::move(where)), entry_(std::move(entry)), file_(file) {}

ZipMemberStream::ZipMemberStream(ZipMemberStream&& o) noexcept
    : where_(std::move(o.where_)), entry_(std::move(o.entry_)), file_(o.file_), produced_(o.produced_) {
  o.file_ = nullptr;
}

ZipMemberStream& ZipMemberStream::operator=(ZipMemberStream&& o) noexcept {
  if (this != &o) {
    close();
    where_ = std::move(o.where_);
    entry_ = std::move(o.entry_);
    file_ = o.file_;
    produced_ = o.produced_;
    o.file_ = nullptr;
  }
  return *this;
}

ZipMemberStream::~ZipMemberStream() { close(); }

void ZipMemberStream::close() {
  if (file_ != nullptr) zip_fclose(file_);
  file_ = nullptr;
}

void ZipMemberStream::read(uint8_t* dst, size_t n) {
  P3D_CHECK_INPUT(n <= remaining(), where_, ": read of ", n, " bytes past the end of the ",
                  entry_.uncompressed_size, "-byte member");
  P3D_CHECK_INPUT(file_ != nullptr, where_, ": read after the stream was finished");
  size_t done = 0;
  while (done < n) {
    // libzip computes the CRC-32 over what one call produced: 1 MiB pieces are still in the
    // cache when it does (one 64 MiB call read the volume back from memory, ~12 % slower), and
    // stored data of that size bypasses the stdio buffer (one copy).
    const zip_int64_t got = zip_fread(file_, dst + done, std::min(n - done, kReadChunk));
    if (got < 0) throw_read_error(str_cat("after ", produced_, " of ", entry_.uncompressed_size, " bytes"));
    P3D_CHECK_INPUT(got > 0, where_, ": data ends after ", produced_, " bytes, central directory says ",
                    entry_.uncompressed_size);
    done += static_cast<size_t>(got);
    produced_ += static_cast<uint64_t>(got);
  }
}

void ZipMemberStream::throw_read_error(const std::string& at) const {
  zip_error_t* error = zip_file_get_error(file_);
  P3D_CHECK_INPUT(zip_error_code_zip(error) != ZIP_ER_CRC, where_, ": CRC-32 mismatch (central directory ",
                  hex32(entry_.crc32), ")");
  throw InputError(str_cat(where_, ": corrupt or truncated data ", at, " (", describe(error), ")"));
}

void ZipMemberStream::finish() {
  P3D_CHECK_INPUT(produced_ == entry_.uncompressed_size, where_, ": only ", produced_, " of ",
                  entry_.uncompressed_size, " bytes were consumed");
  P3D_CHECK_INPUT(file_ != nullptr, where_, ": finish() called twice");
  // Reading at the end is what makes libzip compare the CRC-32 and size with the directory.
  uint8_t extra_byte;
  const zip_int64_t got = zip_fread(file_, &extra_byte, 1);
  if (got < 0) throw_read_error("at its end");
  P3D_CHECK_INPUT(got == 0, where_, ": data is longer than the declared ", entry_.uncompressed_size,
                  " bytes");
  close();
}

// ---------------------------------------------------------------------------------------------
// ZipWriter

// The archive's destination for libzip: a seekable std::ostream, written from its position at
// the start (libzip writes each member's local header, its data, then rewrites the header).
struct ZipWriter::Sink {
  std::ostream* out;
  std::streamoff base;
  uint64_t position = 0;  // write position relative to base
  uint64_t end = 0;       // bytes written so far (the largest position reached)
  ErrorHolder errors;

  Sink(std::ostream* destination, std::streamoff start) : out(destination), base(start) {}

  zip_int64_t fail(int code) {
    zip_error_set(&errors.error, code, 0);
    return -1;
  }

  static zip_int64_t callback(void* user, void* data, zip_uint64_t len, zip_source_cmd_t cmd) {
    Sink& s = *static_cast<Sink*>(user);
    switch (cmd) {
      case ZIP_SOURCE_SUPPORTS:
        return ZIP_SOURCE_SUPPORTS_WRITABLE;
      case ZIP_SOURCE_STAT: {
        // No archive there yet: zip_open_from_source(ZIP_CREATE) then starts an empty one.
        zip_error_set(&s.errors.error, ZIP_ER_READ, ENOENT);
        return -1;
      }
      case ZIP_SOURCE_ERROR:
        return zip_error_to_data(&s.errors.error, data, len);
      case ZIP_SOURCE_BEGIN_WRITE:
        s.position = 0;
        s.end = 0;
        return 0;
      case ZIP_SOURCE_WRITE: {
        s.out->seekp(s.base + static_cast<std::streamoff>(s.position));
        s.out->write(static_cast<const char*>(data), static_cast<std::streamsize>(len));
        if (!s.out->good()) return s.fail(ZIP_ER_WRITE);
        s.position += len;
        s.end = std::max(s.end, s.position);
        return static_cast<zip_int64_t>(len);
      }
      case ZIP_SOURCE_SEEK_WRITE: {
        const zip_int64_t at = zip_source_seek_compute_offset(s.position, s.end, data, len, &s.errors.error);
        if (at < 0) return -1;
        s.position = static_cast<uint64_t>(at);
        return 0;
      }
      case ZIP_SOURCE_TELL_WRITE:
        return static_cast<zip_int64_t>(s.position);
      case ZIP_SOURCE_COMMIT_WRITE:
        s.out->seekp(s.base + static_cast<std::streamoff>(s.end));
        s.out->flush();
        return s.out->good() ? 0 : s.fail(ZIP_ER_WRITE);
      case ZIP_SOURCE_ROLLBACK_WRITE:
      case ZIP_SOURCE_FREE:
      case ZIP_SOURCE_CLOSE:
      case ZIP_SOURCE_REMOVE:
        return 0;
      default:
        return s.fail(ZIP_ER_OPNOTSUPP);
    }
  }
};

ZipWriter::ZipWriter(const std::string& path) : path_(path) {}

ZipWriter::ZipWriter(std::ostream& out) : out_(&out) {}

ZipWriter::~ZipWriter() = default;

void ZipWriter::add(const std::string& name, const std::vector<uint8_t>& bytes, ZipMethod method,
                    int level) {
  add(name, {ByteSpan{bytes.data(), bytes.size()}}, method, level);
}

void ZipWriter::add(const std::string& name, const std::vector<ByteSpan>& parts, ZipMethod method,
                    int level) {
  const std::string where = path_.empty() ? std::string("zip writer") : path_;
  P3D_CHECK_INPUT(!finished_, where, ": add('", name, "') after finish()");
  P3D_CHECK_INPUT(!name.empty() && name.size() <= 0xffff, where, ": invalid member name length ",
                  name.size());
  P3D_CHECK_INPUT(method == ZipMethod::kStored || method == ZipMethod::kDeflated, where,
                  ": unsupported method ", static_cast<int>(method));
  P3D_CHECK_INPUT(level >= -1 && level <= 9, where, ": deflate level ", level, " out of range");
  P3D_CHECK_INPUT(names_.emplace(name, members_.size()).second, where,
                  ": duplicate member name '", name, "'");
  members_.push_back({name, parts, method, level});
}

void ZipWriter::write_archive(std::ostream& out) {
  const std::string where = path_.empty() ? std::string("zip writer") : path_;
  if (members_.empty()) {
    // libzip writes no file for an archive without members; numpy writes the bare EOCD record.
    const uint8_t eocd[kEocdBytes] = {0x50, 0x4b, 0x05, 0x06};
    out.write(reinterpret_cast<const char*>(eocd), sizeof(eocd));
    P3D_CHECK_INPUT(out.good(), where, ": write failed");
    return;
  }
  Sink sink(&out, static_cast<std::streamoff>(out.tellp()));
  P3D_CHECK_INPUT(sink.base >= 0, where, ": the output stream is not seekable");

  ErrorHolder e;
  zip_source_t* archive_source = zip_source_function_create(&Sink::callback, &sink, &e.error);
  if (archive_source == nullptr) throw std::bad_alloc();
  zip_t* archive = zip_open_from_source(archive_source, ZIP_CREATE | ZIP_TRUNCATE, &e.error);
  if (archive == nullptr) {
    zip_source_free(archive_source);
    throw InputError(str_cat(where, ": cannot start the archive (", describe(&e.error), ")"));
  }
  try {
    auto check = [&](bool ok, const std::string& what) {
      P3D_CHECK_INPUT(ok, where, ": ", what, " (", describe(zip_get_error(archive)), ")");
    };
    for (const Member& m : members_) {
      std::vector<zip_buffer_fragment_t> fragments;
      for (const ByteSpan& part : m.parts)
        if (part.size > 0) fragments.push_back({const_cast<uint8_t*>(part.data), part.size});
      zip_source_t* data =
          zip_source_buffer_fragment_create(fragments.data(), fragments.size(), /*freep=*/0, &e.error);
      if (data == nullptr) throw std::bad_alloc();
      const bool ascii = std::none_of(m.name.begin(), m.name.end(), [](char c) { return (c & 0x80) != 0; });
      const zip_int64_t index = zip_file_add(archive, m.name.c_str(), data, ascii ? ZIP_FL_ENC_GUESS : ZIP_FL_ENC_UTF_8);
      if (index < 0) zip_source_free(data);
      check(index >= 0, str_cat("cannot add member '", m.name, "'"));
      const auto i = static_cast<zip_uint64_t>(index);
      const bool deflate = m.method == ZipMethod::kDeflated;
      const auto level = static_cast<zip_uint32_t>(deflate ? (m.level < 0 ? kDefaultDeflateLevel : m.level) : 0);
      check(zip_set_file_compression(archive, i, deflate ? ZIP_CM_DEFLATE : ZIP_CM_STORE, level) == 0,
            str_cat("member '", m.name, "': cannot set its compression"));
      check(zip_file_set_dostime(archive, i, 0, kDosDate1980, 0) == 0,
            str_cat("member '", m.name, "': cannot set its time"));
      check(zip_file_set_external_attributes(archive, i, 0, ZIP_OPSYS_UNIX, kUnixFileAttr) == 0,
            str_cat("member '", m.name, "': cannot set its attributes"));
    }
    check(zip_close(archive) == 0, "cannot write the archive");
  } catch (...) {
    zip_discard(archive);
    throw;
  }
}

void ZipWriter::finish() {
  const std::string where = path_.empty() ? std::string("zip writer") : path_;
  P3D_CHECK_INPUT(!finished_, where, ": finish() called twice");
  finished_ = true;
  if (out_ != nullptr) {
    write_archive(*out_);
    out_->flush();
    P3D_CHECK_INPUT(out_->good(), "zip writer: flush failed");
  } else {
    write_file_atomic(path_, [&](std::ostream& out) { write_archive(out); });
  }
}

}  // namespace p3d::io
