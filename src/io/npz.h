// SPDX-License-Identifier: MIT
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "io/ndarray.h"
#include "io/zip.h"

namespace p3d::io {

/// numpy .npz archives: a zip of .npy members, as written by numpy.savez (stored) and
/// numpy.savez_compressed (deflated). Keys are the member names without their ".npy" suffix
/// (a member name without the suffix is its own key, and "x.npy" is accepted for key "x",
/// as numpy does). Every member must be a valid .npy (see npy.h); errors name the archive and
/// the member, e.g. "s.npz: member 'geometry.npy': CRC-32 mismatch (...)".
///
///   NpzReader npz("sample.npz");                 // reads only the central directory
///   NdArray geo = npz.read("geometry");           // [256,256,256] float32, inflated in place
class NpzReader {
 public:
  explicit NpzReader(const std::string& path);
  /// Over an in-memory archive; `data` must outlive the reader.
  NpzReader(const uint8_t* data, size_t size, std::string name = "<memory>");

  /// Keys in archive order.
  std::vector<std::string> keys() const;
  bool contains(const std::string& key) const;
  /// Decompresses only `key`'s member, straight into the returned array's buffer: `storage`
  /// when given (decode_npy_stream: a reused buffer of the array's size is filled without a new
  /// allocation). Throws InputError naming the archive and listing the available keys when `key`
  /// is missing.
  NdArray read(const std::string& key, std::vector<uint8_t> storage = {}) const;
  /// Every member, by key.
  std::map<std::string, NdArray> read_all() const;

  const ZipReader& zip() const { return zip_; }

 private:
  std::string member_name(const std::string& key) const;  // "" when absent
  ZipReader zip_;
};

/// All arrays of the archive at `path`.
std::map<std::string, NdArray> read_npz(const std::string& path);
/// One array of the archive at `path` (only that member is decompressed, into `storage` when
/// given: NpzReader::read).
NdArray read_npz_array(const std::string& path, const std::string& key, std::vector<uint8_t> storage = {});
/// All arrays of an in-memory archive; `name` is used in error messages.
std::map<std::string, NdArray> decode_npz(const uint8_t* data, size_t size,
                                          const std::string& name = "<memory>");

/// One array to write: its key (".npy" is appended for the member name), the array (not
/// owned; must stay alive during the call) and whether its data is stored in Fortran order.
struct NpzMember {
  std::string key;
  const NdArray* array = nullptr;
  bool fortran_order = false;
};

/// Writes `members` in the given order to `path` atomically (nothing appears at `path` on
/// failure). `compressed` selects savez_compressed's deflate, else savez's stored members.
/// Arrays are streamed into the file without an intermediate .npy copy. Throws InputError on a
/// duplicate key or an inconsistent array (data size != numel * itemsize). `deflate_level`
/// (1..9, -1 = zlib's default 6 as numpy uses) trades speed for size: level 1 deflates the 256^3
/// volumes ~2.4x faster for files ~20% larger.
void write_npz(const std::string& path, const std::vector<NpzMember>& members, bool compressed,
               int deflate_level = -1);
/// Same, from a map (keys in sorted order, C order).
void write_npz(const std::string& path, const std::map<std::string, NdArray>& arrays,
               bool compressed);
/// The archive write_npz would write, in memory.
std::vector<uint8_t> encode_npz(const std::vector<NpzMember>& members, bool compressed);

}  // namespace p3d::io
