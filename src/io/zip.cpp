// SPDX-License-Identifier: MIT
#include "io/zip.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <limits>
#include <new>

#include "core/atomic_file.h"
#include "core/error.h"
#include "io/npy.h"

namespace p3d::io {

namespace {

constexpr uint32_t kLocalHeaderSig = 0x04034b50;
constexpr uint32_t kCentralHeaderSig = 0x02014b50;
constexpr uint32_t kEocdSig = 0x06054b50;
constexpr uint32_t kEocd64Sig = 0x06064b50;
constexpr uint32_t kEocd64LocatorSig = 0x07064b50;
constexpr size_t kLocalHeaderSize = 30;
constexpr size_t kCentralHeaderSize = 46;
constexpr size_t kEocdSize = 22;
constexpr size_t kEocd64Size = 56;
constexpr size_t kEocd64LocatorSize = 20;
constexpr uint16_t kZip64ExtraId = 0x0001;
constexpr uint32_t kMax32 = 0xffffffffu;
constexpr uint16_t kMax16 = 0xffffu;
// Deflate cannot expand data by more than 1032:1 (a 258-byte match coded in 2 bits); a larger
// declared size is corrupt, and refusing it bounds the allocation a hostile header can cause.
constexpr uint64_t kMaxDeflateRatio = 1032;
constexpr size_t kInputChunk = size_t{1} << 20;     // compressed bytes per pread
constexpr size_t kOutputChunk = size_t{256} << 10;  // inflate output per call (CRC while hot)
constexpr uint16_t kDosDate1980 = (0 << 9) | (1 << 5) | 1;  // 1980-01-01
constexpr uint32_t kUnixFileAttr = 0100644u << 16;

uint16_t rd16(const uint8_t* p) { return static_cast<uint16_t>(p[0] | (p[1] << 8)); }
uint32_t rd32(const uint8_t* p) {
  return static_cast<uint32_t>(p[0]) | (static_cast<uint32_t>(p[1]) << 8) |
         (static_cast<uint32_t>(p[2]) << 16) | (static_cast<uint32_t>(p[3]) << 24);
}
uint64_t rd64(const uint8_t* p) {
  return static_cast<uint64_t>(rd32(p)) | (static_cast<uint64_t>(rd32(p + 4)) << 32);
}

void put16(std::vector<uint8_t>& out, uint16_t v) {
  out.push_back(static_cast<uint8_t>(v));
  out.push_back(static_cast<uint8_t>(v >> 8));
}
void put32(std::vector<uint8_t>& out, uint32_t v) {
  for (int i = 0; i < 4; ++i) out.push_back(static_cast<uint8_t>(v >> (8 * i)));
}
void put64(std::vector<uint8_t>& out, uint64_t v) {
  for (int i = 0; i < 8; ++i) out.push_back(static_cast<uint8_t>(v >> (8 * i)));
}

// a + b <= limit without overflow.
bool fits(uint64_t a, uint64_t b, uint64_t limit) { return a <= limit && b <= limit - a; }

std::string hex32(uint32_t v) {
  static const char* digits = "0123456789abcdef";
  std::string s = "0x";
  for (int i = 7; i >= 0; --i) s += digits[(v >> (4 * i)) & 0xf];
  return s;
}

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
  fd_ = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd_ < 0) {
    const int err = errno;
    P3D_CHECK_INPUT(err != ENOENT, path, ": file not found");
    throw InputError(str_cat(path, ": cannot open: ", std::strerror(err)));
  }
  try {
    struct stat st {};
    P3D_CHECK_INPUT(::fstat(fd_, &st) == 0, path, ": cannot stat: ", std::strerror(errno));
    P3D_CHECK_INPUT(!S_ISDIR(st.st_mode), path, ": is a directory, expected a zip archive");
    P3D_CHECK_INPUT(st.st_size >= 0, path, ": cannot determine size");
    size_ = static_cast<uint64_t>(st.st_size);
    parse_central_directory();
  } catch (...) {
    ::close(fd_);
    fd_ = -1;
    throw;
  }
}

ZipReader::ZipReader(const uint8_t* data, size_t size, std::string name)
    : name_(std::move(name)), mem_(data), size_(size) {
  P3D_CHECK_INPUT(data != nullptr || size == 0, name_, ": null buffer of ", size, " bytes");
  static const uint8_t kEmpty = 0;
  if (mem_ == nullptr) mem_ = &kEmpty;  // distinguish memory mode from file mode
  parse_central_directory();
}

ZipReader::ZipReader(ZipReader&& o) noexcept
    : name_(std::move(o.name_)), fd_(o.fd_), mem_(o.mem_), size_(o.size_),
      cd_offset_(o.cd_offset_), entries_(std::move(o.entries_)), index_(std::move(o.index_)) {
  o.fd_ = -1;
}

ZipReader& ZipReader::operator=(ZipReader&& o) noexcept {
  if (this != &o) {
    if (fd_ >= 0) ::close(fd_);
    name_ = std::move(o.name_);
    fd_ = o.fd_;
    mem_ = o.mem_;
    size_ = o.size_;
    cd_offset_ = o.cd_offset_;
    entries_ = std::move(o.entries_);
    index_ = std::move(o.index_);
    o.fd_ = -1;
  }
  return *this;
}

ZipReader::~ZipReader() {
  if (fd_ >= 0) ::close(fd_);
}

void ZipReader::read_at(uint64_t offset, uint8_t* dst, size_t n, const char* what) const {
  P3D_CHECK_INPUT(fits(offset, n, size_), name_, ": ", what, " (", n, " bytes at offset ", offset,
                  ") extends past the end of the archive (", size_, " bytes)");
  if (n == 0) return;
  if (mem_) {
    std::memcpy(dst, mem_ + offset, n);
    return;
  }
  size_t done = 0;
  while (done < n) {
    const ssize_t got = ::pread(fd_, dst + done, n - done, static_cast<off_t>(offset + done));
    if (got < 0 && errno == EINTR) continue;
    P3D_CHECK_INPUT(got >= 0, name_, ": read error: ", std::strerror(errno));
    P3D_CHECK_INPUT(got > 0, name_, ": unexpected end of file while reading ", what,
                    " (file changed while open?)");
    done += static_cast<size_t>(got);
  }
}

void ZipReader::parse_central_directory() {
  P3D_CHECK_INPUT(size_ >= kEocdSize, name_, ": not a zip archive (", size_,
                  " bytes, too small for an end-of-central-directory record)");
  // The EOCD record is at the end, followed only by the archive comment (<= 65535 bytes).
  const uint64_t tail_len = std::min<uint64_t>(size_, kEocdSize + kMax16);
  const uint64_t tail_start = size_ - tail_len;
  std::vector<uint8_t> tail(static_cast<size_t>(tail_len));
  read_at(tail_start, tail.data(), tail.size(), "end-of-central-directory search area");
  int64_t found = -1;     // EOCD whose comment ends exactly at the end of the file
  int64_t fallback = -1;  // else the last one whose comment fits
  for (int64_t i = static_cast<int64_t>(tail_len - kEocdSize); i >= 0; --i) {
    const uint8_t* p = tail.data() + i;
    if (rd32(p) != kEocdSig) continue;
    const uint64_t end = tail_start + static_cast<uint64_t>(i) + kEocdSize + rd16(p + 20);
    if (end == size_) {
      found = i;
      break;
    }
    if (end < size_ && fallback < 0) fallback = i;
  }
  if (found < 0) found = fallback;
  P3D_CHECK_INPUT(found >= 0, name_,
                  ": not a zip archive (no end-of-central-directory record found)");
  const uint8_t* eocd = tail.data() + found;
  const uint64_t eocd_pos = tail_start + static_cast<uint64_t>(found);
  uint64_t disk = rd16(eocd + 4);
  uint64_t cd_disk = rd16(eocd + 6);
  uint64_t n_entries = rd16(eocd + 10);
  uint64_t n_entries_disk = rd16(eocd + 8);
  uint64_t cd_size = rd32(eocd + 12);
  uint64_t cd_offset = rd32(eocd + 16);
  uint64_t cd_limit = eocd_pos;  // the central directory ends before this

  // ZIP64: a locator right before the EOCD points to the EOCD64 record.
  if (eocd_pos >= kEocd64LocatorSize) {
    uint8_t loc[kEocd64LocatorSize];
    read_at(eocd_pos - kEocd64LocatorSize, loc, sizeof(loc), "zip64 locator");
    if (rd32(loc) == kEocd64LocatorSig) {
      const uint64_t eocd64_pos = rd64(loc + 8);
      P3D_CHECK_INPUT(rd32(loc + 4) == 0 && rd32(loc + 16) <= 1, name_,
                      ": multi-disk zip archives are not supported");
      P3D_CHECK_INPUT(fits(eocd64_pos, kEocd64Size, eocd_pos - kEocd64LocatorSize), name_,
                      ": zip64 end-of-central-directory offset ", eocd64_pos, " is out of range");
      uint8_t r[kEocd64Size];
      read_at(eocd64_pos, r, sizeof(r), "zip64 end-of-central-directory record");
      P3D_CHECK_INPUT(rd32(r) == kEocd64Sig, name_,
                      ": bad zip64 end-of-central-directory signature at offset ", eocd64_pos);
      disk = rd32(r + 16);
      cd_disk = rd32(r + 20);
      n_entries_disk = rd64(r + 24);
      n_entries = rd64(r + 32);
      cd_size = rd64(r + 40);
      cd_offset = rd64(r + 48);
      cd_limit = eocd64_pos;
    }
  }
  P3D_CHECK_INPUT(disk == 0 && cd_disk == 0 && n_entries_disk == n_entries, name_,
                  ": multi-disk zip archives are not supported");
  P3D_CHECK_INPUT(fits(cd_offset, cd_size, cd_limit), name_, ": central directory (offset ",
                  cd_offset, ", size ", cd_size, ") lies outside the archive");
  P3D_CHECK_INPUT(n_entries <= cd_size / kCentralHeaderSize, name_, ": entry count ", n_entries,
                  " does not fit a central directory of ", cd_size, " bytes");
  cd_offset_ = cd_offset;

  std::vector<uint8_t> cd(static_cast<size_t>(cd_size));
  read_at(cd_offset, cd.data(), cd.size(), "central directory");
  entries_.reserve(static_cast<size_t>(n_entries));
  size_t p = 0;
  for (uint64_t k = 0; k < n_entries; ++k) {
    P3D_CHECK_INPUT(fits(p, kCentralHeaderSize, cd.size()), name_, ": central directory entry ",
                    k, " is truncated");
    const uint8_t* h = cd.data() + p;
    P3D_CHECK_INPUT(rd32(h) == kCentralHeaderSig, name_, ": bad central directory signature ",
                    "for entry ", k, " at offset ", cd_offset + p);
    ZipEntry e;
    e.flags = rd16(h + 8);
    e.method = rd16(h + 10);
    e.crc32 = rd32(h + 16);
    e.compressed_size = rd32(h + 20);
    e.uncompressed_size = rd32(h + 24);
    const size_t name_len = rd16(h + 28);
    const size_t extra_len = rd16(h + 30);
    const size_t comment_len = rd16(h + 32);
    uint64_t disk_start = rd16(h + 34);
    e.local_header_offset = rd32(h + 42);
    const size_t var_len = name_len + extra_len + comment_len;
    P3D_CHECK_INPUT(fits(p + kCentralHeaderSize, var_len, cd.size()), name_,
                    ": central directory entry ", k, " is truncated (name/extra/comment)");
    e.name.assign(reinterpret_cast<const char*>(h + kCentralHeaderSize), name_len);
    const uint8_t* extra = h + kCentralHeaderSize + name_len;
    size_t q = 0;
    while (q + 4 <= extra_len) {
      const uint16_t id = rd16(extra + q);
      const size_t len = rd16(extra + q + 2);
      P3D_CHECK_INPUT(q + 4 + len <= extra_len, name_, ": member '", e.name,
                      "': malformed extra field in central directory");
      if (id == kZip64ExtraId) {
        const uint8_t* z = extra + q + 4;
        size_t zp = 0;
        auto take = [&](uint64_t& field, size_t width) {
          P3D_CHECK_INPUT(zp + width <= len, name_, ": member '", e.name,
                          "': zip64 extra field too short (", len, " bytes)");
          field = width == 8 ? rd64(z + zp) : rd32(z + zp);
          zp += width;
        };
        if (e.uncompressed_size == kMax32) take(e.uncompressed_size, 8);
        if (e.compressed_size == kMax32) take(e.compressed_size, 8);
        if (e.local_header_offset == kMax32) take(e.local_header_offset, 8);
        if (disk_start == kMax16) take(disk_start, 4);
      }
      q += 4 + len;
    }
    P3D_CHECK_INPUT(disk_start == 0, name_, ": member '", e.name,
                    "': multi-disk zip archives are not supported");
    P3D_CHECK_INPUT(fits(e.local_header_offset, kLocalHeaderSize, cd_offset_), name_,
                    ": member '", e.name, "': local header offset ", e.local_header_offset,
                    " is out of range");
    P3D_CHECK_INPUT(index_.emplace(e.name, entries_.size()).second, name_,
                    ": duplicate member name '", e.name, "'");
    entries_.push_back(std::move(e));
    p += kCentralHeaderSize + var_len;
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
  const ZipEntry& e = entry(name);
  const std::string where = str_cat(name_, ": member '", e.name, "'");
  P3D_CHECK_INPUT((e.flags & 0x41) == 0, where, ": encrypted members are not supported");
  P3D_CHECK_INPUT(e.method == 0 || e.method == 8, where, ": unsupported compression method ",
                  e.method, " (only stored and deflated are supported)");
  uint8_t h[kLocalHeaderSize];
  read_at(e.local_header_offset, h, sizeof(h), "local file header");
  P3D_CHECK_INPUT(rd32(h) == kLocalHeaderSig, where, ": bad local header signature at offset ",
                  e.local_header_offset);
  const size_t name_len = rd16(h + 26);
  const size_t extra_len = rd16(h + 28);
  // Sizes and CRC come from the central directory: with the data-descriptor flag (bit 3) the
  // local header holds zeros, and numpy's force_zip64 writes them into a zip64 extra field.
  const uint64_t data_offset = e.local_header_offset + kLocalHeaderSize + name_len + extra_len;
  P3D_CHECK_INPUT(name_len == e.name.size(), where, ": local header name length ", name_len,
                  " differs from the central directory's ", e.name.size());
  std::string local_name(name_len, '\0');
  read_at(e.local_header_offset + kLocalHeaderSize, reinterpret_cast<uint8_t*>(&local_name[0]),
          name_len, "local header name");
  P3D_CHECK_INPUT(local_name == e.name, where, ": local header names it '", local_name, "'");
  P3D_CHECK_INPUT(fits(data_offset, e.compressed_size, cd_offset_), where, ": data (offset ",
                  data_offset, ", ", e.compressed_size,
                  " bytes) extends into the central directory or past the end of the archive");
  if (e.method == 0) {
    P3D_CHECK_INPUT(e.compressed_size == e.uncompressed_size, where, ": stored member has ",
                    "compressed size ", e.compressed_size, " != uncompressed size ",
                    e.uncompressed_size);
  } else {
    P3D_CHECK_INPUT(e.uncompressed_size <= e.compressed_size * kMaxDeflateRatio + 1024, where,
                    ": declared size ", e.uncompressed_size, " is impossible for ",
                    e.compressed_size, " bytes of deflate data");
  }
  return ZipMemberStream(this, e, data_offset);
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

struct ZipMemberStream::Inflater {
  z_stream strm{};
  std::vector<uint8_t> input;  // file mode: compressed bytes read so far, not yet inflated
  Inflater() {
    if (inflateInit2(&strm, -MAX_WBITS) != Z_OK) throw std::bad_alloc();
  }
  ~Inflater() { inflateEnd(&strm); }
  Inflater(const Inflater&) = delete;
  Inflater& operator=(const Inflater&) = delete;
};

ZipMemberStream::ZipMemberStream(const ZipReader* reader, ZipEntry entry, uint64_t data_offset)
    : reader_(reader), entry_(std::move(entry)), data_offset_(data_offset) {
  if (entry_.method == 8) inflater_ = std::make_unique<Inflater>();
}

ZipMemberStream::ZipMemberStream(ZipMemberStream&&) noexcept = default;
ZipMemberStream& ZipMemberStream::operator=(ZipMemberStream&&) noexcept = default;
ZipMemberStream::~ZipMemberStream() = default;

std::string ZipMemberStream::where() const {
  return str_cat(reader_->name_, ": member '", entry_.name, "'");
}

void ZipMemberStream::read(uint8_t* dst, size_t n) {
  P3D_CHECK_INPUT(n <= remaining(), where(), ": read of ", n, " bytes past the end of the ",
                  entry_.uncompressed_size, "-byte member");
  if (n == 0) return;
  if (entry_.method == 0) {
    read_stored(dst, n);
  } else {
    read_deflated(dst, n);
  }
}

void ZipMemberStream::read_stored(uint8_t* dst, size_t n) {
  reader_->read_at(data_offset_ + consumed_, dst, n, "member data");
  crc_ = crc32_update(crc_, dst, n);
  consumed_ += n;
  produced_ += n;
}

void ZipMemberStream::refill_input() {
  z_stream& s = inflater_->strm;
  const uint64_t left = entry_.compressed_size - consumed_;
  if (const uint8_t* mem = reader_->memory_at(data_offset_ + consumed_)) {
    const size_t chunk = static_cast<size_t>(std::min<uint64_t>(left, uint64_t{1} << 30));
    s.next_in = const_cast<Bytef*>(mem);
    s.avail_in = static_cast<uInt>(chunk);
    consumed_ += chunk;
    return;
  }
  const size_t chunk = static_cast<size_t>(std::min<uint64_t>(left, kInputChunk));
  inflater_->input.resize(chunk);
  reader_->read_at(data_offset_ + consumed_, inflater_->input.data(), chunk, "member data");
  s.next_in = inflater_->input.data();
  s.avail_in = static_cast<uInt>(chunk);
  consumed_ += chunk;
}

void ZipMemberStream::read_deflated(uint8_t* dst, size_t n) {
  z_stream& s = inflater_->strm;
  size_t done = 0;
  while (done < n) {
    P3D_CHECK_INPUT(!stream_end_, where(), ": deflate stream ends after ", produced_,
                    " bytes, central directory says ", entry_.uncompressed_size);
    if (s.avail_in == 0 && consumed_ < entry_.compressed_size) refill_input();
    const size_t chunk = std::min(n - done, kOutputChunk);
    s.next_out = dst + done;
    s.avail_out = static_cast<uInt>(chunk);
    const int ret = inflate(&s, Z_NO_FLUSH);
    const size_t got = chunk - s.avail_out;
    crc_ = crc32_update(crc_, dst + done, got);
    done += got;
    produced_ += got;
    if (ret == Z_STREAM_END) {
      stream_end_ = true;
    } else if (ret == Z_BUF_ERROR) {
      P3D_CHECK_INPUT(s.avail_in != 0 || consumed_ < entry_.compressed_size, where(),
                      ": truncated deflate stream (", produced_, " of ",
                      entry_.uncompressed_size, " bytes decoded)");
    } else if (ret == Z_MEM_ERROR) {
      throw std::bad_alloc();
    } else if (ret != Z_OK) {
      throw InputError(str_cat(where(), ": corrupt deflate stream (",
                               s.msg ? s.msg : "zlib error", ")"));
    }
  }
}

void ZipMemberStream::finish() {
  P3D_CHECK_INPUT(produced_ == entry_.uncompressed_size, where(), ": only ", produced_, " of ",
                  entry_.uncompressed_size, " bytes were consumed");
  if (entry_.method == 8) {
    z_stream& s = inflater_->strm;
    while (!stream_end_) {
      if (s.avail_in == 0 && consumed_ < entry_.compressed_size) refill_input();
      uint8_t extra_byte;
      s.next_out = &extra_byte;
      s.avail_out = 1;
      const int ret = inflate(&s, Z_NO_FLUSH);
      P3D_CHECK_INPUT(s.avail_out == 1, where(), ": deflate stream is longer than the declared ",
                      entry_.uncompressed_size, " bytes");
      if (ret == Z_STREAM_END) {
        stream_end_ = true;
      } else if (ret == Z_BUF_ERROR) {
        P3D_CHECK_INPUT(s.avail_in != 0 || consumed_ < entry_.compressed_size, where(),
                        ": truncated deflate stream (end-of-stream marker missing)");
      } else if (ret == Z_MEM_ERROR) {
        throw std::bad_alloc();
      } else if (ret != Z_OK) {
        throw InputError(str_cat(where(), ": corrupt deflate stream (",
                                 s.msg ? s.msg : "zlib error", ")"));
      }
    }
  }
  P3D_CHECK_INPUT(crc_ == entry_.crc32, where(), ": CRC-32 mismatch (central directory ",
                  hex32(entry_.crc32), ", data ", hex32(crc_), ")");
}

// ---------------------------------------------------------------------------------------------
// ZipWriter

ZipWriter::ZipWriter(const std::string& path, bool force_zip64)
    : path_(path), force_zip64_(force_zip64) {}

ZipWriter::ZipWriter(std::ostream& out, bool force_zip64) : out_(&out), force_zip64_(force_zip64) {}

ZipWriter::~ZipWriter() = default;

void ZipWriter::emit(const uint8_t* data, size_t n) {
  if (n == 0) return;
  if (out_) {
    out_->write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(n));
    P3D_CHECK_INPUT(out_->good(), "zip writer: write failed after ", offset_, " bytes");
  } else {
    buffer_.insert(buffer_.end(), data, data + n);
  }
  offset_ += n;
}

void ZipWriter::add(const std::string& name, const std::vector<uint8_t>& bytes, ZipMethod method,
                    int level) {
  add(name, {ByteSpan{bytes.data(), bytes.size()}}, method, level);
}

void ZipWriter::add(const std::string& name, const std::vector<ByteSpan>& parts, ZipMethod method,
                    int level) {
  const std::string where = path_.empty() ? std::string("zip writer") : path_;
  P3D_CHECK_INPUT(!finished_, where, ": add('", name, "') after finish()");
  P3D_CHECK_INPUT(!name.empty() && name.size() <= kMax16, where, ": invalid member name length ",
                  name.size());
  P3D_CHECK_INPUT(names_.emplace(name, entries_.size()).second, where,
                  ": duplicate member name '", name, "'");
  P3D_CHECK_INPUT(level >= -1 && level <= 9, where, ": deflate level ", level, " out of range");

  ZipEntry e;
  e.name = name;
  e.method = static_cast<uint16_t>(method);
  e.local_header_offset = offset_;
  for (const ByteSpan& part : parts) {
    e.uncompressed_size += part.size;
    e.crc32 = crc32_update(e.crc32, part.data, part.size);
  }
  // UTF-8 flag when the name is not plain ASCII (python's zipfile does the same).
  if (std::any_of(name.begin(), name.end(), [](char c) { return (c & 0x80) != 0; }))
    e.flags |= 0x800;

  std::vector<uint8_t> compressed;
  if (method == ZipMethod::kDeflated) {
    z_stream s{};
    if (deflateInit2(&s, level, Z_DEFLATED, -MAX_WBITS, 8, Z_DEFAULT_STRATEGY) != Z_OK)
      throw std::bad_alloc();
    struct End {
      z_stream* s;
      ~End() { deflateEnd(s); }
    } end{&s};
    compressed.resize(static_cast<size_t>(deflateBound(&s, e.uncompressed_size)) + 64);
    size_t out_pos = 0;
    auto run = [&](int flush) {
      int ret;
      do {
        if (out_pos == compressed.size()) compressed.resize(compressed.size() * 2 + 1024);
        const size_t room = std::min<size_t>(compressed.size() - out_pos, size_t{1} << 30);
        s.next_out = compressed.data() + out_pos;
        s.avail_out = static_cast<uInt>(room);
        ret = deflate(&s, flush);
        out_pos += room - s.avail_out;
        if (ret == Z_STREAM_ERROR) throw std::bad_alloc();
      } while (s.avail_out == 0 || (flush == Z_FINISH && ret != Z_STREAM_END));
    };
    for (const ByteSpan& part : parts) {
      size_t off = 0;
      while (off < part.size) {
        const size_t chunk = std::min<size_t>(part.size - off, size_t{1} << 30);
        s.next_in = const_cast<Bytef*>(part.data + off);
        s.avail_in = static_cast<uInt>(chunk);
        run(Z_NO_FLUSH);
        off += chunk;
      }
    }
    s.next_in = nullptr;
    s.avail_in = 0;
    run(Z_FINISH);
    compressed.resize(out_pos);
    e.compressed_size = out_pos;
  } else {
    P3D_CHECK_INPUT(method == ZipMethod::kStored, where, ": unsupported method ",
                    static_cast<int>(method));
    e.compressed_size = e.uncompressed_size;
  }

  const bool zip64 = force_zip64_ || e.uncompressed_size >= kMax32 || e.compressed_size >= kMax32;
  std::vector<uint8_t> h;
  put32(h, kLocalHeaderSig);
  put16(h, zip64 ? 45 : 20);
  put16(h, e.flags);
  put16(h, e.method);
  put16(h, 0);  // time 00:00:00
  put16(h, kDosDate1980);
  put32(h, e.crc32);
  put32(h, zip64 ? kMax32 : static_cast<uint32_t>(e.compressed_size));
  put32(h, zip64 ? kMax32 : static_cast<uint32_t>(e.uncompressed_size));
  put16(h, static_cast<uint16_t>(name.size()));
  put16(h, zip64 ? 20 : 0);
  h.insert(h.end(), name.begin(), name.end());
  if (zip64) {  // the local zip64 field must hold both sizes
    put16(h, kZip64ExtraId);
    put16(h, 16);
    put64(h, e.uncompressed_size);
    put64(h, e.compressed_size);
  }
  emit(h);
  if (method == ZipMethod::kDeflated) {
    emit(compressed);
  } else {
    for (const ByteSpan& part : parts) emit(part.data, part.size);
  }
  entries_.push_back(std::move(e));
}

void ZipWriter::finish() {
  const std::string where = path_.empty() ? std::string("zip writer") : path_;
  P3D_CHECK_INPUT(!finished_, where, ": finish() called twice");
  finished_ = true;
  const uint64_t cd_start = offset_;
  for (const ZipEntry& e : entries_) {
    const bool big_u = force_zip64_ || e.uncompressed_size >= kMax32;
    const bool big_c = force_zip64_ || e.compressed_size >= kMax32;
    const bool big_o = force_zip64_ || e.local_header_offset >= kMax32;
    const bool zip64 = big_u || big_c || big_o;
    std::vector<uint8_t> extra;
    if (zip64) {
      put16(extra, kZip64ExtraId);
      put16(extra, static_cast<uint16_t>(8 * (big_u + big_c + big_o)));
      if (big_u) put64(extra, e.uncompressed_size);
      if (big_c) put64(extra, e.compressed_size);
      if (big_o) put64(extra, e.local_header_offset);
    }
    const uint16_t needed = zip64 ? 45 : 20;
    std::vector<uint8_t> h;
    put32(h, kCentralHeaderSig);
    put16(h, static_cast<uint16_t>((3 << 8) | needed));  // made by: Unix
    put16(h, needed);
    put16(h, e.flags);
    put16(h, e.method);
    put16(h, 0);
    put16(h, kDosDate1980);
    put32(h, e.crc32);
    put32(h, big_c ? kMax32 : static_cast<uint32_t>(e.compressed_size));
    put32(h, big_u ? kMax32 : static_cast<uint32_t>(e.uncompressed_size));
    put16(h, static_cast<uint16_t>(e.name.size()));
    put16(h, static_cast<uint16_t>(extra.size()));
    put16(h, 0);  // comment length
    put16(h, 0);  // disk number start
    put16(h, 0);  // internal attributes
    put32(h, kUnixFileAttr);
    put32(h, big_o ? kMax32 : static_cast<uint32_t>(e.local_header_offset));
    h.insert(h.end(), e.name.begin(), e.name.end());
    h.insert(h.end(), extra.begin(), extra.end());
    emit(h);
  }
  const uint64_t cd_size = offset_ - cd_start;
  const uint64_t n = entries_.size();
  std::vector<uint8_t> tail;
  if (force_zip64_ || n >= kMax16 || cd_size >= kMax32 || cd_start >= kMax32) {
    const uint64_t eocd64_pos = offset_;
    put32(tail, kEocd64Sig);
    put64(tail, kEocd64Size - 12);  // size of the rest of the record
    put16(tail, (3 << 8) | 45);
    put16(tail, 45);
    put32(tail, 0);  // this disk
    put32(tail, 0);  // disk with the central directory
    put64(tail, n);
    put64(tail, n);
    put64(tail, cd_size);
    put64(tail, cd_start);
    put32(tail, kEocd64LocatorSig);
    put32(tail, 0);
    put64(tail, eocd64_pos);
    put32(tail, 1);  // total disks
  }
  put32(tail, kEocdSig);
  put16(tail, 0);
  put16(tail, 0);
  put16(tail, static_cast<uint16_t>(std::min<uint64_t>(n, kMax16)));
  put16(tail, static_cast<uint16_t>(std::min<uint64_t>(n, kMax16)));
  put32(tail, static_cast<uint32_t>(std::min<uint64_t>(cd_size, kMax32)));
  put32(tail, static_cast<uint32_t>(std::min<uint64_t>(cd_start, kMax32)));
  put16(tail, 0);  // comment length
  emit(tail);
  if (out_) {
    out_->flush();
    P3D_CHECK_INPUT(out_->good(), "zip writer: flush failed");
  } else {
    write_file_atomic(path_, buffer_);
    std::vector<uint8_t>().swap(buffer_);
  }
}

}  // namespace p3d::io
