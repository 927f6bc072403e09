// SPDX-License-Identifier: MIT
#include "io/exr.h"

// OpenEXR's headers have unused parameters; keep -Wextra builds quiet without hiding our own code.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#include <Iex.h>
#include <ImfChannelList.h>
#include <ImfFrameBuffer.h>
#include <ImfHeader.h>
#include <ImfIO.h>
#include <ImfInputFile.h>
#include <ImfOutputFile.h>
#include <ImfTileDescription.h>
#include <ImfVersion.h>
#include <half.h>
#pragma GCC diagnostic pop

#include <algorithm>
#include <cstring>
#include <exception>
#include <limits>
#include <mutex>
#include <vector>

#include "core/atomic_file.h"
#include "core/error.h"

namespace p3d::io {
namespace {

// OpenEXR allocates line buffers, tile buffers and chunk-offset tables from header fields
// before it reads any pixel data, so a corrupt header alone could request gigabytes. These
// caps are checked on the header before an Imf::InputFile is constructed.
constexpr int kMaxExrChannels = 256;
// Bytes of one decompression unit (all channels x lines per chunk, or one tile).
constexpr uint64_t kMaxExrChunkBytes = uint64_t{256} << 20;
// Decoding work (all channels x data window) allowed per input byte, and always-allowed work.
// Real depth maps compress a few to one; even a constant image with ZIP stays near 1000:1 in
// bytes, so larger ratios come from corrupt or hostile headers.
constexpr uint64_t kMaxExrDecodedBytesPerInputByte = 1024;
constexpr uint64_t kExrAlwaysAllowedDecodedBytes = uint64_t{16} << 20;
// Longest channel name OpenEXR can store (with the long-names flag).
constexpr size_t kMaxExrNameLength = 255;

const char* const kDepthChannelOrder[] = {"Z", "R", "Y", "depth", "Depth", "V"};

void set_openexr_limits() {
  static std::once_flag once;
  std::call_once(once, [] {
    Imf::Header::setMaxImageSize(kMaxImageDim, kMaxImageDim);
    Imf::Header::setMaxTileSize(kMaxImageDim, kMaxImageDim);
  });
}

/// Imf::IStream over a caller-owned memory block; reads past the end throw like a short file.
class MemoryIStream : public Imf::IStream {
 public:
  MemoryIStream(const uint8_t* data, size_t size, const std::string& name)
      : Imf::IStream(name.c_str()), data_(data), size_(size) {}

  bool read(char c[], int n) override {
    if (n < 0 || static_cast<uint64_t>(n) > size_ - std::min<uint64_t>(pos_, size_)) {
      throw Iex::InputExc("unexpected end of file");
    }
    if (n > 0) std::memcpy(c, data_ + pos_, static_cast<size_t>(n));
    pos_ += static_cast<uint64_t>(n);
    return pos_ < size_;
  }
  uint64_t tellg() override { return pos_; }
  void seekg(uint64_t pos) override { pos_ = pos; }

 private:
  const uint8_t* data_;
  uint64_t size_;
  uint64_t pos_ = 0;
};

/// Imf::OStream into a growing byte vector (OpenEXR seeks back to patch the offset table).
class MemoryOStream : public Imf::OStream {
 public:
  MemoryOStream() : Imf::OStream("<memory>") {}

  void write(const char c[], int n) override {
    if (n <= 0) return;
    const size_t end = static_cast<size_t>(pos_) + static_cast<size_t>(n);
    if (end > bytes_.size()) bytes_.resize(end);
    std::memcpy(bytes_.data() + pos_, c, static_cast<size_t>(n));
    pos_ = end;
  }
  uint64_t tellp() override { return pos_; }
  void seekp(uint64_t pos) override { pos_ = pos; }

  std::vector<uint8_t>& bytes() { return bytes_; }

 private:
  std::vector<uint8_t> bytes_;
  uint64_t pos_ = 0;
};

int lines_per_chunk(Imf::Compression c) {
  switch (c) {
    case Imf::NO_COMPRESSION:
    case Imf::RLE_COMPRESSION:
    case Imf::ZIPS_COMPRESSION:
      return 1;
    case Imf::ZIP_COMPRESSION:
      return 16;
    case Imf::PIZ_COMPRESSION:
    case Imf::PXR24_COMPRESSION:
    case Imf::B44_COMPRESSION:
    case Imf::B44A_COMPRESSION:
    case Imf::DWAA_COMPRESSION:
      return 32;
    default:
      return 256;  // DWAB and anything newer: assume the largest
  }
}

uint64_t pixel_type_size(Imf::PixelType t) { return t == Imf::HALF ? 2 : 4; }

std::string channel_names(const Imf::ChannelList& channels) {
  std::string out;
  for (auto it = channels.begin(); it != channels.end(); ++it) {
    if (!out.empty()) out += ", ";
    out += '\'';
    out += it.name();
    out += '\'';
  }
  return out.empty() ? std::string("none") : out;
}

/// The depth channel by the documented preference order, or "" when none fits.
std::string pick_depth_channel(const Imf::ChannelList& channels) {
  size_t count = 0;
  std::string only;
  for (auto it = channels.begin(); it != channels.end(); ++it) {
    ++count;
    only = it.name();
  }
  for (const char* want : kDepthChannelOrder) {
    if (channels.findChannel(want) != nullptr) return want;
    const std::string suffix = std::string(".") + want;
    for (auto it = channels.begin(); it != channels.end(); ++it) {  // sorted by name
      const std::string name = it.name();
      if (name.size() > suffix.size() && name.compare(name.size() - suffix.size(), suffix.size(), suffix) == 0) {
        return name;
      }
    }
  }
  return count == 1 ? only : std::string();
}

int32_t load_le32(const uint8_t* p) {
  const uint32_t u = uint32_t{p[0]} | uint32_t{p[1]} << 8 | uint32_t{p[2]} << 16 | uint32_t{p[3]} << 24;
  int32_t v = 0;
  std::memcpy(&v, &u, 4);
  return v;
}

/// Size in bytes of the fixed-size attribute types of OpenEXR 3.1, or -1 for other types.
int fixed_attribute_size(const std::string& type) {
  static const struct {
    const char* type;
    int size;
  } kSizes[] = {{"box2i", 16},
                {"box2f", 16},
                {"chromaticities", 32},
                {"compression", 1},
                {"deepImageState", 1},
                {"double", 8},
                {"envmap", 1},
                {"float", 4},
                {"int", 4},
                {"keycode", 28},
                {"lineOrder", 1},
                {"m33f", 36},
                {"m33d", 72},
                {"m44f", 64},
                {"m44d", 128},
                {"rational", 8},
                {"tiledesc", 9},
                {"timecode", 8},
                {"v2i", 8},
                {"v2f", 8},
                {"v2d", 16},
                {"v3i", 12},
                {"v3f", 12},
                {"v3d", 24}};
  for (const auto& e : kSizes) {
    if (type == e.type) return e.size;
  }
  return -1;
}

/// Walks the attribute list of a single-part header (name\0 type\0 int32 size, value) before
/// OpenEXR parses it. OpenEXR 3.1 allocates from declared sizes (an unknown type's size, a
/// preview's width x height, a string-vector entry's length) before reading the bytes, and
/// parses known types by their own layout regardless of the declared size; so every size is
/// checked against the bytes left and every known type's value must have exactly its layout.
/// Names longer than OpenEXR's limit (31 characters, 255 with the long-names flag) are rejected
/// too: OpenEXR would stop at the limit and read the rest of the name as the next field. After
/// this, OpenEXR's parse of the header agrees with ours and allocates at most the file's size.
void scan_header_attributes(const uint8_t* data, size_t size, int version, const std::string& name) {
  size_t pos = 8;
  const size_t max_length = (version & Imf::LONG_NAMES_FLAG) != 0 ? kMaxExrNameLength : 31;
  // Reads a NUL-terminated string of at most max_length characters in [pos, limit).
  auto read_string = [&](const std::string& what, size_t limit) {
    const size_t start = pos;
    while (pos < limit && data[pos] != 0) {
      ++pos;
      P3D_CHECK_INPUT(pos - start <= max_length, name, ": OpenEXR header: ", what, " at byte ", start, " longer than ",
                      max_length, " characters");
    }
    P3D_CHECK_INPUT(pos < limit, name, ": OpenEXR header truncated in ", what, " at byte ", start);
    ++pos;  // NUL
    return std::string(reinterpret_cast<const char*>(data + start), pos - start - 1);
  };
  for (int count = 0;; ++count) {
    P3D_CHECK_INPUT(count <= 10000, name, ": OpenEXR header has more than 10000 attributes");
    const std::string attr = read_string("attribute name", size);
    if (attr.empty()) return;
    const std::string type = read_string("attribute type", size);
    P3D_CHECK_INPUT(size - pos >= 4, name, ": OpenEXR header truncated at byte ", pos);
    const int32_t value_size = load_le32(data + pos);
    pos += 4;
    P3D_CHECK_INPUT(value_size >= 0 && static_cast<uint64_t>(value_size) <= size - pos, name,
                    ": OpenEXR header attribute '", attr, "' declares ", value_size, " bytes, but only ", size - pos,
                    " remain");
    const size_t end = pos + static_cast<size_t>(value_size);
    const int fixed = fixed_attribute_size(type);
    auto bad = [&](const char* why) {
      return InputError(
          str_cat(name, ": OpenEXR header attribute '", attr, "' of type ", type, " (", value_size, " bytes): ", why));
    };
    if (fixed >= 0) {
      if (value_size != fixed) throw bad("wrong size");
    } else if (type == "chlist") {
      for (;;) {
        if (read_string(str_cat("channel name in attribute '", attr, "'"), end).empty()) break;
        if (end - pos < 16) throw bad("truncated channel entry");
        pos += 16;  // pixel type, pLinear, reserved, xSampling, ySampling
      }
      if (pos != end) throw bad("channel list does not fill the attribute");
    } else if (type == "stringvector") {
      while (pos < end) {
        if (end - pos < 4) throw bad("truncated entry length");
        const int32_t n = load_le32(data + pos);
        pos += 4;
        if (n < 0 || static_cast<uint64_t>(n) > end - pos) throw bad("entry length out of range");
        pos += static_cast<size_t>(n);
      }
    } else if (type == "floatvector") {
      if (value_size % 4 != 0) throw bad("size not a multiple of 4");
    } else if (type == "preview") {
      if (value_size < 8) throw bad("truncated");
      const uint64_t w = static_cast<uint32_t>(load_le32(data + pos));
      const uint64_t h = static_cast<uint32_t>(load_le32(data + pos + 4));
      if (w > static_cast<uint64_t>(value_size) || h > static_cast<uint64_t>(value_size) ||
          w * h * 4 + 8 != static_cast<uint64_t>(value_size)) {
        throw bad("pixel count does not match the size");
      }
    } else if (type == "idmanifest") {
      if (value_size < 4) throw bad("truncated");
    }
    // "string" and unknown (opaque) types are read as exactly value_size bytes.
    pos = end;
  }
}

/// Validates the header of a single-part file against the allocation caps above.
void check_header(const Imf::Header& header, bool tiled, uint64_t file_size, const std::string& name) {
  header.sanityCheck(tiled);  // also enforces Header::setMaxImageSize / setMaxTileSize
  const Imath::Box2i& dw = header.dataWindow();
  const int64_t w = int64_t{dw.max.x} - dw.min.x + 1;
  const int64_t h = int64_t{dw.max.y} - dw.min.y + 1;
  P3D_CHECK_INPUT(w >= 1 && h >= 1 && w <= kMaxImageDim && h <= kMaxImageDim, name, ": OpenEXR data window ", w, "x", h,
                  " out of range (max ", kMaxImageDim, ")");
  const Imf::ChannelList& channels = header.channels();
  uint64_t bytes_per_pixel = 0;
  int count = 0;
  for (auto it = channels.begin(); it != channels.end(); ++it) {
    ++count;
    bytes_per_pixel += pixel_type_size(it.channel().type);
  }
  P3D_CHECK_INPUT(count <= kMaxExrChannels, name, ": OpenEXR file has ", count, " channels (max ", kMaxExrChannels,
                  ")");
  uint64_t chunk_pixels = static_cast<uint64_t>(w) * static_cast<uint64_t>(lines_per_chunk(header.compression()));
  uint64_t min_chunks = (static_cast<uint64_t>(h) + lines_per_chunk(header.compression()) - 1) /
                        static_cast<uint64_t>(lines_per_chunk(header.compression()));
  if (tiled) {
    const Imf::TileDescription& td = header.tileDescription();
    P3D_CHECK_INPUT(td.xSize >= 1 && td.ySize >= 1 && td.xSize <= static_cast<unsigned>(kMaxImageDim) &&
                        td.ySize <= static_cast<unsigned>(kMaxImageDim),
                    name, ": OpenEXR tile size ", td.xSize, "x", td.ySize, " out of range");
    chunk_pixels = uint64_t{td.xSize} * uint64_t{td.ySize};
    min_chunks =
        ((static_cast<uint64_t>(w) + td.xSize - 1) / td.xSize) * ((static_cast<uint64_t>(h) + td.ySize - 1) / td.ySize);
  }
  P3D_CHECK_INPUT(chunk_pixels * bytes_per_pixel <= kMaxExrChunkBytes, name, ": OpenEXR ",
                  tiled ? "tile" : "scanline block", " of ", chunk_pixels, " pixels x ", bytes_per_pixel,
                  " bytes is too large");
  // Every chunk has an 8-byte entry in the offset table.
  P3D_CHECK_INPUT(min_chunks <= file_size / 8, name, ": OpenEXR data window ", w, "x", h, " needs ", min_chunks,
                  " chunks, more than a file of ", file_size, " bytes can hold");
  const uint64_t decoded = static_cast<uint64_t>(w) * static_cast<uint64_t>(h) * bytes_per_pixel;
  P3D_CHECK_INPUT(decoded <= std::max(kExrAlwaysAllowedDecodedBytes, file_size * kMaxExrDecodedBytesPerInputByte), name,
                  ": OpenEXR data window ", w, "x", h, " with ", count, " channels is implausibly large for a file of ",
                  file_size, " bytes");
}

ImageF decode_exr_impl(const uint8_t* data, size_t size, const std::string& name, std::string* channel_used) {
  set_openexr_limits();
  P3D_CHECK_INPUT(size >= 8, name, ": not an OpenEXR file (", size, " bytes)");
  int magic = 0;
  int version = 0;
  {
    const uint32_t m = uint32_t{data[0]} | uint32_t{data[1]} << 8 | uint32_t{data[2]} << 16 | uint32_t{data[3]} << 24;
    const uint32_t v = uint32_t{data[4]} | uint32_t{data[5]} << 8 | uint32_t{data[6]} << 16 | uint32_t{data[7]} << 24;
    std::memcpy(&magic, &m, 4);
    std::memcpy(&version, &v, 4);
  }
  P3D_CHECK_INPUT(magic == Imf::MAGIC, name, ": not an OpenEXR file (bad magic number)");
  P3D_CHECK_INPUT(Imf::getVersion(version) == Imf::EXR_VERSION && Imf::supportsFlags(Imf::getFlags(version)), name,
                  ": unsupported OpenEXR version field 0x", std::hex, version);
  P3D_CHECK_INPUT(!Imf::isMultiPart(version), name, ": multi-part OpenEXR files are not supported");
  P3D_CHECK_INPUT(!Imf::isNonImage(version), name, ": deep OpenEXR files are not supported");

  std::string channel;
  Imath::Box2i dw;
  {
    scan_header_attributes(data, size, version, name);
    MemoryIStream stream(data, size, name);
    stream.seekg(8);
    Imf::Header header;
    int header_version = version;
    header.readFrom(stream, header_version);
    check_header(header, Imf::isTiled(version), size, name);
    dw = header.dataWindow();
    channel = pick_depth_channel(header.channels());
    P3D_CHECK_INPUT(!channel.empty(), name, ": OpenEXR file has no depth channel (looked for Z, R, Y, depth, ",
                    "Depth, V, or a single channel); channels found: ", channel_names(header.channels()));
    const Imf::Channel* ch = header.channels().findChannel(channel);
    P3D_CHECK_INPUT(ch->xSampling == 1 && ch->ySampling == 1, name, ": OpenEXR channel '", channel, "' is subsampled (",
                    ch->xSampling, "x", ch->ySampling, "), not supported");
  }
  const int w = dw.max.x - dw.min.x + 1;
  const int h = dw.max.y - dw.min.y + 1;

  MemoryIStream stream(data, size, name);
  Imf::InputFile file(stream);
  ImageF img(w, h, 1);
  Imf::FrameBuffer fb;
  fb.insert(channel,
            Imf::Slice::Make(Imf::FLOAT, img.data.data(), dw, sizeof(float), sizeof(float) * static_cast<size_t>(w)));
  file.setFrameBuffer(fb);
  file.readPixels(dw.min.y, dw.max.y);
  if (channel_used != nullptr) *channel_used = channel;
  return img;
}

}  // namespace

ImageF decode_exr_depth(const uint8_t* data, size_t size, const std::string& name, std::string* channel_used) {
  if (data == nullptr) size = 0;
  try {
    return decode_exr_impl(data, size, name, channel_used);
  } catch (const InputError&) {
    throw;
  } catch (const std::exception& e) {
    throw InputError(str_cat(name, ": corrupt OpenEXR file: ", e.what()));
  }
}

ImageF read_exr_depth(const std::string& path, std::string* channel_used) {
  const std::vector<uint8_t> bytes = read_file_bytes(path);
  return decode_exr_depth(bytes.data(), bytes.size(), path, channel_used);
}

namespace {

std::vector<uint8_t> encode_exr_impl(const ImageF& depth, const std::string& channel, bool half_channel,
                                     const std::string& name) {
  P3D_CHECK_INPUT(depth.width >= 1 && depth.height >= 1 && depth.width <= kMaxImageDim && depth.height <= kMaxImageDim,
                  name, ": cannot write OpenEXR: image size ", depth.width, "x", depth.height, " out of range (1..",
                  kMaxImageDim, ")");
  P3D_CHECK_INPUT(depth.channels == 1, name, ": cannot write OpenEXR depth: ", depth.channels,
                  " channels (expected 1)");
  const size_t expected = static_cast<size_t>(depth.width) * static_cast<size_t>(depth.height);
  P3D_CHECK_INPUT(depth.data.size() == expected, name, ": cannot write OpenEXR: data has ", depth.data.size(),
                  " samples, expected ", depth.width, "x", depth.height, " = ", expected);
  P3D_CHECK_INPUT(!channel.empty() && channel.size() <= kMaxExrNameLength && channel.find('\0') == std::string::npos,
                  name, ": invalid OpenEXR channel name '", channel, "' (1..", kMaxExrNameLength, " characters)");
  try {
    Imf::Header header(depth.width, depth.height);
    header.compression() = Imf::ZIP_COMPRESSION;
    header.lineOrder() = Imf::INCREASING_Y;
    header.channels().insert(channel, Imf::Channel(half_channel ? Imf::HALF : Imf::FLOAT));
    MemoryOStream stream;
    // OpenEXR does not convert FLOAT frame buffers into HALF file channels: convert here.
    std::vector<half> halves;
    if (half_channel) {
      halves.resize(depth.data.size());
      for (size_t i = 0; i < depth.data.size(); ++i) halves[i] = half(depth.data[i]);
    }
    {
      Imf::OutputFile file(stream, header);
      Imf::FrameBuffer fb;
      if (half_channel) {
        fb.insert(channel, Imf::Slice(Imf::HALF, reinterpret_cast<char*>(halves.data()), sizeof(half),
                                      sizeof(half) * static_cast<size_t>(depth.width)));
      } else {
        fb.insert(channel, Imf::Slice(Imf::FLOAT, reinterpret_cast<char*>(const_cast<float*>(depth.data.data())),
                                      sizeof(float), sizeof(float) * static_cast<size_t>(depth.width)));
      }
      file.setFrameBuffer(fb);
      file.writePixels(depth.height);
    }  // the destructor writes the line offset table
    return std::move(stream.bytes());
  } catch (const std::exception& e) {
    throw InputError(str_cat(name, ": OpenEXR encoding failed: ", e.what()));
  }
}

}  // namespace

std::vector<uint8_t> encode_exr_depth(const ImageF& depth, const std::string& channel, bool half) {
  return encode_exr_impl(depth, channel, half, "<memory>");
}

void write_exr_depth(const std::string& path, const ImageF& depth, const std::string& channel, bool half) {
  write_file_atomic(path, encode_exr_impl(depth, channel, half, path));
}

}  // namespace p3d::io
