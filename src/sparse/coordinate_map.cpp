// SPDX-License-Identifier: MIT
#include "sparse/coordinate_map.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <atomic>
#include <new>


namespace p3d::sparse {

namespace {

std::atomic<int64_t> g_next_id{1};

int64_t floor_div(int64_t a, int64_t b) { return a >= 0 ? a / b : -((-a + b - 1) / b); }

// LSD radix sort of (key, row) on 16-bit digits; digits equal in every key (the batch field of
// one batch item, say) cost no pass.
void radix_sort(std::vector<uint64_t>& key, std::vector<int32_t>& row) {
  const size_t n = key.size();
  std::vector<uint64_t> key2(n);
  std::vector<int32_t> row2(n);
  std::vector<size_t> count(size_t{1} << 16);
  for (int shift = 0; shift < 64; shift += 16) {
    std::fill(count.begin(), count.end(), 0);
    for (size_t i = 0; i < n; ++i) ++count[(key[i] >> shift) & 0xffff];
    if (count[(key[0] >> shift) & 0xffff] == n) continue;
    size_t sum = 0;
    for (size_t& c : count) {
      const size_t c0 = c;
      c = sum;
      sum += c0;
    }
    for (size_t i = 0; i < n; ++i) {
      const size_t pos = count[(key[i] >> shift) & 0xffff]++;
      key2[pos] = key[i];
      row2[pos] = row[i];
    }
    key.swap(key2);
    row.swap(row2);
  }
}

// The sorted packed keys of [n, 4] int32 coordinates.
SortedKeys sort_keys(const int32_t* c, int64_t n) {
  SortedKeys s;
  s.key.resize(static_cast<size_t>(n));
  s.row.resize(static_cast<size_t>(n));
  at::parallel_for(0, n, 1 << 14, [&](int64_t b, int64_t e) {
    for (int64_t i = b; i < e; ++i) {
      s.key[i] = pack_coord(c[4 * i], c[4 * i + 1], c[4 * i + 2], c[4 * i + 3]);
      s.row[i] = static_cast<int32_t>(i);
    }
  });
  // Sets made from dense masks (nonzero) come sorted already.
  if (n > 1 && !std::is_sorted(s.key.begin(), s.key.end())) radix_sort(s.key, s.row);
  return s;
}

// Whether the coordinate of `key` moved by d stays inside [kMinCoord, kMaxCoord] on every axis.
bool shift_in_range(uint64_t key, const int64_t (&d)[3]) {
  for (int a = 0; a < 3; ++a) {
    const int64_t field = static_cast<int64_t>((key >> (32 - 16 * a)) & 0xffff) + d[a];
    if (field < 0 || field > 0xffff) return false;
  }
  return true;
}


// Converts to [N,4] int32 contiguous CPU and checks the value ranges and the stride.
at::Tensor checked_coords(const at::Tensor& coords, int64_t stride) {
  TORCH_CHECK(coords.defined(), "sparse: coordinates are undefined");
  TORCH_CHECK(coords.device().is_cpu(), "sparse: coordinates on ", coords.device(),
              "; only the CPU path exists so far");
  TORCH_CHECK(coords.dim() == 2 && coords.size(1) == 4,
              "sparse: coordinates must be [N, 4] (batch, x, y, z), got ", coords.sizes());
  TORCH_CHECK(coords.scalar_type() == at::kInt || coords.scalar_type() == at::kLong,
              "sparse: coordinates must be int32 or int64, got ", coords.scalar_type());
  TORCH_CHECK(stride >= 1, "sparse: tensor stride must be >= 1, got ", stride);
  if (coords.scalar_type() == at::kLong && coords.numel() > 0) {
    const int64_t lo = coords.slice(1, 1).min().item<int64_t>();
    const int64_t hi = coords.slice(1, 1).max().item<int64_t>();
    TORCH_CHECK(lo >= kMinCoord && hi <= kMaxCoord, "sparse: spatial coordinates in [", lo, ", ",
                hi, "], outside [", kMinCoord, ", ", kMaxCoord, "]");
  }
  at::Tensor c = coords.to(at::kInt).contiguous();
  const int32_t* p = c.data_ptr<int32_t>();
  const int64_t n = c.size(0);
  for (int64_t i = 0; i < n; ++i) {
    TORCH_CHECK(p[4 * i] >= 0 && p[4 * i] <= kMaxBatch, "sparse: batch index ", p[4 * i],
                " at row ", i, " outside [0, ", kMaxBatch, "]");
    for (int a = 1; a < 4; ++a)
      TORCH_CHECK(p[4 * i + a] >= kMinCoord && p[4 * i + a] <= kMaxCoord, "sparse: coordinate ",
                  p[4 * i + a], " at row ", i, " outside [", kMinCoord, ", ", kMaxCoord, "]");
    if (stride > 1)
      for (int a = 1; a < 4; ++a)
        TORCH_CHECK(((p[4 * i + a] % stride) + stride) % stride == 0, "sparse: coordinate ",
                    p[4 * i + a], " at row ", i, " is not a multiple of the tensor stride ",
                    stride);
  }
  return c;
}

// A set of unique checked coordinates; its sorted keys are computed here, its hash on demand.
std::shared_ptr<CoordinateSet> new_set(at::Tensor coords_int32, int64_t stride) {
  auto set = std::make_shared<CoordinateSet>();
  set->coords = std::move(coords_int32);
  set->stride = stride;
  set->id = g_next_id.fetch_add(1);
  set->sorted = sort_keys(set->coords.data_ptr<int32_t>(), set->size());
  return set;
}

// Deduplicates already-checked int32 coordinates.
Deduplicated dedup_checked(const at::Tensor& c, int64_t stride) {
  const int64_t n = c.size(0);
  const int32_t* p = c.data_ptr<int32_t>();
  CoordHash all;
  const int64_t distinct = all.build(p, n);
  at::Tensor inverse = at::empty({n}, at::kLong);
  int64_t* inv = inverse.data_ptr<int64_t>();
  if (distinct == n) {
    for (int64_t i = 0; i < n; ++i) inv[i] = i;
    auto set = new_set(c, stride);
    set->adopt_hash(std::move(all));  // row i is the value of coordinate i
    return {set, inverse};
  }
  // rep[i] = first row with the same coordinate; unique rows keep their order of first occurrence.
  std::vector<int32_t> rep(static_cast<size_t>(n));
  at::parallel_for(0, n, 4096, [&](int64_t b, int64_t e) {
    for (int64_t i = b; i < e; ++i)
      rep[i] = all.find(p[4 * i], p[4 * i + 1], p[4 * i + 2], p[4 * i + 3]);
  });
  std::vector<int64_t> position(static_cast<size_t>(n), -1);
  at::Tensor uc = at::empty({distinct, 4}, at::kInt);
  int32_t* u = uc.data_ptr<int32_t>();
  int64_t m = 0;
  for (int64_t i = 0; i < n; ++i) {
    if (rep[i] == i) {
      position[i] = m;
      std::copy(p + 4 * i, p + 4 * i + 4, u + 4 * m);
      ++m;
    }
    inv[i] = position[rep[i]];
  }
  TORCH_INTERNAL_ASSERT(m == distinct);
  return {new_set(uc, stride), inverse};
}

// Smallest and largest (batch, x, y, z) of the set's rows (the bounds of a non-empty set).
struct Bounds {
  std::array<int64_t, 4> lo{kMaxBatch, kMaxCoord, kMaxCoord, kMaxCoord}, hi{0, kMinCoord, kMinCoord, kMinCoord};
};
Bounds bounds_of(const CoordinateSet& set) {
  Bounds b;
  const int32_t* p = set.coords.data_ptr<int32_t>();
  for (int64_t i = 0; i < set.size(); ++i)
    for (int a = 0; a < 4; ++a) {
      b.lo[a] = std::min<int64_t>(b.lo[a], p[4 * i + a]);
      b.hi[a] = std::max<int64_t>(b.hi[a], p[4 * i + a]);
    }
  return b;
}

// Unique points of a lattice, sorted, by a bitmap over their bounding box: the output sets of
// strided and transposed convolutions. Hashing the candidates (one slot of 16 bytes per two of
// them, plus their rows and inverse) needed ~0.9 GB of fresh memory to grow the 133k voxels of
// the paper config's middle level into the finest (8.5M candidates, 775k unique); the bitmap of
// a 256^3 grid is 2 MiB, and reading it in order gives the coordinates already sorted.
//   point(i, k, u): the k-th candidate of input row i, in lattice units (voxels / stride),
//   candidates: K per input row; `lo`/`hi`: bounds of every candidate (batch, x, y, z);
//   stride: lattice units -> voxels (the set's stride); keep(u): whether a candidate counts.
//   Returns nullptr when the bitmap would need more memory than hashing (a few far-apart voxels).
template <class Point, class Keep>
std::shared_ptr<CoordinateSet> lattice_union(int64_t n, int64_t K, const std::array<int64_t, 4>& lo,
                                             const std::array<int64_t, 4>& hi, int64_t stride,
                                             const Point& point, const Keep& keep) {
  std::array<int64_t, 4> extent{};
  double bits = 1;
  for (int a = 0; a < 4; ++a) {
    extent[a] = hi[a] - lo[a] + 1;
    bits *= static_cast<double>(extent[a]);
  }
  if (bits > 256.0 * static_cast<double>(n * K) + double(1 << 20) || bits > double(int64_t{1} << 34)) return nullptr;
  const int64_t words = (static_cast<int64_t>(bits) + 63) / 64;
  std::vector<std::atomic<uint64_t>> bitmap(static_cast<size_t>(words));
  at::parallel_for(0, words, 1 << 16, [&](int64_t b, int64_t e) {
    for (int64_t w = b; w < e; ++w) bitmap[w].store(0, std::memory_order_relaxed);
  });
  auto linear = [&](const int64_t (&u)[4]) {
    return ((u[0] - lo[0]) * extent[1] + (u[1] - lo[1])) * extent[2] * extent[3] +
           (u[2] - lo[2]) * extent[3] + (u[3] - lo[3]);
  };
  at::parallel_for(0, n, 2048, [&](int64_t b, int64_t e) {
    int64_t u[4];
    for (int64_t i = b; i < e; ++i)
      for (int64_t k = 0; k < K; ++k) {
        point(i, k, u);
        if (!keep(u)) continue;
        const int64_t bit = linear(u);
        bitmap[bit >> 6].fetch_or(uint64_t{1} << (bit & 63), std::memory_order_relaxed);
      }
  });
  // Set bits per chunk of words, then each chunk writes its coordinates at its offset.
  constexpr int64_t kChunk = 1 << 14;
  const int64_t chunks = (words + kChunk - 1) / kChunk;
  std::vector<int64_t> start(static_cast<size_t>(chunks + 1), 0);
  at::parallel_for(0, chunks, 1, [&](int64_t b, int64_t e) {
    for (int64_t c = b; c < e; ++c) {
      int64_t count = 0;
      for (int64_t w = c * kChunk; w < std::min(words, (c + 1) * kChunk); ++w)
        count += __builtin_popcountll(bitmap[w].load(std::memory_order_relaxed));
      start[c + 1] = count;
    }
  });
  for (int64_t c = 0; c < chunks; ++c) start[c + 1] += start[c];
  at::Tensor coords = at::empty({start[chunks], 4}, at::kInt);
  int32_t* q = coords.data_ptr<int32_t>();
  const int64_t yz = extent[2] * extent[3], xyz = extent[1] * yz;
  at::parallel_for(0, chunks, 1, [&](int64_t b, int64_t e) {
    for (int64_t c = b; c < e; ++c) {
      int32_t* r = q + 4 * start[c];
      for (int64_t w = c * kChunk; w < std::min(words, (c + 1) * kChunk); ++w)
        for (uint64_t m = bitmap[w].load(std::memory_order_relaxed); m != 0; m &= m - 1) {
          const int64_t bit = w * 64 + __builtin_ctzll(m);
          const int64_t rest = bit % xyz;
          r[0] = static_cast<int32_t>(lo[0] + bit / xyz);
          r[1] = static_cast<int32_t>((lo[1] + rest / yz) * stride);
          r[2] = static_cast<int32_t>((lo[2] + rest % yz / extent[3]) * stride);
          r[3] = static_cast<int32_t>((lo[3] + rest % extent[3]) * stride);
          r += 4;
        }
    }
  });
  return new_set(coords, stride);
}

// The set of `dedup_checked(c).set` in sorted order (what lattice_union returns).
std::shared_ptr<const CoordinateSet> sorted_unique(const at::Tensor& c, int64_t stride) {
  CoordinateSetPtr set = dedup_checked(c, stride).set;
  const std::vector<int32_t>& row = set->sorted.row;
  bool in_order = true;
  for (size_t i = 0; i < row.size() && in_order; ++i) in_order = row[i] == static_cast<int32_t>(i);
  if (in_order) return set;
  const at::Tensor order = at::from_blob(const_cast<int32_t*>(row.data()), {static_cast<int64_t>(row.size())}, at::kInt);
  return new_set(set->coords.index_select(0, order.to(at::kLong)).contiguous(), stride);
}

}  // namespace

int64_t CoordHash::build(const int32_t* coords, int64_t n) {
  TORCH_CHECK(n < (int64_t{1} << 31), "sparse: too many coordinates for int32 rows: ", n);
  static_assert(sizeof(Slot) == 16, "a slot is one 64-bit key and one 32-bit row, padded");
  capacity_ = 16;
  while (capacity_ < static_cast<uint64_t>(2 * n)) capacity_ <<= 1;
  mask_ = capacity_ - 1;
  storage_ = at::empty({static_cast<int64_t>(capacity_ * sizeof(Slot))}, at::kByte);
  slots_ = reinterpret_cast<Slot*>(storage_.data_ptr<uint8_t>());
  at::parallel_for(0, static_cast<int64_t>(capacity_), 1 << 16, [&](int64_t b, int64_t e) {
    for (int64_t s = b; s < e; ++s) {
      Slot* slot = new (&slots_[s]) Slot;
      slot->key.store(kEmpty, std::memory_order_relaxed);
      slot->row.store(INT32_MAX, std::memory_order_relaxed);
    }
  });
  std::atomic<int64_t> distinct{0};
  at::parallel_for(0, n, 4096, [&](int64_t b, int64_t e) {
    int64_t local = 0;
    for (int64_t i = b; i < e; ++i) {
      const int32_t* c = coords + 4 * i;
      const uint64_t key = pack_coord(c[0], c[1], c[2], c[3]);
      uint64_t slot = mix(key) & mask_;
      while (true) {
        Slot& s = slots_[slot];
        uint64_t cur = s.key.load(std::memory_order_relaxed);
        if (cur == kEmpty) {
          if (s.key.compare_exchange_strong(cur, key)) {
            ++local;
            cur = key;
          }
        }
        if (cur == key) {
          int32_t v = s.row.load(std::memory_order_relaxed);
          const int32_t row = static_cast<int32_t>(i);
          while (row < v && !s.row.compare_exchange_weak(v, row)) {
          }
          break;
        }
        slot = (slot + 1) & mask_;
      }
    }
    distinct += local;
  });
  return distinct.load();
}

CoordinateSetPtr make_coordinate_set(const at::Tensor& coords, int64_t stride) {
  auto set = new_set(checked_coords(coords, stride), stride);
  const std::vector<uint64_t>& key = set->sorted.key;
  int64_t distinct = key.empty() ? 0 : 1;
  for (size_t i = 1; i < key.size(); ++i) distinct += key[i] != key[i - 1];
  TORCH_CHECK(distinct == set->size(), "sparse: coordinates are not unique (", set->size(),
              " rows, ", distinct, " distinct); construct with a quantization mode instead");
  return set;
}

const CoordHash& CoordinateSet::hash() const {
  std::call_once(hash_once_, [this] { hash_.build(coords.data_ptr<int32_t>(), size()); });
  return hash_;
}

void CoordinateSet::adopt_hash(CoordHash&& table) {
  std::call_once(hash_once_, [&] { hash_ = std::move(table); });
}

Deduplicated deduplicate_coordinates(const at::Tensor& coords, int64_t stride) {
  return dedup_checked(checked_coords(coords, stride), stride);
}

std::vector<std::array<int32_t, 3>> kernel_offsets(int64_t kernel_size) {
  TORCH_CHECK(kernel_size >= 1, "sparse: kernel size must be >= 1, got ", kernel_size);
  const int32_t k = static_cast<int32_t>(kernel_size);
  const int32_t lo = (k - 1) / 2;
  std::vector<std::array<int32_t, 3>> out;
  out.reserve(static_cast<size_t>(k * k * k));
  for (int32_t x = 0; x < k; ++x)
    for (int32_t y = 0; y < k; ++y)
      for (int32_t z = 0; z < k; ++z) out.push_back({x - lo, y - lo, z - lo});
  return out;
}

int64_t KernelMap::memory_bytes() const {
  auto bytes = [](const at::Tensor& t) { return t.defined() ? t.numel() * t.element_size() : 0; };
  return bytes(nbr) + bytes(rev);
}

KernelMapPtr build_kernel_map(const CoordinateSet& in, const CoordinateSet& out,
                              int64_t kernel_size, int64_t step, int sign) {
  const auto offsets = kernel_offsets(kernel_size);
  const int64_t K = static_cast<int64_t>(offsets.size());
  auto map = std::make_shared<KernelMap>();
  map->kernel_volume = K;
  map->n_in = in.size();
  map->n_out = out.size();
  const int64_t n_in = map->n_in, n_out = map->n_out;
  map->nbr = at::empty({K, n_out}, at::kInt);
  int32_t* nbr = map->nbr.data_ptr<int32_t>();
  const int64_t s = step * sign;
  const SortedKeys& in_keys = in.sorted;
  const SortedKeys& q = out.sorted;
  // Same set and an odd kernel: offsets k and K-1-k are opposite, so rev[k] = nbr[K-1-k].
  const bool symmetric = in.id == out.id && kernel_size % 2 == 1;
  map->symmetric = symmetric;
  // Per offset an input feeds at most one output, so the rows of one offset never collide: rev
  // is written by the same sweep that finds the pairs.
  if (!symmetric) map->rev = at::full({K, n_in}, -1, at::kInt);
  int32_t* rev = symmetric ? nullptr : map->rev.data_ptr<int32_t>();
  // A transposed map onto a finer set (in.stride = r * step, r > 1): output c can read input
  // c - d * step only when c = d * step (mod in.stride) on every axis, so each offset serves one
  // residue class of the outputs (1/r^3 of them; 8 of the 64 offsets of a kernel-4 growth).
  // The other outputs are skipped without searching.
  const int64_t ratio = sign < 0 && in.stride > step && in.stride % step == 0 ? in.stride / step : 1;
  std::vector<uint8_t> residue;  // per sorted output: its class (x, y, z residues mod ratio)
  std::vector<uint8_t> wanted(static_cast<size_t>(K), 0);
  if (ratio > 1 && ratio <= 6) {
    auto mod = [&](int64_t v) { return ((v % ratio) + ratio) % ratio; };
    residue.resize(static_cast<size_t>(n_out));
    const int32_t* oc = out.coords.data_ptr<int32_t>();
    at::parallel_for(0, n_out, 1 << 14, [&](int64_t b, int64_t e) {
      for (int64_t t = b; t < e; ++t) {
        const int32_t* c = oc + 4 * q.row[t];
        residue[t] = static_cast<uint8_t>((mod(c[1] / step) * ratio + mod(c[2] / step)) * ratio + mod(c[3] / step));
      }
    });
    for (int64_t k = 0; k < K; ++k)
      wanted[k] = static_cast<uint8_t>((mod(offsets[k][0]) * ratio + mod(offsets[k][1])) * ratio + mod(offsets[k][2]));
  }
  const bool by_residue = !residue.empty();
  // Neighbours by merging sorted packed keys instead of hashing: for a fixed offset the packed
  // keys of out + offset are in the same order as those of out (packing is monotone while no
  // field leaves its range, and such queries are skipped), so each offset is one sequential
  // sweep over both sorted sets. Hash lookups cost a cache miss each once the table outgrows
  // the caches (a 1M-voxel map took 1.5x as long per voxel as a 100k one); the sweeps do not.
  // The pair counts are taken in the same pass, so nbr is written once and never reread here.
  std::vector<std::atomic<int64_t>> counts(static_cast<size_t>(K));
  for (auto& c : counts) c.store(0, std::memory_order_relaxed);
  at::parallel_for(0, n_out, 4096, [&](int64_t b, int64_t e) {
    for (int64_t k = 0; k < K; ++k) {
      const int64_t d[3] = {offsets[k][0] * s, offsets[k][1] * s, offsets[k][2] * s};
      const int64_t delta = (d[0] << 32) + (d[1] << 16) + d[2];
      int32_t* row = nbr + k * n_out;
      // First input key that can match a query of this chunk: every in-range target is at least
      // this one (targets grow with the keys; a negative sum only comes from a skipped query).
      const int64_t first = std::max<int64_t>(0, static_cast<int64_t>(q.key[b]) + delta);
      int64_t i = std::lower_bound(in_keys.key.begin(), in_keys.key.end(), static_cast<uint64_t>(first)) -
                  in_keys.key.begin();
      int64_t found = 0;
      for (int64_t t = b; t < e; ++t) {
        const uint64_t key = q.key[t];
        int32_t match = -1;
        if ((!by_residue || residue[t] == wanted[k]) && shift_in_range(key, d)) {
          const uint64_t target = static_cast<uint64_t>(static_cast<int64_t>(key) + delta);
          while (i < n_in && in_keys.key[i] < target) ++i;
          if (i < n_in && in_keys.key[i] == target) match = in_keys.row[i];
        }
        row[q.row[t]] = match;
        if (match >= 0) {
          ++found;
          if (rev != nullptr) rev[k * n_in + match] = q.row[t];
        }
      }
      counts[k].fetch_add(found, std::memory_order_relaxed);
    }
  });
  map->pair_begin.assign(static_cast<size_t>(K + 1), 0);
  for (int64_t k = 0; k < K; ++k) map->pair_begin[k + 1] = map->pair_begin[k] + counts[k].load();
  // The zero offset of a set onto itself maps every row to itself (nothing else can).
  map->identity.assign(static_cast<size_t>(K), false);
  for (int64_t k = 0; k < K; ++k)
    map->identity[k] = in.id == out.id && offsets[k][0] == 0 && offsets[k][1] == 0 && offsets[k][2] == 0;
  return map;
}

CoordinateSetPtr downsample_coordinates(const CoordinateSet& in, int64_t factor) {
  TORCH_CHECK(factor >= 1, "sparse: stride must be >= 1, got ", factor);
  if (factor == 1) return sorted_unique(in.coords, in.stride);
  const int64_t s = in.stride * factor;
  const int64_t n = in.size();
  const int32_t* p = in.coords.data_ptr<int32_t>();
  if (n > 0) {
    // Flooring is monotone: the floored bounds bound the floored coordinates.
    auto [lo, hi] = bounds_of(in);
    for (int a = 1; a < 4; ++a) {
      lo[a] = floor_div(lo[a], s);
      hi[a] = floor_div(hi[a], s);
    }
    auto point = [&](int64_t i, int64_t, int64_t (&u)[4]) {
      u[0] = p[4 * i];
      for (int a = 1; a < 4; ++a) u[a] = floor_div(p[4 * i + a], s);
    };
    if (auto set = lattice_union(n, 1, lo, hi, s, point, [](const int64_t (&)[4]) { return true; })) return set;
  }
  at::Tensor c = at::empty({n, 4}, at::kInt);
  int32_t* q = c.data_ptr<int32_t>();
  at::parallel_for(0, n, 8192, [&](int64_t b, int64_t e) {
    for (int64_t i = b; i < e; ++i) {
      q[4 * i] = p[4 * i];
      for (int a = 1; a < 4; ++a) q[4 * i + a] = static_cast<int32_t>(floor_div(p[4 * i + a], s) * s);
    }
  });
  return sorted_unique(c, s);
}

CoordinateSetPtr expand_coordinates(const CoordinateSet& in, int64_t kernel_size, int64_t factor,
                                    const at::Tensor& region) {
  TORCH_CHECK(factor >= 1 && in.stride % factor == 0, "sparse: transposed stride ", factor,
              " does not divide the tensor stride ", in.stride);
  const bool restricted = region.defined();
  if (restricted)
    TORCH_CHECK(region.dim() == 4 && region.scalar_type() == at::kBool && region.is_contiguous(),
                "sparse: expansion region must be a contiguous bool [B, X, Y, Z] volume, got ",
                region.scalar_type(), " ", region.sizes());
  const bool* cell = restricted ? region.data_ptr<bool>() : nullptr;
  const int64_t RB = restricted ? region.size(0) : 0, RX = restricted ? region.size(1) : 0,
                RY = restricted ? region.size(2) : 0, RZ = restricted ? region.size(3) : 0;
  // Whether the lattice point u (batch, coordinate / s) lies in a true cell of the region.
  auto keep = [&](const int64_t (&u)[4]) {
    if (!restricted) return true;
    if (u[0] >= RB || u[1] < 0 || u[1] >= RX || u[2] < 0 || u[2] >= RY || u[3] < 0 || u[3] >= RZ) return false;
    return cell[((u[0] * RX + u[1]) * RY + u[2]) * RZ + u[3]];
  };
  const int64_t s = in.stride / factor;
  const auto offsets = kernel_offsets(kernel_size);
  const int64_t K = static_cast<int64_t>(offsets.size());
  const int64_t n = in.size();
  const int32_t* p = in.coords.data_ptr<int32_t>();
  const int64_t off_lo = offsets.front()[0], off_hi = offsets.back()[0];
  const auto [lo, hi] = bounds_of(in);
  for (int a = 1; a < 4 && n > 0; ++a)
    TORCH_CHECK(lo[a] + off_lo * s >= kMinCoord && hi[a] + off_hi * s <= kMaxCoord, "sparse: expanded coordinates leave [",
                kMinCoord, ", ", kMaxCoord, "]");
  // Candidate k of input i in lattice units of the output stride s (every input coordinate is a
  // multiple of s).
  auto point = [&](int64_t i, int64_t k, int64_t (&u)[4]) {
    u[0] = p[4 * i];
    for (int a = 0; a < 3; ++a) u[a + 1] = p[4 * i + a + 1] / s + offsets[k][a];
  };
  if (n > 0) {
    std::array<int64_t, 4> ulo = lo, uhi = hi;
    for (int a = 1; a < 4; ++a) {
      ulo[a] = lo[a] / s + off_lo;
      uhi[a] = hi[a] / s + off_hi;
    }
    if (auto set = lattice_union(n, K, ulo, uhi, s, point, keep)) return set;
  }
  // Far-apart voxels: the candidates in the region, deduplicated by hashing.
  std::vector<int32_t> candidates;
  candidates.reserve(static_cast<size_t>(4 * n * K));
  for (int64_t i = 0; i < n; ++i)
    for (int64_t k = 0; k < K; ++k) {
      int64_t u[4];
      point(i, k, u);
      if (!keep(u)) continue;
      for (int a = 0; a < 4; ++a) candidates.push_back(static_cast<int32_t>(a == 0 ? u[0] : u[a] * s));
    }
  // A copy: the set may keep the tensor as its coordinates.
  const at::Tensor c = at::from_blob(candidates.data(), {static_cast<int64_t>(candidates.size() / 4), 4}, at::kInt).clone();
  return sorted_unique(c, s);
}

UnionResult union_coordinates(const CoordinateSet& a, const CoordinateSet& b) {
  TORCH_CHECK(a.stride == b.stride, "sparse: union of tensor strides ", a.stride, " and ",
              b.stride);
  const int64_t na = a.size(), nb = b.size();
  at::Tensor rows_a = at::arange(na, at::kLong);
  at::Tensor rows_b = at::empty({nb}, at::kLong);
  int64_t* rb = rows_b.data_ptr<int64_t>();
  const int32_t* pb = b.coords.data_ptr<int32_t>();
  std::vector<int64_t> extra;
  for (int64_t i = 0; i < nb; ++i) {
    const int32_t r = a.hash().find(pb[4 * i], pb[4 * i + 1], pb[4 * i + 2], pb[4 * i + 3]);
    if (r >= 0) {
      rb[i] = r;
    } else {
      rb[i] = na + static_cast<int64_t>(extra.size());
      extra.push_back(i);
    }
  }
  at::Tensor coords = a.coords;
  if (!extra.empty()) {
    at::Tensor idx = at::from_blob(extra.data(), {static_cast<int64_t>(extra.size())}, at::kLong);
    coords = at::cat({a.coords, b.coords.index_select(0, idx)}, 0);
  }
  return {new_set(coords.contiguous(), a.stride), rows_a, rows_b};
}

}  // namespace p3d::sparse
