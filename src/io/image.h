// SPDX-License-Identifier: MIT
#pragma once

#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace p3d::io {

/// A dense image: `data` holds height x width x channels samples in row-major order
/// (index ((y * width) + x) * channels + c), row 0 is the top row, channels interleaved
/// (RGB, RGBA or a single gray/label/depth channel).
template <class T>
struct ImageT {
  int width = 0;
  int height = 0;
  int channels = 0;
  std::vector<T> data;  ///< [H, W, C], size width * height * channels

  ImageT() = default;
  /// A w x h x c image with every sample set to `fill`. Negative sizes are treated as 0.
  ImageT(int w, int h, int c, T fill = T{})
      : width(w < 0 ? 0 : w),
        height(h < 0 ? 0 : h),
        channels(c < 0 ? 0 : c),
        data(static_cast<size_t>(width) * static_cast<size_t>(height) * static_cast<size_t>(channels), fill) {}

  /// Flat index of sample (y, x, c); no bounds check.
  size_t index(int y, int x, int c = 0) const {
    return (static_cast<size_t>(y) * static_cast<size_t>(width) + static_cast<size_t>(x)) *
               static_cast<size_t>(channels) +
           static_cast<size_t>(c);
  }
  /// Sample at row y (0 = top), column x, channel c; no bounds check.
  T& at(int y, int x, int c = 0) { return data[index(y, x, c)]; }
  const T& at(int y, int x, int c = 0) const { return data[index(y, x, c)]; }

  bool empty() const { return data.empty(); }
};

using Image8 = ImageT<uint8_t>;    ///< 8-bit samples (RGB photos, masks)
using Image16 = ImageT<uint16_t>;  ///< 16-bit samples (depth PNGs, label maps)
using ImageF = ImageT<float>;      ///< float samples (EXR depth, see exr.h)

/// Largest width or height any reader accepts or writer produces.
constexpr int kMaxImageDim = 16384;

/// Reads a PNG or JPEG file (chosen by its magic bytes, not its extension) as 8-bit RGB:
/// returns an [H, W, 3] uint8 image.
///  - PNG: every colour type and bit depth. Palette images are expanded; gray is replicated
///    into R, G and B; 1/2/4-bit gray is scaled to 0..255; alpha (and tRNS transparency) is
///    dropped, not composited; 16-bit samples are rounded to 8 bits as round(v * 255 / 65535)
///    (libpng's png_set_scale_16). No gamma or colour-profile conversion is applied.
///  - JPEG: grayscale, YCbCr/RGB and CMYK/YCCK (Adobe-inverted CMYK detected from the APP14
///    marker) are converted to RGB. Baseline, progressive and arithmetic-coded files.
/// Missing pixel data is an error (libjpeg's gray fill of truncated data is not accepted); only
/// the trailing PNG IEND chunk / JPEG EOI marker may be absent. Headers are checked before any
/// pixel buffer is allocated: at most kMaxImageDim per side, and no more pixels than the file's
/// compressed size can encode (deflate's 1032:1 bound for PNG; 2048 pixels per byte beyond
/// 1 Mpixel for JPEG); progressive JPEGs may have at most 500 scans.
/// Throws InputError naming `path` when the file is missing, not PNG/JPEG, truncated or corrupt.
Image8 read_image_rgb8(const std::string& path);

/// As read_image_rgb8, from `size` bytes at `data`; `name` (e.g. a path or "<memory>") is
/// used in error messages.
Image8 decode_image_rgb8(const uint8_t* data, size_t size, const std::string& name);

/// The EXIF orientation (1..8, TIFF tag 0x0112 of IFD0) of a JPEG's APP1 Exif segment, read
/// with libexif: 1 (as stored) for a PNG, a JPEG without Exif data, or a tag that is absent,
/// unreadable or out of range (browsers too ignore a broken one).
int exif_orientation(const uint8_t* data, size_t size);

/// What a photo's Exif data says about how to read it: its orientation (as exif_orientation) and
/// the camera's 35 mm equivalent focal length in millimetres (FocalLengthIn35mmFilm, tag 0xA405
/// of the Exif sub-IFD, a SHORT; phones and most cameras write it), absent when the tag is
/// missing, 0 (the Exif standard's "unknown"), of another type or in another IFD.
struct PhotoExif {
  int orientation = 1;
  std::optional<double> focal_length_35mm;
};
/// The Exif data of a JPEG (libexif); a PNG or a JPEG without it gives the defaults.
PhotoExif read_exif(const uint8_t* data, size_t size);

/// The image as it is meant to be shown, for an EXIF orientation: 1 unchanged, 2 mirrored left to
/// right, 3 turned 180 degrees, 4 mirrored top to bottom, 5 transposed (rows become columns),
/// 6 turned 90 degrees clockwise, 7 transversed, 8 turned 90 degrees counter-clockwise; 5..8 swap
/// width and height. Any other value is an invalid_argument.
Image8 apply_exif_orientation(const Image8& img, int orientation);

/// A photo as viewers show it: read_image_rgb8, then turned upright by the JPEG's EXIF orientation
/// (what browsers, MeshLab's texture view and OpenCV's imread do; phone cameras store portrait
/// photos as landscape pixels with orientation 6 or 8). Intrinsics given for the photo refer to
/// this upright image. `orientation`, when not null, receives the tag applied (1 when none).
Image8 read_photo_rgb8(const std::string& path, int* orientation = nullptr);
/// The same, with everything read_exif found (`exif` not null).
Image8 read_photo_rgb8(const std::string& path, PhotoExif* exif);

/// Reads a single-channel PNG (gray of any bit depth, or palette) without changing values:
/// returns an [H, W, 1] uint16 image. 16-bit gray samples are returned as stored (e.g.
/// Matterport depth in 1/4000 m or millimetre depth: the caller scales); 8-bit and 1/2/4-bit
/// gray samples are returned as stored (0..255, 0..1, ...), not rescaled; palette PNGs yield
/// the palette index (PASCAL-VOC-style label maps). gAMA, tRNS and other chunks are ignored.
/// Throws InputError naming `path` for a multi-channel PNG (RGB, gray+alpha, RGBA), a JPEG,
/// or a missing, truncated or corrupt file.
Image16 read_png_u16(const std::string& path);

/// As read_png_u16, from memory.
Image16 decode_png_u16(const uint8_t* data, size_t size, const std::string& name);

/// Encodes an 8-bit image with 1 (gray), 2 (gray+alpha), 3 (RGB) or 4 (RGBA) channels as a
/// PNG byte stream (zlib level 6, adaptive filtering, no gAMA chunk).
/// Throws InputError when the dimensions are out of range or data.size() does not match.
std::vector<uint8_t> encode_png(const Image8& img);

/// Encodes a 16-bit image with 1 to 4 channels as a 16-bit PNG; values are stored unchanged.
std::vector<uint8_t> encode_png(const Image16& img);

/// Writes encode_png(img) to `path` atomically (see write_file_atomic).
void write_png(const std::string& path, const Image8& img);
void write_png(const std::string& path, const Image16& img);

/// Encodes a 1-channel (grayscale JPEG) or 3-channel (RGB, stored as YCbCr 4:2:0 for quality
/// < 90, 4:4:4 otherwise) 8-bit image as baseline JPEG. `quality` must be in 1..100.
std::vector<uint8_t> encode_jpeg(const Image8& img, int quality = 95);

/// Writes encode_jpeg(img, quality) to `path` atomically.
void write_jpeg(const std::string& path, const Image8& img, int quality = 95);

}  // namespace p3d::io
