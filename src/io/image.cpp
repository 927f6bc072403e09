// SPDX-License-Identifier: MIT
#include "io/image.h"

// libjpeg's headers need size_t and FILE declared first.
#include <jerror.h>
#include <libexif/exif-data.h>
#include <jpeglib.h>
#include <png.h>

#include <algorithm>
#include <csetjmp>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <iomanip>
#include <limits>
#include <sstream>
#include <stdexcept>

#include "core/atomic_file.h"
#include "core/error.h"

// Error handling of libpng and libjpeg: both report fatal errors by calling a handler that must
// not return, and we leave it by longjmp. No C++ exception ever crosses their C frames. Every
// function that calls setjmp below ("*_guarded") holds only trivially destructible locals and
// reports failure by returning false with the library's message copied into a C buffer; its C++
// caller frees the library state and throws InputError. Output buffers are allocated by the
// C++ caller between guarded phases, once the header has been validated.

namespace p3d::io {
namespace {

constexpr size_t kMsgLen = 256;
// A deflate stream expands at most ~1032:1, so a PNG's filtered image data needs at least
// raw_bytes / 1032 bytes of input; more declared data than that means a corrupt header.
constexpr uint64_t kMaxDeflateRatio = 1032;
// Largest chunk libpng may allocate for ancillary chunks (iCCP, zTXt, ...).
constexpr size_t kPngChunkMallocMax = size_t{64} << 20;
// JPEG: Huffman-coded data needs >= ~1 bit per 8x8 block and component, i.e. at most ~512
// pixels per input byte; allow 4x that for arithmetic coding, and any image up to 1 Mpixel.
constexpr uint64_t kMaxJpegPixelsPerByte = 2048;
constexpr uint64_t kJpegAlwaysAllowedPixels = uint64_t{1} << 20;
// Progressive JPEGs with thousands of scans are a known decode-time attack (libjpeg-turbo's
// TurboJPEG API limits scans to 500 by default; so do we).
constexpr int kMaxJpegScans = 500;
constexpr long kJpegMaxMemory = 1L << 30;

void copy_message(char* dst, const char* src) {
  std::snprintf(dst, kMsgLen, "%s", src != nullptr ? src : "unknown error");
}

std::string hex_prefix(const uint8_t* data, size_t size) {
  std::ostringstream os;
  const size_t n = std::min<size_t>(size, 8);
  for (size_t i = 0; i < n; ++i) {
    if (i) os << ' ';
    os << std::hex << std::setw(2) << std::setfill('0') << static_cast<int>(data[i]);
  }
  return n == 0 ? std::string("<empty>") : os.str();
}

bool is_png(const uint8_t* data, size_t size) {
  static const uint8_t kSig[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  return size >= 8 && std::memcmp(data, kSig, 8) == 0;
}

bool is_jpeg(const uint8_t* data, size_t size) {
  return size >= 3 && data[0] == 0xff && data[1] == 0xd8 && data[2] == 0xff;
}

bool host_is_little_endian() {
  const uint16_t one = 1;
  uint8_t first = 0;
  std::memcpy(&first, &one, 1);
  return first == 1;
}

// ------------------------------------------------------------------------------------------
// PNG decoding
// ------------------------------------------------------------------------------------------

struct PngReadState {
  const uint8_t* data;
  size_t size;
  size_t pos;
  char message[kMsgLen];
};

void png_error_handler(png_structp png, png_const_charp msg) {
  auto* st = static_cast<PngReadState*>(png_get_error_ptr(png));
  copy_message(st->message, msg);
  png_longjmp(png, 1);
}

void png_warning_handler(png_structp, png_const_charp) {}  // warnings are not errors: silent

void png_read_callback(png_structp png, png_bytep out, size_t n) {
  auto* st = static_cast<PngReadState*>(png_get_io_ptr(png));
  if (n > st->size - st->pos) png_error(png, "truncated file (unexpected end of data)");
  std::memcpy(out, st->data + st->pos, n);
  st->pos += n;
}

enum class PngTarget { kRgb8, kGray16 };

struct PngHeader {
  png_uint_32 width;
  png_uint_32 height;
  int bit_depth;        // as stored in the file
  int color_type;       // as stored in the file
  int file_channels;    // channels as stored in the file (palette = 1)
  int out_channels;     // after transforms
  int out_bit_depth;    // after transforms
  size_t out_rowbytes;  // after transforms
};

// Reads the header and sets up the transforms. For kGray16 a multi-channel file stops after
// png_read_info (returns true with file_channels > 1; the caller reports it).
bool png_read_header_guarded(png_structp png, png_infop info, PngTarget target, PngHeader* h) {
  if (setjmp(png_jmpbuf(png))) return false;
  png_set_user_limits(png, kMaxImageDim, kMaxImageDim);
  png_set_chunk_malloc_max(png, kPngChunkMallocMax);
  png_read_info(png, info);
  h->width = png_get_image_width(png, info);
  h->height = png_get_image_height(png, info);
  h->bit_depth = png_get_bit_depth(png, info);
  h->color_type = png_get_color_type(png, info);
  h->file_channels = png_get_channels(png, info);
  h->out_channels = 0;
  h->out_bit_depth = 0;
  h->out_rowbytes = 0;
  if (target == PngTarget::kRgb8) {
    if (h->color_type == PNG_COLOR_TYPE_PALETTE) png_set_palette_to_rgb(png);
    if (h->color_type == PNG_COLOR_TYPE_GRAY && h->bit_depth < 8) png_set_expand_gray_1_2_4_to_8(png);
    if (h->bit_depth == 16) png_set_scale_16(png);
    if ((h->color_type & PNG_COLOR_MASK_COLOR) == 0) png_set_gray_to_rgb(png);
    // Palette expansion turns tRNS into alpha; stripping removes that and any alpha channel.
    png_set_strip_alpha(png);
  } else {
    if (h->file_channels != 1) return true;
    if (h->bit_depth < 8) png_set_packing(png);  // one byte per sample, values unchanged
  }
  png_set_interlace_handling(png);
  png_read_update_info(png, info);
  h->out_channels = png_get_channels(png, info);
  h->out_bit_depth = png_get_bit_depth(png, info);
  h->out_rowbytes = png_get_rowbytes(png, info);
  return true;
}

bool png_read_rows_guarded(png_structp png, png_bytepp rows) {
  if (setjmp(png_jmpbuf(png))) return false;
  png_read_image(png, rows);
  return true;
}

// Owns the libpng read structs.
class PngReader {
 public:
  PngReader(const uint8_t* data, size_t size, const std::string& name) : name_(name) {
    st_.data = data;
    st_.size = size;
    st_.pos = 0;
    st_.message[0] = '\0';
    png_ = png_create_read_struct(PNG_LIBPNG_VER_STRING, &st_, png_error_handler, png_warning_handler);
    P3D_CHECK_INPUT(png_ != nullptr, name_, ": cannot create PNG decoder");
    info_ = png_create_info_struct(png_);
    if (info_ == nullptr) {
      png_destroy_read_struct(&png_, nullptr, nullptr);
      throw InputError(str_cat(name_, ": cannot create PNG decoder"));
    }
    png_set_read_fn(png_, &st_, png_read_callback);
  }
  ~PngReader() { png_destroy_read_struct(&png_, &info_, nullptr); }
  PngReader(const PngReader&) = delete;
  PngReader& operator=(const PngReader&) = delete;

  PngHeader read_header(PngTarget target) {
    PngHeader h{};
    if (!png_read_header_guarded(png_, info_, target, &h)) fail();
    if (target == PngTarget::kGray16 && h.file_channels != 1) {
      throw InputError(str_cat(name_, ": PNG has ", h.file_channels, " channels (", color_type_name(h.color_type),
                               "), expected a single-channel gray or palette PNG"));
    }
    // png_set_user_limits already rejects larger sizes; re-check so the arithmetic below is safe.
    P3D_CHECK_INPUT(h.width >= 1 && h.height >= 1 && h.width <= static_cast<png_uint_32>(kMaxImageDim) &&
                        h.height <= static_cast<png_uint_32>(kMaxImageDim),
                    name_, ": PNG size ", h.width, "x", h.height, " out of range (max ", kMaxImageDim, ")");
    const uint64_t bits_per_row =
        uint64_t{h.width} * static_cast<uint64_t>(h.file_channels) * static_cast<uint64_t>(h.bit_depth);
    const uint64_t raw_bytes = uint64_t{h.height} * ((bits_per_row + 7) / 8 + 1);
    const uint64_t min_input = raw_bytes / kMaxDeflateRatio;
    P3D_CHECK_INPUT(min_input <= st_.size, name_, ": PNG header declares ", h.width, "x", h.height,
                    " pixels, which needs at least ", min_input, " compressed bytes, but the file has only ", st_.size);
    return h;
  }

  void read_rows(uint8_t* buffer, const PngHeader& h) {
    std::vector<png_bytep> rows(h.height);
    for (png_uint_32 y = 0; y < h.height; ++y) rows[y] = buffer + static_cast<size_t>(y) * h.out_rowbytes;
    if (!png_read_rows_guarded(png_, rows.data())) fail();
  }

  [[noreturn]] void fail() const { throw InputError(str_cat(name_, ": corrupt PNG: ", st_.message)); }

  static const char* color_type_name(int color_type) {
    switch (color_type) {
      case PNG_COLOR_TYPE_GRAY:
        return "gray";
      case PNG_COLOR_TYPE_GRAY_ALPHA:
        return "gray+alpha";
      case PNG_COLOR_TYPE_RGB:
        return "RGB";
      case PNG_COLOR_TYPE_RGB_ALPHA:
        return "RGBA";
      case PNG_COLOR_TYPE_PALETTE:
        return "palette";
      default:
        return "unknown colour type";
    }
  }

 private:
  std::string name_;
  PngReadState st_;
  png_structp png_ = nullptr;
  png_infop info_ = nullptr;
};

Image8 decode_png_rgb8(const uint8_t* data, size_t size, const std::string& name) {
  PngReader reader(data, size, name);
  const PngHeader h = reader.read_header(PngTarget::kRgb8);
  P3D_CHECK_INPUT(h.out_channels == 3 && h.out_bit_depth == 8 && h.out_rowbytes == static_cast<size_t>(h.width) * 3,
                  name, ": unsupported PNG layout (colour type ", h.color_type, ", bit depth ", h.bit_depth, ")");
  Image8 img(static_cast<int>(h.width), static_cast<int>(h.height), 3);
  reader.read_rows(img.data.data(), h);
  return img;
}

Image16 decode_png_gray16(const uint8_t* data, size_t size, const std::string& name) {
  PngReader reader(data, size, name);
  const PngHeader h = reader.read_header(PngTarget::kGray16);
  const size_t w = h.width;
  P3D_CHECK_INPUT(h.out_channels == 1 && ((h.out_bit_depth == 8 && h.out_rowbytes == w) ||
                                          (h.out_bit_depth == 16 && h.out_rowbytes == 2 * w)),
                  name, ": unsupported PNG layout (colour type ", h.color_type, ", bit depth ", h.bit_depth, ")");
  std::vector<uint8_t> raw(h.out_rowbytes * h.height);
  reader.read_rows(raw.data(), h);
  Image16 img(static_cast<int>(h.width), static_cast<int>(h.height), 1);
  const size_t n = img.data.size();
  if (h.out_bit_depth == 8) {
    for (size_t i = 0; i < n; ++i) img.data[i] = raw[i];
  } else {
    for (size_t i = 0; i < n; ++i) img.data[i] = static_cast<uint16_t>((raw[2 * i] << 8) | raw[2 * i + 1]);
  }
  return img;
}

// ------------------------------------------------------------------------------------------
// JPEG decoding
// ------------------------------------------------------------------------------------------

struct JpegErrorState {
  jpeg_error_mgr pub;  // first member: libjpeg passes &pub as cinfo->err
  jmp_buf jump;
  char message[kMsgLen];
};

void jpeg_error_exit_handler(j_common_ptr cinfo) {
  auto* st = reinterpret_cast<JpegErrorState*>(cinfo->err);
  char buffer[JMSG_LENGTH_MAX];
  (*cinfo->err->format_message)(cinfo, buffer);
  copy_message(st->message, buffer);
  std::longjmp(st->jump, 1);
}

// Warnings (level -1) are silent, except that missing entropy-coded data is an error: libjpeg
// would otherwise fill the rest of the image with gray and succeed.
void jpeg_emit_message_handler(j_common_ptr cinfo, int msg_level) {
  if (msg_level >= 0) return;  // trace messages
  const int code = cinfo->err->msg_code;
  if (code == JWRN_JPEG_EOF || code == JWRN_HIT_MARKER) {
    auto* st = reinterpret_cast<JpegErrorState*>(cinfo->err);
    copy_message(st->message, code == JWRN_JPEG_EOF ? "truncated file (unexpected end of data)"
                                                    : "entropy-coded data ends early (premature marker)");
    std::longjmp(st->jump, 1);
  }
  cinfo->err->num_warnings++;
}

void jpeg_output_message_handler(j_common_ptr) {}

void jpeg_progress_handler(j_common_ptr cinfo) {
  if (!cinfo->is_decompressor) return;
  auto* d = reinterpret_cast<j_decompress_ptr>(cinfo);
  if (d->input_scan_number > kMaxJpegScans) {
    auto* st = reinterpret_cast<JpegErrorState*>(cinfo->err);
    std::snprintf(st->message, kMsgLen, "more than %d progressive scans", kMaxJpegScans);
    std::longjmp(st->jump, 1);
  }
}

struct JpegDecodeState {
  jpeg_decompress_struct cinfo;
  JpegErrorState err;
  jpeg_progress_mgr progress;
  bool created;
};

bool jpeg_read_header_guarded(JpegDecodeState* s, const uint8_t* data, size_t size) {
  s->cinfo.err = jpeg_std_error(&s->err.pub);
  s->err.pub.error_exit = jpeg_error_exit_handler;
  s->err.pub.emit_message = jpeg_emit_message_handler;
  s->err.pub.output_message = jpeg_output_message_handler;
  s->err.message[0] = '\0';
  if (setjmp(s->err.jump)) return false;
  jpeg_create_decompress(&s->cinfo);
  s->created = true;
  s->cinfo.mem->max_memory_to_use = kJpegMaxMemory;
  s->progress.progress_monitor = jpeg_progress_handler;
  s->cinfo.progress = &s->progress;
  jpeg_mem_src(&s->cinfo, data, static_cast<unsigned long>(size));
  jpeg_read_header(&s->cinfo, TRUE);
  const J_COLOR_SPACE cs = s->cinfo.jpeg_color_space;
  s->cinfo.out_color_space = (cs == JCS_CMYK || cs == JCS_YCCK) ? JCS_CMYK : JCS_RGB;
  return true;
}

bool jpeg_start_guarded(JpegDecodeState* s) {
  if (setjmp(s->err.jump)) return false;
  jpeg_start_decompress(&s->cinfo);
  return true;
}

bool jpeg_read_rows_guarded(JpegDecodeState* s, uint8_t* out, size_t rowbytes) {
  if (setjmp(s->err.jump)) return false;
  while (s->cinfo.output_scanline < s->cinfo.output_height) {
    JSAMPROW row = out + static_cast<size_t>(s->cinfo.output_scanline) * rowbytes;
    if (jpeg_read_scanlines(&s->cinfo, &row, 1) != 1) {
      copy_message(s->err.message, "decoder made no progress");
      return false;
    }
  }
  return true;
}

class JpegReader {
 public:
  JpegReader(const uint8_t* data, size_t size, const std::string& name) : name_(name), data_(data), size_(size) {
    std::memset(&s_, 0, sizeof(s_));
  }
  ~JpegReader() {
    if (s_.created) jpeg_destroy_decompress(&s_.cinfo);
  }
  JpegReader(const JpegReader&) = delete;
  JpegReader& operator=(const JpegReader&) = delete;

  Image8 decode() {
    if (!jpeg_read_header_guarded(&s_, data_, size_)) fail();
    const uint64_t w = s_.cinfo.image_width;
    const uint64_t h = s_.cinfo.image_height;
    P3D_CHECK_INPUT(
        w >= 1 && h >= 1 && w <= static_cast<uint64_t>(kMaxImageDim) && h <= static_cast<uint64_t>(kMaxImageDim), name_,
        ": JPEG size ", w, "x", h, " out of range (max ", kMaxImageDim, ")");
    const uint64_t max_pixels = std::max(kJpegAlwaysAllowedPixels, uint64_t{size_} * kMaxJpegPixelsPerByte);
    P3D_CHECK_INPUT(w * h <= max_pixels, name_, ": JPEG header declares ", w, "x", h,
                    " pixels, implausibly many for a file of ", size_, " bytes");
    if (!jpeg_start_guarded(&s_)) fail();
    const int comps = s_.cinfo.output_components;
    P3D_CHECK_INPUT(s_.cinfo.output_width == w && s_.cinfo.output_height == h && (comps == 3 || comps == 4), name_,
                    ": unsupported JPEG layout (", comps, " output components)");
    Image8 img(static_cast<int>(w), static_cast<int>(h), 3);
    if (comps == 3) {
      if (!jpeg_read_rows_guarded(&s_, img.data.data(), static_cast<size_t>(w) * 3)) fail();
      return img;
    }
    std::vector<uint8_t> cmyk(static_cast<size_t>(w * h) * 4);
    if (!jpeg_read_rows_guarded(&s_, cmyk.data(), static_cast<size_t>(w) * 4)) fail();
    // Adobe (APP14) CMYK JPEGs store inverted values (0 = full ink), others store ink amounts.
    const bool inverted = s_.cinfo.saw_Adobe_marker != 0;
    const size_t n = static_cast<size_t>(w * h);
    for (size_t i = 0; i < n; ++i) {
      int c = cmyk[4 * i], m = cmyk[4 * i + 1], ye = cmyk[4 * i + 2], k = cmyk[4 * i + 3];
      if (!inverted) {
        c = 255 - c;
        m = 255 - m;
        ye = 255 - ye;
        k = 255 - k;
      }
      img.data[3 * i] = static_cast<uint8_t>((c * k + 127) / 255);
      img.data[3 * i + 1] = static_cast<uint8_t>((m * k + 127) / 255);
      img.data[3 * i + 2] = static_cast<uint8_t>((ye * k + 127) / 255);
    }
    return img;
  }

 private:
  [[noreturn]] void fail() const { throw InputError(str_cat(name_, ": corrupt JPEG: ", s_.err.message)); }

  std::string name_;
  const uint8_t* data_;
  size_t size_;
  JpegDecodeState s_;
};

// ------------------------------------------------------------------------------------------
// PNG encoding
// ------------------------------------------------------------------------------------------

struct PngWriteState {
  std::vector<uint8_t>* out;
  char message[kMsgLen];
};

void png_write_error_handler(png_structp png, png_const_charp msg) {
  auto* st = static_cast<PngWriteState*>(png_get_error_ptr(png));
  copy_message(st->message, msg);
  png_longjmp(png, 1);
}

void png_write_callback(png_structp png, png_bytep data, size_t n) {
  auto* st = static_cast<PngWriteState*>(png_get_io_ptr(png));
  bool failed = false;
  try {
    st->out->insert(st->out->end(), data, data + n);
  } catch (...) {
    failed = true;
  }
  if (failed) png_error(png, "out of memory");
}

void png_flush_callback(png_structp) {}

bool png_encode_guarded(png_structp png, png_infop info, int w, int h, int bit_depth, int color_type, png_bytepp rows) {
  if (setjmp(png_jmpbuf(png))) return false;
  png_set_IHDR(png, info, static_cast<png_uint_32>(w), static_cast<png_uint_32>(h), bit_depth, color_type,
               PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
  png_set_compression_level(png, 6);
  png_write_info(png, info);
  if (bit_depth == 16 && host_is_little_endian()) png_set_swap(png);  // PNG stores big-endian
  png_write_image(png, rows);
  png_write_end(png, nullptr);
  return true;
}

template <class T>
void check_encodable(const ImageT<T>& img, const char* what, int max_channels, const std::string& name) {
  P3D_CHECK_INPUT(img.width >= 1 && img.height >= 1 && img.width <= kMaxImageDim && img.height <= kMaxImageDim, name,
                  ": cannot write ", what, ": image size ", img.width, "x", img.height, " out of range (1..",
                  kMaxImageDim, ")");
  P3D_CHECK_INPUT(img.channels >= 1 && img.channels <= max_channels, name, ": cannot write ", what, ": ", img.channels,
                  " channels (expected 1..", max_channels, ")");
  const size_t expected =
      static_cast<size_t>(img.width) * static_cast<size_t>(img.height) * static_cast<size_t>(img.channels);
  P3D_CHECK_INPUT(img.data.size() == expected, name, ": cannot write ", what, ": data has ", img.data.size(),
                  " samples, expected ", img.width, "x", img.height, "x", img.channels, " = ", expected);
}

int png_color_type_for(int channels) {
  switch (channels) {
    case 1:
      return PNG_COLOR_TYPE_GRAY;
    case 2:
      return PNG_COLOR_TYPE_GRAY_ALPHA;
    case 3:
      return PNG_COLOR_TYPE_RGB;
    default:
      return PNG_COLOR_TYPE_RGB_ALPHA;
  }
}

template <class T>
std::vector<uint8_t> encode_png_impl(const ImageT<T>& img, const std::string& name) {
  check_encodable(img, "PNG", 4, name);
  std::vector<uint8_t> out;
  PngWriteState st;
  st.out = &out;
  st.message[0] = '\0';
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, &st, png_write_error_handler, png_warning_handler);
  P3D_CHECK_INPUT(png != nullptr, name, ": cannot create PNG encoder");
  png_infop info = png_create_info_struct(png);
  if (info == nullptr) {
    png_destroy_write_struct(&png, nullptr);
    throw InputError(str_cat(name, ": cannot create PNG encoder"));
  }
  png_set_write_fn(png, &st, png_write_callback, png_flush_callback);
  const size_t row_bytes = static_cast<size_t>(img.width) * static_cast<size_t>(img.channels) * sizeof(T);
  std::vector<png_bytep> rows(static_cast<size_t>(img.height));
  auto* base = reinterpret_cast<png_bytep>(const_cast<T*>(img.data.data()));
  for (int y = 0; y < img.height; ++y) rows[static_cast<size_t>(y)] = base + static_cast<size_t>(y) * row_bytes;
  const bool ok = png_encode_guarded(png, info, img.width, img.height, static_cast<int>(8 * sizeof(T)),
                                     png_color_type_for(img.channels), rows.data());
  png_destroy_write_struct(&png, &info);
  P3D_CHECK_INPUT(ok, name, ": PNG encoding failed: ", st.message);
  return out;
}

// ------------------------------------------------------------------------------------------
// JPEG encoding
// ------------------------------------------------------------------------------------------

struct JpegEncodeState {
  jpeg_compress_struct cinfo;
  JpegErrorState err;
  unsigned char* buffer;  // allocated by jpeg_mem_dest, freed by the caller
  unsigned long buffer_size;
  bool created;
};

bool jpeg_encode_guarded(JpegEncodeState* s, const Image8& img, int quality) {
  s->cinfo.err = jpeg_std_error(&s->err.pub);
  s->err.pub.error_exit = jpeg_error_exit_handler;
  s->err.pub.output_message = jpeg_output_message_handler;
  s->err.message[0] = '\0';
  if (setjmp(s->err.jump)) return false;
  jpeg_create_compress(&s->cinfo);
  s->created = true;
  jpeg_mem_dest(&s->cinfo, &s->buffer, &s->buffer_size);
  s->cinfo.image_width = static_cast<JDIMENSION>(img.width);
  s->cinfo.image_height = static_cast<JDIMENSION>(img.height);
  s->cinfo.input_components = img.channels;
  s->cinfo.in_color_space = img.channels == 1 ? JCS_GRAYSCALE : JCS_RGB;
  jpeg_set_defaults(&s->cinfo);
  jpeg_set_quality(&s->cinfo, quality, TRUE);
  if (img.channels == 3 && quality >= 90) {  // keep full chroma resolution at high quality
    s->cinfo.comp_info[0].h_samp_factor = 1;
    s->cinfo.comp_info[0].v_samp_factor = 1;
  }
  jpeg_start_compress(&s->cinfo, TRUE);
  const size_t row_bytes = static_cast<size_t>(img.width) * static_cast<size_t>(img.channels);
  auto* base = const_cast<uint8_t*>(img.data.data());
  while (s->cinfo.next_scanline < s->cinfo.image_height) {
    JSAMPROW row = base + static_cast<size_t>(s->cinfo.next_scanline) * row_bytes;
    jpeg_write_scanlines(&s->cinfo, &row, 1);
  }
  jpeg_finish_compress(&s->cinfo);
  return true;
}

std::vector<uint8_t> encode_jpeg_impl(const Image8& img, int quality, const std::string& name) {
  check_encodable(img, "JPEG", 3, name);
  P3D_CHECK_INPUT(img.channels != 2, name, ": cannot write JPEG: 2 channels (expected 1 or 3)");
  P3D_CHECK_INPUT(quality >= 1 && quality <= 100, name, ": JPEG quality ", quality, " out of range 1..100");
  JpegEncodeState s;
  std::memset(&s, 0, sizeof(s));
  const bool ok = jpeg_encode_guarded(&s, img, quality);
  std::vector<uint8_t> out;
  if (ok && s.buffer != nullptr) out.assign(s.buffer, s.buffer + s.buffer_size);
  if (s.created) jpeg_destroy_compress(&s.cinfo);
  std::free(s.buffer);
  P3D_CHECK_INPUT(ok, name, ": JPEG encoding failed: ", s.err.message);
  return out;
}

}  // namespace

// ------------------------------------------------------------------------------------------
// Public API
// ------------------------------------------------------------------------------------------

Image8 decode_image_rgb8(const uint8_t* data, size_t size, const std::string& name) {
  if (data == nullptr) size = 0;
  if (is_png(data, size)) return decode_png_rgb8(data, size, name);
  if (is_jpeg(data, size)) return JpegReader(data, size, name).decode();
  throw InputError(str_cat(name, ": not a PNG or JPEG file (", size, " bytes, starting ", hex_prefix(data, size), ")"));
}

Image8 read_image_rgb8(const std::string& path) {
  const std::vector<uint8_t> bytes = read_file_bytes(path);
  return decode_image_rgb8(bytes.data(), bytes.size(), path);
}

PhotoExif read_exif(const uint8_t* data, size_t size) {
  PhotoExif out;
  if (data == nullptr || !is_jpeg(data, size) || size > std::numeric_limits<unsigned int>::max()) return out;
  ExifData* exif = exif_data_new();
  if (exif == nullptr) return out;
  // Read only: libexif's "follow the specification" would add default entries and change values.
  exif_data_unset_option(exif, EXIF_DATA_OPTION_FOLLOW_SPECIFICATION);
  exif_data_load_data(exif, data, static_cast<unsigned int>(size));  // finds the APP1 segment itself
  const ExifByteOrder order = exif_data_get_byte_order(exif);
  auto short_of = [&](const ExifEntry* e) -> std::optional<int> {
    if (e == nullptr || e->format != EXIF_FORMAT_SHORT || e->components < 1 || e->size < 2) return std::nullopt;
    return exif_get_short(e->data, order);
  };
  if (const auto v = short_of(exif_content_get_entry(exif->ifd[EXIF_IFD_0], EXIF_TAG_ORIENTATION)); v && *v >= 1 && *v <= 8)
    out.orientation = *v;
  // In the Exif sub-IFD (libexif drops the tag where the standard does not put it, as in IFD0).
  const ExifEntry* focal = exif_content_get_entry(exif->ifd[EXIF_IFD_EXIF], EXIF_TAG_FOCAL_LENGTH_IN_35MM_FILM);
  if (const auto v = short_of(focal); v && *v > 0) out.focal_length_35mm = *v;
  exif_data_unref(exif);
  return out;
}

int exif_orientation(const uint8_t* data, size_t size) { return read_exif(data, size).orientation; }

Image8 apply_exif_orientation(const Image8& img, int orientation) {
  if (orientation < 1 || orientation > 8) throw std::invalid_argument(str_cat("EXIF orientation ", orientation, " is not 1..8"));
  if (orientation == 1) return img;
  const int w = img.width, h = img.height, c = img.channels;
  const bool swap = orientation >= 5;
  Image8 out(swap ? h : w, swap ? w : h, c);
  for (int y = 0; y < out.height; ++y) {
    for (int x = 0; x < out.width; ++x) {
      int sx = x, sy = y;  // the stored pixel shown at (x, y)
      switch (orientation) {
        case 2: sx = w - 1 - x; break;
        case 3: sx = w - 1 - x; sy = h - 1 - y; break;
        case 4: sy = h - 1 - y; break;
        case 5: sx = y; sy = x; break;
        case 6: sx = y; sy = h - 1 - x; break;
        case 7: sx = w - 1 - y; sy = h - 1 - x; break;
        case 8: sx = w - 1 - y; sy = x; break;
        default: break;
      }
      std::memcpy(&out.data[out.index(y, x)], &img.data[img.index(sy, sx)], static_cast<size_t>(c));
    }
  }
  return out;
}

Image8 read_photo_rgb8(const std::string& path, PhotoExif* exif) {
  const std::vector<uint8_t> bytes = read_file_bytes(path);
  const PhotoExif e = read_exif(bytes.data(), bytes.size());
  if (exif != nullptr) *exif = e;
  return apply_exif_orientation(decode_image_rgb8(bytes.data(), bytes.size(), path), e.orientation);
}

Image8 read_photo_rgb8(const std::string& path, int* orientation) {
  PhotoExif exif;
  Image8 img = read_photo_rgb8(path, &exif);
  if (orientation != nullptr) *orientation = exif.orientation;
  return img;
}

Image16 decode_png_u16(const uint8_t* data, size_t size, const std::string& name) {
  if (data == nullptr) size = 0;
  if (is_png(data, size)) return decode_png_gray16(data, size, name);
  if (is_jpeg(data, size)) throw InputError(str_cat(name, ": is a JPEG file, expected a single-channel PNG"));
  throw InputError(str_cat(name, ": not a PNG file (", size, " bytes, starting ", hex_prefix(data, size), ")"));
}

Image16 read_png_u16(const std::string& path) {
  const std::vector<uint8_t> bytes = read_file_bytes(path);
  return decode_png_u16(bytes.data(), bytes.size(), path);
}

std::vector<uint8_t> encode_png(const Image8& img) { return encode_png_impl(img, "<memory>"); }
std::vector<uint8_t> encode_png(const Image16& img) { return encode_png_impl(img, "<memory>"); }

void write_png(const std::string& path, const Image8& img) { write_file_atomic(path, encode_png_impl(img, path)); }
void write_png(const std::string& path, const Image16& img) { write_file_atomic(path, encode_png_impl(img, path)); }

std::vector<uint8_t> encode_jpeg(const Image8& img, int quality) { return encode_jpeg_impl(img, quality, "<memory>"); }

void write_jpeg(const std::string& path, const Image8& img, int quality) {
  write_file_atomic(path, encode_jpeg_impl(img, quality, path));
}

}  // namespace p3d::io
