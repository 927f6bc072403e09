// SPDX-License-Identifier: MIT
#include "sparse/coordinate_map.h"

#include <ATen/Parallel.h>

#include <algorithm>

namespace p3d::sparse {

namespace {

std::atomic<int64_t> g_next_id{1};

int64_t floor_div(int64_t a, int64_t b) { return a >= 0 ? a / b : -((-a + b - 1) / b); }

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

std::shared_ptr<CoordinateSet> new_set(at::Tensor coords_int32, int64_t stride) {
  auto set = std::make_shared<CoordinateSet>();
  set->coords = std::move(coords_int32);
  set->stride = stride;
  set->id = g_next_id.fetch_add(1);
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
    set->hash.build(p, n);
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
  auto set = new_set(uc, stride);
  set->hash.build(u, m);
  return {set, inverse};
}

}  // namespace

int64_t CoordHash::build(const int32_t* coords, int64_t n) {
  capacity_ = 16;
  while (capacity_ < static_cast<uint64_t>(2 * n)) capacity_ <<= 1;
  mask_ = capacity_ - 1;
  keys_.reset(new std::atomic<uint64_t>[capacity_]);
  vals_.reset(new std::atomic<int32_t>[capacity_]);
  TORCH_CHECK(n < (int64_t{1} << 31), "sparse: too many coordinates for int32 rows: ", n);
  at::parallel_for(0, static_cast<int64_t>(capacity_), 1 << 16, [&](int64_t b, int64_t e) {
    for (int64_t s = b; s < e; ++s) {
      keys_[s].store(kEmpty, std::memory_order_relaxed);
      vals_[s].store(INT32_MAX, std::memory_order_relaxed);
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
        uint64_t cur = keys_[slot].load(std::memory_order_relaxed);
        if (cur == kEmpty) {
          if (keys_[slot].compare_exchange_strong(cur, key)) {
            ++local;
            cur = key;
          }
        }
        if (cur == key) {
          int32_t v = vals_[slot].load(std::memory_order_relaxed);
          const int32_t row = static_cast<int32_t>(i);
          while (row < v && !vals_[slot].compare_exchange_weak(v, row)) {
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
  at::Tensor c = checked_coords(coords, stride);
  auto set = new_set(c, stride);
  const int64_t distinct = set->hash.build(c.data_ptr<int32_t>(), c.size(0));
  TORCH_CHECK(distinct == c.size(0), "sparse: coordinates are not unique (", c.size(0),
              " rows, ", distinct, " distinct); construct with a quantization mode instead");
  return set;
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
  return bytes(nbr) + bytes(rev) + bytes(in_idx) + bytes(out_idx);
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
  const int32_t* oc = out.coords.data_ptr<int32_t>();
  const int64_t s = step * sign;
  // Same set and an odd kernel: offsets k and K-1-k are opposite, so nbr[k, j] = i implies
  // nbr[K-1-k, i] = j and the centre is the identity; only the first half needs hash lookups.
  const bool symmetric = in.id == out.id && kernel_size % 2 == 1;
  const int64_t looked_up = symmetric ? K / 2 : K;
  at::parallel_for(0, n_out, 2048, [&](int64_t b, int64_t e) {
    for (int64_t j = b; j < e; ++j) {
      const int32_t* c = oc + 4 * j;
      for (int64_t k = 0; k < looked_up; ++k) {
        const auto& o = offsets[k];
        nbr[k * n_out + j] = in.hash.find(c[0], c[1] + o[0] * s, c[2] + o[1] * s, c[3] + o[2] * s);
      }
    }
  });
  if (symmetric) {
    const int64_t centre = K / 2;
    int32_t* mirror = nbr + (centre + 1) * n_out;
    std::fill(mirror, mirror + (K - centre - 1) * n_out, -1);
    for (int64_t j = 0; j < n_out; ++j) nbr[centre * n_out + j] = static_cast<int32_t>(j);
    for (int64_t k = 0; k < centre; ++k)
      at::parallel_for(0, n_out, 4096, [&](int64_t b, int64_t e) {
        for (int64_t j = b; j < e; ++j) {
          const int32_t i = nbr[k * n_out + j];
          if (i >= 0) nbr[(K - 1 - k) * n_out + i] = static_cast<int32_t>(j);
        }
      });
  }
  std::vector<int64_t> counts(static_cast<size_t>(K), 0);
  std::vector<char> ident(static_cast<size_t>(K), 0);
  at::parallel_for(0, K, 1, [&](int64_t b, int64_t e) {
    for (int64_t k = b; k < e; ++k) {
      int64_t c = 0;
      bool id = n_in == n_out;
      for (int64_t j = 0; j < n_out; ++j) {
        const int32_t v = nbr[k * n_out + j];
        c += v >= 0;
        id = id && v == j;
      }
      counts[k] = c;
      ident[k] = id;
    }
  });
  map->pair_begin.assign(static_cast<size_t>(K + 1), 0);
  for (int64_t k = 0; k < K; ++k) map->pair_begin[k + 1] = map->pair_begin[k] + counts[k];
  map->identity.assign(ident.begin(), ident.end());
  const int64_t P = map->pair_begin.back();
  map->in_idx = at::empty({P}, at::kInt);
  map->out_idx = at::empty({P}, at::kInt);
  // In the symmetric case rev[k] = nbr[K-1-k]: copied instead of scattered below.
  const bool symmetric_rev = symmetric;
  map->rev = symmetric_rev ? map->nbr.flip(0).contiguous() : at::full({K, n_in}, -1, at::kInt);
  int32_t* ii = map->in_idx.data_ptr<int32_t>();
  int32_t* oi = map->out_idx.data_ptr<int32_t>();
  int32_t* rev = map->rev.data_ptr<int32_t>();
  at::parallel_for(0, K, 1, [&](int64_t b, int64_t e) {
    for (int64_t k = b; k < e; ++k) {
      int64_t t = map->pair_begin[k];
      for (int64_t j = 0; j < n_out; ++j) {
        const int32_t v = nbr[k * n_out + j];
        if (v < 0) continue;
        ii[t] = v;
        oi[t] = static_cast<int32_t>(j);
        if (!symmetric_rev) rev[k * n_in + v] = static_cast<int32_t>(j);
        ++t;
      }
    }
  });
  return map;
}

CoordinateSetPtr downsample_coordinates(const CoordinateSet& in, int64_t factor) {
  TORCH_CHECK(factor >= 1, "sparse: stride must be >= 1, got ", factor);
  if (factor == 1) return dedup_checked(in.coords, in.stride).set;
  const int64_t s = in.stride * factor;
  const int64_t n = in.size();
  at::Tensor c = at::empty({n, 4}, at::kInt);
  const int32_t* p = in.coords.data_ptr<int32_t>();
  int32_t* q = c.data_ptr<int32_t>();
  at::parallel_for(0, n, 8192, [&](int64_t b, int64_t e) {
    for (int64_t i = b; i < e; ++i) {
      q[4 * i] = p[4 * i];
      for (int a = 1; a < 4; ++a) q[4 * i + a] = static_cast<int32_t>(floor_div(p[4 * i + a], s) * s);
    }
  });
  return dedup_checked(c, s).set;
}

CoordinateSetPtr expand_coordinates(const CoordinateSet& in, int64_t kernel_size, int64_t factor) {
  TORCH_CHECK(factor >= 1 && in.stride % factor == 0, "sparse: transposed stride ", factor,
              " does not divide the tensor stride ", in.stride);
  const int64_t s = in.stride / factor;
  const auto offsets = kernel_offsets(kernel_size);
  const int64_t K = static_cast<int64_t>(offsets.size());
  const int64_t n = in.size();
  at::Tensor c = at::empty({n * K, 4}, at::kInt);
  const int32_t* p = in.coords.data_ptr<int32_t>();
  int32_t* q = c.data_ptr<int32_t>();
  bool in_range = true;
  for (int64_t i = 0; i < n; ++i)
    for (int a = 1; a < 4; ++a) {
      const int64_t lo = p[4 * i + a] + offsets.front()[0] * s;
      const int64_t hi = p[4 * i + a] + offsets.back()[0] * s;
      in_range = in_range && lo >= kMinCoord && hi <= kMaxCoord;
    }
  TORCH_CHECK(in_range, "sparse: expanded coordinates leave [", kMinCoord, ", ", kMaxCoord, "]");
  at::parallel_for(0, n, 2048, [&](int64_t b, int64_t e) {
    for (int64_t i = b; i < e; ++i)
      for (int64_t k = 0; k < K; ++k) {
        int32_t* r = q + 4 * (i * K + k);
        r[0] = p[4 * i];
        for (int a = 0; a < 3; ++a) r[a + 1] = static_cast<int32_t>(p[4 * i + a + 1] + offsets[k][a] * s);
      }
  });
  return dedup_checked(c, s).set;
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
    const int32_t r = a.hash.find(pb[4 * i], pb[4 * i + 1], pb[4 * i + 2], pb[4 * i + 3]);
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
  auto set = new_set(coords.contiguous(), a.stride);
  set->hash.build(set->coords.data_ptr<int32_t>(), set->size());
  return {set, rows_a, rows_b};
}

}  // namespace p3d::sparse
