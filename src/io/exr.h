// SPDX-License-Identifier: MIT
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "io/image.h"

namespace p3d::io {

/// Reads one float channel of a single-part OpenEXR file (scanline or tiled, any compression;
/// multi-part and deep files are rejected) as an [H, W, 1] float image, row 0 = top, where
/// W x H is the size of the file's data window (its origin may be anywhere; pixels outside it
/// are not returned).
/// The channel is the first of these that exists:
///   "Z", "R", "Y", "depth", "Depth", "V"
/// each matched first exactly, then as the last component of a layer-prefixed name such as
/// "View Layer.Depth.Z" (if several names share a suffix, the alphabetically first is used);
/// a file with exactly one channel uses that channel whatever its name. Names are
/// case-sensitive. HALF, FLOAT and UINT samples are converted to float (UINT may lose precision
/// above 2^24). Subsampled channels are rejected. If `channel_used` is non-null it receives the
/// full name of the channel read.
/// Throws InputError naming `path` for a missing file, a file that is not OpenEXR, a corrupt or
/// truncated file, a data window larger than kMaxImageDim in either direction, a header whose
/// sizes imply far more pixel data than the file can hold (corrupt or hostile headers must not
/// allocate gigabytes: e.g. more than 1024 decoded bytes per file byte beyond 16 MiB), or a
/// file with no usable channel (the message lists the channel names found).
/// Note: OpenEXR 3.1 zero-fills, rather than reports, a chunk whose valid compressed data
/// decodes to fewer bytes than its header implies.
/// The first call sets OpenEXR's process-wide Imf::Header::setMaxImageSize/setMaxTileSize to
/// kMaxImageDim.
ImageF read_exr_depth(const std::string& path, std::string* channel_used = nullptr);

/// As read_exr_depth, from `size` bytes at `data` (read through an Imf::IStream over memory);
/// `name` is used in error messages.
ImageF decode_exr_depth(const uint8_t* data, size_t size, const std::string& name, std::string* channel_used = nullptr);

/// Encodes `depth` ([H, W, 1] float, 1 <= W, H <= kMaxImageDim) as a single-part scanline
/// OpenEXR file with ZIP compression, one channel named `channel`, stored as FLOAT or, when
/// `half` is true, as HALF (rounded to nearest; values beyond +-65504 become +-inf). The data
/// window and display window are (0,0)-(W-1,H-1).
std::vector<uint8_t> encode_exr_depth(const ImageF& depth, const std::string& channel = "Z", bool half = false);

/// Writes encode_exr_depth(depth, channel, half) to `path` atomically (see write_file_atomic).
/// Throws InputError naming `path` for a bad image or channel name, or when writing fails.
void write_exr_depth(const std::string& path, const ImageF& depth, const std::string& channel = "Z", bool half = false);

}  // namespace p3d::io
