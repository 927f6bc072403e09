// SPDX-License-Identifier: MIT
// Coordinate sets, the hash table on packed coordinates and kernel maps of the sparse engine.
//
// Three things are kept apart (as in MinkowskiEngine / TorchSparse):
//   - a CoordinateSet: the unique (batch, x, y, z) rows of one sparse tensor, with its hash table;
//   - a KernelMap: for one (input set, output set, kernel, stride, direction) the input row that
//     feeds each output row through each kernel offset;
//   - the feature kernels (gather -> GEMM -> scatter) in ops.cpp, which only read kernel maps.
#pragma once

#include <ATen/ATen.h>

#include <array>
#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <vector>

namespace p3d::sparse {

/// Coordinates are packed into 64 bits: 16 bits batch, 16 bits per spatial axis with an offset of
/// 2^15. Valid ranges: batch in [0, kMaxBatch], x/y/z in [kMinCoord, kMaxCoord].
constexpr int64_t kMaxBatch = 65534;
constexpr int64_t kMinCoord = -32768;
constexpr int64_t kMaxCoord = 32767;

/// Packs one (b, x, y, z); the caller guarantees the ranges above.
inline uint64_t pack_coord(int64_t b, int64_t x, int64_t y, int64_t z) {
  return (static_cast<uint64_t>(b) << 48) | (static_cast<uint64_t>(x - kMinCoord) << 32) |
         (static_cast<uint64_t>(y - kMinCoord) << 16) | static_cast<uint64_t>(z - kMinCoord);
}

/// Open-addressing hash table (linear probing, power-of-two capacity >= 2 n) from packed
/// coordinates to row indices. Built in parallel (at::parallel_for, lock-free CAS inserts); after
/// build() it is read-only and safe to query from many threads. A slot holds key and row side by
/// side (16 bytes), so a lookup touches one cache line.
class CoordHash {
 public:
  static constexpr uint64_t kEmpty = ~0ull;

  CoordHash() = default;
  CoordHash(const CoordHash&) = delete;
  CoordHash& operator=(const CoordHash&) = delete;
  CoordHash(CoordHash&&) = default;
  CoordHash& operator=(CoordHash&&) = default;

  /// Inserts the n rows of `coords` ([n, 4] int32, row-major). When a coordinate occurs several
  /// times its value is the smallest row index. Returns the number of distinct coordinates.
  int64_t build(const int32_t* coords, int64_t n);
  /// Row index of (b, x, y, z), or -1. Out-of-range coordinates are simply absent.
  int32_t find(int64_t b, int64_t x, int64_t y, int64_t z) const {
    if (!in_range(x, y, z)) return -1;
    return find_key(pack_coord(b, x, y, z));
  }
  int32_t find_key(uint64_t key) const {
    uint64_t slot = mix(key) & mask_;
    while (true) {
      const Slot& s = slots_[slot];
      const uint64_t k = s.key.load(std::memory_order_relaxed);
      if (k == key) return s.row.load(std::memory_order_relaxed);
      if (k == kEmpty) return -1;
      slot = (slot + 1) & mask_;
    }
  }
  /// Bytes held by the table.
  int64_t memory_bytes() const { return static_cast<int64_t>(capacity_ * sizeof(Slot)); }

 private:
  struct Slot {
    std::atomic<uint64_t> key;
    std::atomic<int32_t> row;
  };
  static bool in_range(int64_t x, int64_t y, int64_t z) {
    return x >= kMinCoord && x <= kMaxCoord && y >= kMinCoord && y <= kMaxCoord &&
           z >= kMinCoord && z <= kMaxCoord;
  }
  // splitmix64 of the key without its two lowest z bits, which are kept: runs of 4 voxels along
  // z land in consecutive slots, so the z-neighbour lookups of a kernel map share cache lines.
  static uint64_t mix(uint64_t key) {
    uint64_t k = key >> 2;
    k ^= k >> 30;
    k *= 0xbf58476d1ce4e5b9ull;
    k ^= k >> 27;
    k *= 0x94d049bb133111ebull;
    k ^= k >> 31;
    return (k << 2) | (key & 3);
  }
  at::Tensor storage_;  // the slots' bytes (huge-page backed when large)
  Slot* slots_ = nullptr;
  uint64_t capacity_ = 0;
  uint64_t mask_ = 0;
};

/// Packed keys of a coordinate set in increasing order, and the row of each.
struct SortedKeys {
  std::vector<uint64_t> key;
  std::vector<int32_t> row;
};

/// The unique coordinates of one sparse tensor.
///   coords: [N, 4] int32 CPU contiguous, rows (batch, x, y, z); every spatial coordinate is a
///           multiple of `stride` (floor semantics for negatives), rows unique.
///   stride: tensor stride in voxels of the finest grid (1, 2, 4, ...).
///   sorted: the packed coordinates sorted (what kernel maps are built from).
/// Immutable once made; `id` is unique per process and keys the caches of the manager. The hash
/// table is built on the first hash() call (thread-safe): kernel maps do not need it, lookups of
/// arbitrary coordinates (features_at, unions) do.
struct CoordinateSet {
  at::Tensor coords;
  int64_t stride = 1;
  int64_t id = 0;
  SortedKeys sorted;
  int64_t size() const { return coords.size(0); }
  /// 1 + the largest batch index (0 for an empty set), read off the last sorted key: the batch
  /// index is the key's most significant field.
  int64_t batches() const { return sorted.key.empty() ? 0 : static_cast<int64_t>(sorted.key.back() >> 48) + 1; }
  const CoordHash& hash() const;
  /// Installs an already built table of these coordinates (before the set is shared).
  void adopt_hash(CoordHash&& table);

 private:
  mutable std::once_flag hash_once_;
  mutable CoordHash hash_;
};
using CoordinateSetPtr = std::shared_ptr<const CoordinateSet>;

/// Makes a set from unique coordinates ([N,4] int32 or int64, any device-less CPU tensor).
/// Throws (TORCH_CHECK) on duplicates, out-of-range values or coordinates not on the stride.
CoordinateSetPtr make_coordinate_set(const at::Tensor& coords, int64_t stride);

/// Result of deduplicating coordinates: `set` holds the unique rows in order of first occurrence,
/// `inverse` ([N] int64) maps every input row to its row in `set`.
struct Deduplicated {
  CoordinateSetPtr set;
  at::Tensor inverse;
};
Deduplicated deduplicate_coordinates(const at::Tensor& coords, int64_t stride);

/// Spatial offsets of a k^3 kernel, in units of the step: d - (k-1)/2 for d in [0, k) on each
/// axis, x slowest, z fastest (kernel index = dx*k*k + dy*k + dz). For odd k this is [-r, r].
std::vector<std::array<int32_t, 3>> kernel_offsets(int64_t kernel_size);

/// Kernel map: for each kernel offset k and each output row j, the input row nbr[k, j] whose
/// coordinate is out_coord[j] + sign * offset_k * step (or -1), and the reverse table
/// rev[k, i] = output row fed by input i through offset k (or -1). For every offset an input feeds
/// at most one output and an output reads at most one input, so per-offset scatters never collide.
/// A map of a set onto itself with an odd kernel is symmetric: offsets k and K-1-k are opposite,
/// so rev[k] = nbr[K-1-k] and rev is not stored (reverse_row() reads nbr).
struct KernelMap {
  int64_t kernel_volume = 0;
  int64_t n_in = 0;
  int64_t n_out = 0;
  bool symmetric = false;
  at::Tensor nbr;  ///< [K, n_out] int32
  at::Tensor rev;  ///< [K, n_in] int32; undefined when symmetric
  std::vector<int64_t> pair_begin;  ///< K + 1 entries: offset k has pair_begin[k+1] - pair_begin[k] pairs
  std::vector<bool> identity;       ///< offset k maps row j to row j for all j (n_in == n_out)
  int64_t pairs() const { return pair_begin.empty() ? 0 : pair_begin.back(); }
  /// nbr[k] ([n_out] entries) and rev[k] ([n_in] entries).
  const int32_t* neighbour_row(int64_t k) const { return nbr.data_ptr<int32_t>() + k * n_out; }
  const int32_t* reverse_row(int64_t k) const {
    return symmetric ? neighbour_row(kernel_volume - 1 - k) : rev.data_ptr<int32_t>() + k * n_in;
  }
  int64_t memory_bytes() const;
};
using KernelMapPtr = std::shared_ptr<const KernelMap>;

/// Builds the kernel map between `in` and `out` (parallel over output rows).
///   sign = +1 for convolution/pooling (input = output + offset * step, step = in->stride),
///   sign = -1 for transposed convolution (input = output - offset * step, step = out->stride).
KernelMapPtr build_kernel_map(const CoordinateSet& in, const CoordinateSet& out,
                              int64_t kernel_size, int64_t step, int sign);

/// Coordinates of `in` floored to multiples of in->stride * factor, unique, in increasing
/// (batch, x, y, z) order (the output set of a strided convolution or pooling).
CoordinateSetPtr downsample_coordinates(const CoordinateSet& in, int64_t factor);

/// All coordinates in + (d - (k-1)/2) * (in->stride / factor) for d in [0, k)^3 (the support of a
/// transposed convolution with kernel k and stride `factor`), unique, in increasing
/// (batch, x, y, z) order. `region` (optional, bool [B, X, Y, Z] contiguous at the output stride
/// s: voxel c lies in cell c / s) keeps only the coordinates in true cells of the volume, exactly
/// the expanded set pruned to it, without generating what lies outside.
CoordinateSetPtr expand_coordinates(const CoordinateSet& in, int64_t kernel_size, int64_t factor,
                                    const at::Tensor& region = {});

/// Union of two sets of the same stride: the rows of a, then the rows of b missing in a.
/// `rows_a` / `rows_b` ([Na] / [Nb] int64) give each row's position in the union.
struct UnionResult {
  CoordinateSetPtr set;
  at::Tensor rows_a;
  at::Tensor rows_b;
};
UnionResult union_coordinates(const CoordinateSet& a, const CoordinateSet& b);

}  // namespace p3d::sparse
