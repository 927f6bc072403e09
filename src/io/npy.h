// SPDX-License-Identifier: MIT
#pragma once

#include <cstdint>
#include <functional>
#include <mutex>
#include <string>
#include <vector>

#include "io/ndarray.h"

namespace p3d::io {

/// numpy .npy files (format versions 1.0, 2.0 and 3.0).
///
/// Reading accepts the descrs |b1 |u1 <i2 <i4 <u4 <i8 <f2 <f4 <f8, their big-endian '>' forms
/// (byte-swapped on load), '=' (native, little-endian) and '|' for one-byte types. Fortran-order
/// data is transposed to C order, so the returned NdArray is always C order; bool bytes are
/// normalised to 0/1. The header dict may list its keys in any order, with any spacing and a
/// trailing comma, but must hold exactly 'descr', 'fortran_order' and 'shape'. The data size
/// must equal prod(shape) * itemsize exactly. Anything else throws InputError naming the file
/// (or the name passed in) and the field at fault, e.g. "x.npy: unsupported dtype descr '<c8'".
///
/// Writing produces byte-for-byte what numpy.save writes (header padded to a multiple of 64
/// bytes, version 1.0 unless the header exceeds 65535 bytes, then 2.0).
///
///   NdArray a = read_npy("depth.npy");          // e.g. [240,320] float32
///   write_npy("copy.npy", a);

/// Reads `path`; the data is read straight into the array (one pass, no intermediate buffer).
NdArray read_npy(const std::string& path);

/// Decodes an in-memory .npy image; `name` is used in error messages.
NdArray decode_npy(const uint8_t* data, size_t size, const std::string& name = "<memory>");

/// Decodes a .npy byte stream of `total_size` bytes delivered by `read_exact(dst, n)`, which
/// must fill `dst` with the next `n` bytes or throw. It is called a handful of times: for the
/// magic and version, the header length, the header, then once for the whole data block,
/// directly into the NdArray's buffer (so a zip member inflates into the array without a
/// copy). `total_size` bounds every allocation. `storage` becomes the array's buffer: a buffer
/// of an earlier array of the same size (see BufferPool) is filled without allocating, zeroing
/// or faulting in its pages again.
NdArray decode_npy_stream(const std::function<void(uint8_t* dst, size_t n)>& read_exact,
                          uint64_t total_size, const std::string& name, std::vector<uint8_t> storage = {});

/// Large byte buffers kept for reuse by readers of arrays of recurring sizes (a dataset's 64-134 MB
/// volumes: each fresh buffer costs the kernel's zeroing of its pages, the vector's own zero fill
/// and the page faults). Thread-safe.
class BufferPool {
 public:
  explicit BufferPool(size_t max_buffers) : max_buffers_(max_buffers) {}
  /// The kept buffer whose capacity is the smallest >= `bytes`, else the largest kept one, else
  /// an empty vector; removed from the pool. (Its size is that of its last array: refilled with
  /// an array of that size it is neither zeroed nor reallocated.)
  std::vector<uint8_t> take(size_t bytes);
  /// Keeps `buffer` (its contents are left as they are); when max_buffers are kept already, the
  /// one of least capacity among them and `buffer` is freed.
  void give(std::vector<uint8_t>&& buffer);
  size_t kept() const;

 private:
  size_t max_buffers_;
  mutable std::mutex mutex_;
  std::vector<std::vector<uint8_t>> free_;
};

/// The complete .npy image of `arr` (C order, or Fortran order when `fortran_order`).
std::vector<uint8_t> encode_npy(const NdArray& arr, bool fortran_order = false);

/// Writes `arr` to `path` atomically (write_file_atomic).
void write_npy(const std::string& path, const NdArray& arr, bool fortran_order = false);

/// The .npy prelude numpy writes for `arr`: magic, version, header length and the padded
/// header dict; the data (npy_data_bytes) follows it directly.
std::vector<uint8_t> npy_header_bytes(const NdArray& arr, bool fortran_order);

/// The data block of `arr` in file order: `arr.data` itself for C order (returned by pointer,
/// `storage` untouched), or a transposed copy placed in `storage` for Fortran order.
/// Throws InputError when arr.data.size() does not match its shape and dtype.
const std::vector<uint8_t>& npy_data_bytes(const NdArray& arr, bool fortran_order,
                                           std::vector<uint8_t>& storage);

/// numpy descr written for `dtype`: "|b1", "|u1", "<i2", ..., "<f8".
const char* npy_descr(DType dtype);

namespace detail {
/// Resizes `buf` to `n` bytes (new bytes zero-filled; a buffer of >= n bytes only shrinks). Large buffers are first reserved and
/// marked for transparent huge pages (madvise), which makes faulting in a 64 MiB array several
/// times cheaper than 4 KiB pages on Linux.
void resize_large_buffer(std::vector<uint8_t>& buf, size_t n);

/// Fills `buf` (empty, or a reused buffer) with `n` bytes delivered by `read_exact`. Up to `eager_limit` bytes are
/// allocated at once (and read in one call); beyond that the buffer grows geometrically as data actually
/// arrives, so a corrupt declared size (a zip member may claim up to 1032x its compressed size)
/// cannot make the reader allocate much more than the data really present.
void read_into_buffer(std::vector<uint8_t>& buf, uint64_t n,
                      const std::function<void(uint8_t* dst, size_t n)>& read_exact,
                      uint64_t eager_limit = uint64_t{1} << 30);

/// Reorders a C-order array of shape `shape` (element size `elem`) into the C-order layout of
/// the axis-reversed shape, i.e. converts between C and Fortran order. `dst` != `src`.
void reverse_axes(const uint8_t* src, uint8_t* dst, const std::vector<int64_t>& shape,
                  size_t elem);
}  // namespace detail

}  // namespace p3d::io
