// SPDX-License-Identifier: MIT
// Bodies of sparse/conv_kernels.h on Google Highway: this file is compiled once per target
// (hwy/foreach_target.h includes it again for each), into namespaces of the target's name, and
// the functions at the end dispatch every call to the target the CPU runs (HWY_DYNAMIC_DISPATCH).
//
// Tiles: R rows x NV vectors of accumulators, sized to the target's register file (below). Per
// input channel c the NV weight vectors of row c are loaded once and multiplied with the
// broadcast value x[row_r, c] of every tile row r, so each loaded weight feeds R FMAs and each
// broadcast NV FMAs.

// Tiles are arrays of vectors, which the scalable vectors of SVE and RVV cannot be (sizeless
// types): CPUs with SVE run the NEON code. SSSE3 is left out for build and test time: x86-64
// CPUs without SSE4 (before 2008) run the scalar code.
#ifndef HWY_DISABLED_TARGETS
#define HWY_DISABLED_TARGETS \
  (HWY_SSSE3 | HWY_SVE | HWY_SVE2 | HWY_SVE_256 | HWY_SVE2_128 | HWY_RVV)
#endif

#include "sparse/conv_kernels.h"

#include <cstdint>
#include <vector>

#undef HWY_TARGET_INCLUDE
#define HWY_TARGET_INCLUDE "sparse/conv_kernels.cpp"
#include <hwy/foreach_target.h>  // must come before highway.h

#include <hwy/cache_control.h>
#include <hwy/highway.h>

// Loops over the register tile are unrolled completely, so that the accumulators are registers
// (without it GCC keeps the tile in memory and stores it back on every iteration).
#ifndef P3D_UNROLL
#define P3D_UNROLL _Pragma("GCC unroll 32")
#endif

// Everything between HWY_BEFORE_NAMESPACE and HWY_AFTER_NAMESPACE is compiled for the current
// target only. It calls Highway's per-target functions and always-inlined helpers, no C++
// library function: an inline function compiled there with the target's instructions could be
// picked by the linker for code that runs on every CPU.
HWY_BEFORE_NAMESPACE();
namespace p3d::sparse::detail {
namespace HWY_NAMESPACE {
namespace hn = hwy::HWY_NAMESPACE;

// Register budget of the tiles: NV * R accumulators + NV weight vectors + the broadcast.
#if HWY_TARGET == HWY_AVX3 || HWY_TARGET == HWY_AVX3_DL || HWY_TARGET == HWY_NEON
// 32 vector registers: up to 4 vectors per tile row, NV * R <= 24.
constexpr int kMaxVectors = 4;
constexpr int tile_rows(int nv) { return nv == 1 ? 16 : nv == 2 ? 12 : nv == 3 ? 8 : 6; }
#else
// 16 registers (AVX2, SSE4, and the x86 scalar code): 12 accumulators, the 6 x 2 tile of the
// classic AVX2 GEMM micro-kernel for 2 vectors, 12 x 1 below that.
constexpr int kMaxVectors = 2;
constexpr int tile_rows(int nv) { return nv == 1 ? 12 : 6; }
#endif

// Masked loads and stores where the target has real ones (AVX2 vmaskmov, AVX-512 masks).
// Elsewhere Highway emulates them with whole-vector accesses, which would read past the end of
// the last row and write back the neighbouring row's first values (a race with the thread that
// owns that row), so partial vectors go through a buffer there.
#undef P3D_MASKED_TAILS
#if HWY_TARGET == HWY_AVX2 || HWY_TARGET == HWY_AVX3 || HWY_TARGET == HWY_AVX3_DL
#define P3D_MASKED_TAILS 1
#else
#define P3D_MASKED_TAILS 0
#endif

constexpr int64_t min64(int64_t a, int64_t b) { return a < b ? a : b; }

// The first n lanes of p (0 < n <= lanes), zeros after them.
template <class D>
HWY_INLINE hn::Vec<D> load_part(D d, const hn::TFromD<D>* p, int64_t n) {
  constexpr int64_t kLanes = static_cast<int64_t>(hn::MaxLanes(D()));
  if (n == kLanes) return hn::LoadU(d, p);
#if P3D_MASKED_TAILS
  return hn::MaskedLoad(hn::FirstN(d, static_cast<size_t>(n)), d, p);
#else
  HWY_ALIGN hn::TFromD<D> buf[kLanes] = {};
  for (int64_t i = 0; i < n; ++i) buf[i] = p[i];
  return hn::Load(d, buf);
#endif
}

// Stores the first n lanes of v to p (0 < n <= lanes). Plain stores for whole vectors: masked
// ones are slow on some CPUs (AMD Zen 4/5 among them).
template <class D>
HWY_INLINE void store_part(D d, hn::Vec<D> v, hn::TFromD<D>* p, int64_t n) {
  constexpr int64_t kLanes = static_cast<int64_t>(hn::MaxLanes(D()));
  if (n == kLanes) return hn::StoreU(v, d, p);
#if P3D_MASKED_TAILS
  hn::BlendedStore(v, hn::FirstN(d, static_cast<size_t>(n)), d, p);
#else
  HWY_ALIGN hn::TFromD<D> buf[kLanes];
  hn::Store(v, d, buf);
  for (int64_t i = 0; i < n; ++i) p[i] = buf[i];
#endif
}

// Lanes of each of the NV vectors of the column block starting at col0 (the last may be partial).
template <class D, int NV>
HWY_INLINE void lanes_of_block(int64_t c_out, int64_t col0, int64_t (&n)[NV]) {
  constexpr int64_t kLanes = static_cast<int64_t>(hn::MaxLanes(D()));
  P3D_UNROLL
  for (int v = 0; v < NV; ++v) n[v] = min64(kLanes, c_out - col0 - v * kLanes);
}

// Input channels per step of `accumulate`: the weight vectors of CB channels stay in registers
// while every tile row takes its CB products, so a row's pointer (more pointers than general
// registers: they live on the stack) is loaded once per CB channels instead of once per product.
// Budget: NV * R accumulators + CB * NV weights + the broadcast within the register file.
#if HWY_TARGET == HWY_AVX3 || HWY_TARGET == HWY_AVX3_DL || HWY_TARGET == HWY_NEON
constexpr int channel_block(int nv) { return nv == 1 ? 8 : nv == 2 ? 3 : 1; }
#else
constexpr int channel_block(int nv) { return nv == 1 ? 3 : 1; }
#endif

// acc[r][v] += sum_{c in [c0, c0 + CB)} p[r][c] * w[c * ldw + v * lanes] for the R rows p.
template <class D, int R, int NV, int CB>
HWY_INLINE void accumulate_block(const hn::TFromD<D>* const* p, int64_t c0, const hn::TFromD<D>* w,
                                 int64_t ldw, hn::Vec<D> (&acc)[R][NV]) {
  const D d;
  constexpr int64_t kLanes = static_cast<int64_t>(hn::MaxLanes(D()));
  hn::Vec<D> b[CB][NV];
  P3D_UNROLL
  for (int cc = 0; cc < CB; ++cc)
    P3D_UNROLL
    for (int v = 0; v < NV; ++v) b[cc][v] = hn::LoadU(d, w + (c0 + cc) * ldw + v * kLanes);
  P3D_UNROLL
  for (int r = 0; r < R; ++r) {
    const hn::TFromD<D>* row = p[r] + c0;
    P3D_UNROLL
    for (int cc = 0; cc < CB; ++cc) {
      const hn::Vec<D> a = hn::Set(d, row[cc]);
      P3D_UNROLL
      for (int v = 0; v < NV; ++v) acc[r][v] = hn::MulAdd(a, b[cc][v], acc[r][v]);
    }
  }
}

// acc[r][v] += sum_c p[r][c] * w[c * ldw + v * lanes] for the R rows p.
template <class D, int R, int NV>
HWY_INLINE void accumulate(const hn::TFromD<D>* const* p, int64_t c_in, const hn::TFromD<D>* w,
                           int64_t ldw, hn::Vec<D> (&acc)[R][NV]) {
  constexpr int CB = channel_block(NV);
  int64_t c = 0;
  for (; c + CB <= c_in; c += CB) accumulate_block<D, R, NV, CB>(p, c, w, ldw, acc);
  if constexpr (CB > 1)
    for (; c < c_in; ++c) accumulate_block<D, R, NV, 1>(p, c, w, ldw, acc);
}

// rows_gemm for the output columns [col0, col0 + NV * lanes) (partial at c_out).
template <class D, int NV>
void rows_block(const hn::TFromD<D>* src, int64_t c_in, const int32_t* const* table, int64_t K,
                const hn::TFromD<D>* w, int64_t ldw, int64_t c_out, int64_t col0, int64_t j0,
                int64_t j1, const hn::TFromD<D>* zero, hn::TFromD<D>* out) {
  using T = hn::TFromD<D>;
  const D d;
  constexpr int64_t kLanes = static_cast<int64_t>(hn::MaxLanes(D()));
  constexpr int R = tile_rows(NV);
  int64_t n[NV];
  lanes_of_block<D, NV>(c_out, col0, n);
  for (int64_t j = j0; j < j1; j += R) {
    const int64_t rows = min64(R, j1 - j);
    hn::Vec<D> acc[R][NV];
    P3D_UNROLL
    for (int r = 0; r < R; ++r)
      P3D_UNROLL
      for (int v = 0; v < NV; ++v) acc[r][v] = hn::Zero(d);
    for (int64_t k = 0; k < K; ++k) {
      const int32_t* t = table[k] + j;
      // K table rows are read side by side, more streams than the hardware prefetchers follow.
      hwy::Prefetch(t + 4 * R);
      const T* p[R];
      bool any = false;
      P3D_UNROLL
      for (int r = 0; r < R; ++r) {
        const int32_t i = r < rows ? t[r] : -1;
        p[r] = i >= 0 ? src + static_cast<int64_t>(i) * c_in : zero;
        any = any || i >= 0;
      }
      if (any) accumulate<D, R, NV>(p, c_in, w + k * c_in * ldw + col0, ldw, acc);
    }
    for (int64_t r = 0; r < rows; ++r)
      P3D_UNROLL
      for (int v = 0; v < NV; ++v)
        store_part(d, acc[r][v], out + (j + r) * c_out + col0 + v * kLanes, n[v]);
  }
}

// out[dst_idx[t], col0 + ...] += src[src_idx[t]] · w for the n pairs t (destinations distinct).
// kTail: the last of the NV vectors is partial (whole ones are loaded without a mask).
template <class D, int NV, bool kTail>
void pairs_block(const hn::TFromD<D>* src, int64_t c_in, const int32_t* src_idx,
                 const int32_t* dst_idx, int64_t n_pairs, const hn::TFromD<D>* w, int64_t ldw,
                 int64_t c_out, int64_t col0, const hn::TFromD<D>* zero, hn::TFromD<D>* out) {
  using T = hn::TFromD<D>;
  const D d;
  constexpr int64_t kLanes = static_cast<int64_t>(hn::MaxLanes(D()));
  constexpr int R = tile_rows(NV);
  int64_t n[NV];
  lanes_of_block<D, NV>(c_out, col0, n);
  for (int64_t t = 0; t < n_pairs; t += R) {
    const int64_t rows = min64(R, n_pairs - t);
    hn::Vec<D> acc[R][NV];
    P3D_UNROLL
    for (int r = 0; r < R; ++r)
      P3D_UNROLL
      for (int v = 0; v < NV; ++v) acc[r][v] = hn::Zero(d);
    const T* p[R];
    P3D_UNROLL
    for (int r = 0; r < R; ++r)
      p[r] = r < rows ? src + static_cast<int64_t>(src_idx[t + r]) * c_in : zero;
    accumulate<D, R, NV>(p, c_in, w + col0, ldw, acc);
    for (int64_t r = 0; r < rows; ++r) {
      T* o = out + static_cast<int64_t>(dst_idx[t + r]) * c_out + col0;
      P3D_UNROLL
      for (int v = 0; v < NV; ++v) {
        const bool part = kTail && v == NV - 1;
        const hn::Vec<D> old = part ? load_part(d, o + v * kLanes, n[v]) : hn::LoadU(d, o + v * kLanes);
        store_part(d, hn::Add(old, acc[r][v]), o + v * kLanes, part ? n[v] : kLanes);
      }
    }
  }
}

// dw[c0 + rc, col0 + v * lanes ...] += sum_t x[x_idx[t], c0 + rc] g[g_idx[t], col0 + ...].
// kTail as in pairs_block.
template <class D, int RC, int NV, bool kTail>
void weight_grad_block(const hn::TFromD<D>* x, int64_t c_in, const int32_t* x_idx,
                       const hn::TFromD<D>* g, int64_t c_out, const int32_t* g_idx, int64_t n_pairs,
                       int64_t c0, int64_t col0, int64_t ldw, hn::TFromD<D>* dw) {
  using T = hn::TFromD<D>;
  const D d;
  constexpr int64_t kLanes = static_cast<int64_t>(hn::MaxLanes(D()));
  int64_t n[NV];
  lanes_of_block<D, NV>(c_out, col0, n);
  // dw rows are padded to whole vectors: loaded and stored whole.
  hn::Vec<D> acc[RC][NV];
  P3D_UNROLL
  for (int rc = 0; rc < RC; ++rc)
    P3D_UNROLL
    for (int v = 0; v < NV; ++v) acc[rc][v] = hn::LoadU(d, dw + (c0 + rc) * ldw + col0 + v * kLanes);
  for (int64_t t = 0; t < n_pairs; ++t) {
    const T* gr = g + static_cast<int64_t>(g_idx[t]) * c_out + col0;
    const T* xr = x + static_cast<int64_t>(x_idx[t]) * c_in + c0;
    hn::Vec<D> b[NV];
    P3D_UNROLL
    for (int v = 0; v < NV; ++v)
      b[v] = kTail && v == NV - 1 ? load_part(d, gr + v * kLanes, n[v]) : hn::LoadU(d, gr + v * kLanes);
    P3D_UNROLL
    for (int rc = 0; rc < RC; ++rc) {
      const hn::Vec<D> a = hn::Set(d, xr[rc]);
      P3D_UNROLL
      for (int v = 0; v < NV; ++v) acc[rc][v] = hn::MulAdd(a, b[v], acc[rc][v]);
    }
  }
  P3D_UNROLL
  for (int rc = 0; rc < RC; ++rc)
    P3D_UNROLL
    for (int v = 0; v < NV; ++v) hn::StoreU(acc[rc][v], d, dw + (c0 + rc) * ldw + col0 + v * kLanes);
}

// weight_grad_block with the largest tile height RC <= rows (the channel tail of c_in).
template <class D, int NV, int RC>
void weight_grad_rows(const hn::TFromD<D>* x, int64_t c_in, const int32_t* x_idx,
                      const hn::TFromD<D>* g, int64_t c_out, const int32_t* g_idx, int64_t n_pairs,
                      int64_t c0, int64_t rows, int64_t col0, int64_t ldw, hn::TFromD<D>* dw) {
  if constexpr (RC > 1) {
    if (rows < RC)
      return weight_grad_rows<D, NV, RC - 1>(x, c_in, x_idx, g, c_out, g_idx, n_pairs, c0, rows,
                                             col0, ldw, dw);
  }
  constexpr int64_t kLanes = static_cast<int64_t>(hn::MaxLanes(D()));
  if (c_out - col0 < NV * kLanes)
    weight_grad_block<D, RC, NV, true>(x, c_in, x_idx, g, c_out, g_idx, n_pairs, c0, col0, ldw, dw);
  else
    weight_grad_block<D, RC, NV, false>(x, c_in, x_idx, g, c_out, g_idx, n_pairs, c0, col0, ldw, dw);
}

// Vectors of the column block starting at col0.
template <class D>
HWY_INLINE int vectors_at(int64_t c_out, int64_t col0) {
  constexpr int64_t kLanes = static_cast<int64_t>(hn::MaxLanes(D()));
  return static_cast<int>(min64((c_out - col0 + kLanes - 1) / kLanes, kMaxVectors));
}

// The column-block functions for nv vectors (1 <= nv <= kMaxVectors): NV counts down to nv.
template <class D, int NV = kMaxVectors>
void rows_columns(int nv, const hn::TFromD<D>* src, int64_t c_in, const int32_t* const* table,
                  int64_t K, const hn::TFromD<D>* w, int64_t ldw, int64_t c_out, int64_t col0,
                  int64_t j0, int64_t j1, const hn::TFromD<D>* zero, hn::TFromD<D>* out) {
  if constexpr (NV > 1) {
    if (nv < NV)
      return rows_columns<D, NV - 1>(nv, src, c_in, table, K, w, ldw, c_out, col0, j0, j1, zero,
                                     out);
  }
  rows_block<D, NV>(src, c_in, table, K, w, ldw, c_out, col0, j0, j1, zero, out);
}

template <class D, int NV = kMaxVectors>
void pairs_columns(int nv, const hn::TFromD<D>* src, int64_t c_in, const int32_t* src_idx,
                   const int32_t* dst_idx, int64_t n_pairs, const hn::TFromD<D>* w, int64_t ldw,
                   int64_t c_out, int64_t col0, const hn::TFromD<D>* zero, hn::TFromD<D>* out) {
  if constexpr (NV > 1) {
    if (nv < NV)
      return pairs_columns<D, NV - 1>(nv, src, c_in, src_idx, dst_idx, n_pairs, w, ldw, c_out,
                                      col0, zero, out);
  }
  constexpr int64_t kLanes = static_cast<int64_t>(hn::MaxLanes(D()));
  if (c_out - col0 < NV * kLanes)
    pairs_block<D, NV, true>(src, c_in, src_idx, dst_idx, n_pairs, w, ldw, c_out, col0, zero, out);
  else
    pairs_block<D, NV, false>(src, c_in, src_idx, dst_idx, n_pairs, w, ldw, c_out, col0, zero, out);
}

template <class D, int NV = kMaxVectors>
void weight_grad_columns(int nv, const hn::TFromD<D>* x, int64_t c_in, const int32_t* x_idx,
                         const hn::TFromD<D>* g, int64_t c_out, const int32_t* g_idx,
                         int64_t n_pairs, int64_t col0, int64_t ldw, hn::TFromD<D>* dw) {
  if constexpr (NV > 1) {
    if (nv < NV)
      return weight_grad_columns<D, NV - 1>(nv, x, c_in, x_idx, g, c_out, g_idx, n_pairs, col0,
                                            ldw, dw);
  }
  // Channel rows per tile: the register budget of tile_rows.
  constexpr int RC = tile_rows(NV);
  for (int64_t c0 = 0; c0 < c_in; c0 += RC)
    weight_grad_rows<D, NV, RC>(x, c_in, x_idx, g, c_out, g_idx, n_pairs, c0,
                                min64(RC, c_in - c0), col0, ldw, dw);
}

template <class D>
void rows_gemm_impl(const hn::TFromD<D>* src, int64_t c_in, const int32_t* const* table,
                    int64_t K, const hn::TFromD<D>* w, int64_t ldw, int64_t c_out, int64_t j0,
                    int64_t j1, const hn::TFromD<D>* zero, hn::TFromD<D>* out) {
  constexpr int64_t kLanes = static_cast<int64_t>(hn::MaxLanes(D()));
  // Row chunks so that the column blocks of one chunk reuse the same input rows from cache.
  constexpr int64_t kChunk = 1024;
  for (int64_t a = j0; a < j1; a += kChunk) {
    const int64_t b = min64(j1, a + kChunk);
    for (int64_t col0 = 0; col0 < c_out; col0 += kMaxVectors * kLanes)
      rows_columns<D>(vectors_at<D>(c_out, col0), src, c_in, table, K, w, ldw, c_out, col0, a, b,
                      zero, out);
  }
}

// rows_dot: R rows at a time, one accumulator vector per row over the input channels, reduced
// once at the end; the channel tail through masked loads.
template <class D>
void rows_dot_impl(const hn::TFromD<D>* src, int64_t c_in, const int32_t* const* table, int64_t K,
                   const hn::TFromD<D>* w, int64_t j0, int64_t j1, const hn::TFromD<D>* zero,
                   hn::TFromD<D>* out) {
  using T = hn::TFromD<D>;
  const D d;
  constexpr int64_t kLanes = static_cast<int64_t>(hn::MaxLanes(D()));
  constexpr int R = 8;
  const int64_t whole = c_in / kLanes * kLanes, tail = c_in - whole;
  for (int64_t j = j0; j < j1; j += R) {
    const int64_t rows = min64(R, j1 - j);
    hn::Vec<D> acc[R];
    P3D_UNROLL
    for (int r = 0; r < R; ++r) acc[r] = hn::Zero(d);
    for (int64_t k = 0; k < K; ++k) {
      const int32_t* t = table[k] + j;
      const T* p[R];
      P3D_UNROLL
      for (int r = 0; r < R; ++r) {
        const int32_t i = r < rows ? t[r] : -1;
        p[r] = i >= 0 ? src + static_cast<int64_t>(i) * c_in : zero;
      }
      const T* wk = w + k * c_in;
      for (int64_t c = 0; c < whole; c += kLanes) {
        const hn::Vec<D> b = hn::LoadU(d, wk + c);
        P3D_UNROLL
        for (int r = 0; r < R; ++r) acc[r] = hn::MulAdd(hn::LoadU(d, p[r] + c), b, acc[r]);
      }
      if (tail > 0) {
        const hn::Vec<D> b = load_part(d, wk + whole, tail);
        P3D_UNROLL
        for (int r = 0; r < R; ++r) acc[r] = hn::MulAdd(load_part(d, p[r] + whole, tail), b, acc[r]);
      }
    }
    for (int64_t r = 0; r < rows; ++r) out[j + r] = hn::GetLane(hn::SumOfLanes(d, acc[r]));
  }
}

// Rows of the block [a, b) that have a neighbour through offset k, and those neighbours.
HWY_INLINE int64_t compact(const int32_t* table_k, int64_t a, int64_t b, int32_t* src_rows,
                           int32_t* dst_rows) {
  int64_t n = 0;
  for (int64_t j = a; j < b; ++j) {
    const int32_t i = table_k[j];
    src_rows[n] = i;
    dst_rows[n] = static_cast<int32_t>(j);
    n += i >= 0;
  }
  return n;
}

// Rows per block of the blocked kernels: the block's output (or gradient) rows and the input
// rows they read stay in L2 across the K offsets.
constexpr int64_t kBlock = 256;

template <class D>
void blocked_gemm_impl(const hn::TFromD<D>* src, int64_t c_in, const int32_t* const* table,
                       int64_t K, const hn::TFromD<D>* w, int64_t ldw, int64_t c_out, int64_t j0,
                       int64_t j1, const hn::TFromD<D>* zero, hn::TFromD<D>* out) {
  constexpr int64_t kLanes = static_cast<int64_t>(hn::MaxLanes(D()));
  int32_t src_rows[kBlock], dst_rows[kBlock];
  for (int64_t a = j0; a < j1; a += kBlock) {
    const int64_t b = min64(j1, a + kBlock);
    for (int64_t e = a * c_out; e < b * c_out; ++e) out[e] = 0;
    for (int64_t k = 0; k < K; ++k) {
      const int64_t n = compact(table[k], a, b, src_rows, dst_rows);
      if (n == 0) continue;
      for (int64_t col0 = 0; col0 < c_out; col0 += kMaxVectors * kLanes)
        pairs_columns<D>(vectors_at<D>(c_out, col0), src, c_in, src_rows, dst_rows, n,
                         w + k * c_in * ldw, ldw, c_out, col0, zero, out);
    }
  }
}

template <class D>
void blocked_weight_grad_impl(const hn::TFromD<D>* x, int64_t c_in, const int32_t* const* table,
                              int64_t K, const hn::TFromD<D>* g, int64_t c_out, int64_t j0,
                              int64_t j1, int64_t ldw, hn::TFromD<D>* dw) {
  constexpr int64_t kLanes = static_cast<int64_t>(hn::MaxLanes(D()));
  int32_t x_rows[kBlock], g_rows[kBlock];
  for (int64_t a = j0; a < j1; a += kBlock) {
    const int64_t b = min64(j1, a + kBlock);
    for (int64_t k = 0; k < K; ++k) {
      const int64_t n = compact(table[k], a, b, x_rows, g_rows);
      if (n == 0) continue;
      for (int64_t col0 = 0; col0 < c_out; col0 += kMaxVectors * kLanes)
        weight_grad_columns<D>(vectors_at<D>(c_out, col0), x, c_in, x_rows, g, c_out, g_rows, n,
                               col0, ldw, dw + k * c_in * ldw);
    }
  }
}

// The per-target entry points (HWY_EXPORT takes one function per name: no overloads).
using F32 = hn::ScalableTag<float>;
using F64 = hn::ScalableTag<double>;

void rows_gemm_f32(const float* src, int64_t c_in, const int32_t* const* table, int64_t K,
                   const float* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1,
                   const float* zero, float* out) {
  rows_gemm_impl<F32>(src, c_in, table, K, w, ldw, c_out, j0, j1, zero, out);
}
void rows_gemm_f64(const double* src, int64_t c_in, const int32_t* const* table, int64_t K,
                   const double* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1,
                   const double* zero, double* out) {
  rows_gemm_impl<F64>(src, c_in, table, K, w, ldw, c_out, j0, j1, zero, out);
}
void rows_dot_f32(const float* src, int64_t c_in, const int32_t* const* table, int64_t K,
                  const float* w, int64_t j0, int64_t j1, const float* zero, float* out) {
  rows_dot_impl<F32>(src, c_in, table, K, w, j0, j1, zero, out);
}
void rows_dot_f64(const double* src, int64_t c_in, const int32_t* const* table, int64_t K,
                  const double* w, int64_t j0, int64_t j1, const double* zero, double* out) {
  rows_dot_impl<F64>(src, c_in, table, K, w, j0, j1, zero, out);
}
void blocked_gemm_f32(const float* src, int64_t c_in, const int32_t* const* table, int64_t K,
                      const float* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1,
                      const float* zero, float* out) {
  blocked_gemm_impl<F32>(src, c_in, table, K, w, ldw, c_out, j0, j1, zero, out);
}
void blocked_gemm_f64(const double* src, int64_t c_in, const int32_t* const* table, int64_t K,
                      const double* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1,
                      const double* zero, double* out) {
  blocked_gemm_impl<F64>(src, c_in, table, K, w, ldw, c_out, j0, j1, zero, out);
}
void blocked_weight_grad_f32(const float* x, int64_t c_in, const int32_t* const* table,
                             int64_t K, const float* g, int64_t c_out, int64_t j0, int64_t j1,
                             int64_t ldw, float* dw) {
  blocked_weight_grad_impl<F32>(x, c_in, table, K, g, c_out, j0, j1, ldw, dw);
}
void blocked_weight_grad_f64(const double* x, int64_t c_in, const int32_t* const* table,
                             int64_t K, const double* g, int64_t c_out, int64_t j0, int64_t j1,
                             int64_t ldw, double* dw) {
  blocked_weight_grad_impl<F64>(x, c_in, table, K, g, c_out, j0, j1, ldw, dw);
}

// y[0, n) += a * x[0, n): RoIAlign's bilinear taps over a pixel's channels (model2d). Vectors
// while a whole one fits, then the scalar tail; multiply-add per element, in order.
void axpy_f32(float* y, const float* x, float a, int64_t n) {
  const F32 d;
  const int64_t N = static_cast<int64_t>(hn::Lanes(d));
  const auto va = hn::Set(d, a);
  int64_t i = 0;
  for (; i + N <= n; i += N) hn::StoreU(hn::MulAdd(va, hn::LoadU(d, x + i), hn::LoadU(d, y + i)), d, y + i);
  for (; i < n; ++i) y[i] += a * x[i];
}

// The target this copy was compiled for: what dispatched_kernel_target() reports.
int64_t compiled_target() { return HWY_TARGET; }

}  // namespace HWY_NAMESPACE
}  // namespace p3d::sparse::detail
HWY_AFTER_NAMESPACE();

#if HWY_ONCE

namespace p3d::sparse::detail {

HWY_EXPORT(rows_gemm_f32);
HWY_EXPORT(rows_gemm_f64);
HWY_EXPORT(rows_dot_f32);
HWY_EXPORT(rows_dot_f64);
HWY_EXPORT(blocked_gemm_f32);
HWY_EXPORT(blocked_gemm_f64);
HWY_EXPORT(blocked_weight_grad_f32);
HWY_EXPORT(blocked_weight_grad_f64);
HWY_EXPORT(compiled_target);
HWY_EXPORT(axpy_f32);

void rows_gemm(const float* src, int64_t c_in, const int32_t* const* table, int64_t K,
               const float* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1, const float* zero,
               float* out) {
  HWY_DYNAMIC_DISPATCH(rows_gemm_f32)(src, c_in, table, K, w, ldw, c_out, j0, j1, zero, out);
}
void rows_gemm(const double* src, int64_t c_in, const int32_t* const* table, int64_t K,
               const double* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1,
               const double* zero, double* out) {
  HWY_DYNAMIC_DISPATCH(rows_gemm_f64)(src, c_in, table, K, w, ldw, c_out, j0, j1, zero, out);
}
void rows_dot(const float* src, int64_t c_in, const int32_t* const* table, int64_t K,
              const float* w, int64_t j0, int64_t j1, const float* zero, float* out) {
  HWY_DYNAMIC_DISPATCH(rows_dot_f32)(src, c_in, table, K, w, j0, j1, zero, out);
}
void rows_dot(const double* src, int64_t c_in, const int32_t* const* table, int64_t K,
              const double* w, int64_t j0, int64_t j1, const double* zero, double* out) {
  HWY_DYNAMIC_DISPATCH(rows_dot_f64)(src, c_in, table, K, w, j0, j1, zero, out);
}
void blocked_gemm(const float* src, int64_t c_in, const int32_t* const* table, int64_t K,
                  const float* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1,
                  const float* zero, float* out) {
  HWY_DYNAMIC_DISPATCH(blocked_gemm_f32)(src, c_in, table, K, w, ldw, c_out, j0, j1, zero, out);
}
void blocked_gemm(const double* src, int64_t c_in, const int32_t* const* table, int64_t K,
                  const double* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1,
                  const double* zero, double* out) {
  HWY_DYNAMIC_DISPATCH(blocked_gemm_f64)(src, c_in, table, K, w, ldw, c_out, j0, j1, zero, out);
}
void blocked_weight_grad(const float* x, int64_t c_in, const int32_t* const* table, int64_t K,
                         const float* g, int64_t c_out, int64_t j0, int64_t j1, int64_t ldw,
                         float* dw) {
  HWY_DYNAMIC_DISPATCH(blocked_weight_grad_f32)(x, c_in, table, K, g, c_out, j0, j1, ldw, dw);
}
void blocked_weight_grad(const double* x, int64_t c_in, const int32_t* const* table, int64_t K,
                         const double* g, int64_t c_out, int64_t j0, int64_t j1, int64_t ldw,
                         double* dw) {
  HWY_DYNAMIC_DISPATCH(blocked_weight_grad_f64)(x, c_in, table, K, g, c_out, j0, j1, ldw, dw);
}

namespace {

const char* target_name(int64_t bit) {
  switch (bit) {
    case HWY_AVX3_DL: return "avx512_dl";
    case HWY_AVX3: return "avx512";
    case HWY_AVX2: return "avx2";
    case HWY_SSE4: return "sse4";
    case HWY_SSSE3: return "ssse3";
    case HWY_NEON: return "neon";
    case HWY_EMU128: return "emu128";
    case HWY_SCALAR: return "scalar";
    default: return hwy::TargetName(bit);  // a target of another architecture
  }
}

// What the CPU supports, read before any restriction (which replaces SupportedTargets()).
int64_t cpu_targets() {
  static const int64_t targets = hwy::SupportedTargets();
  return targets;
}

}  // namespace

std::vector<KernelTarget> kernel_targets() {
  std::vector<KernelTarget> out;
  // Lower bits are the better targets; the fallback (HWY_SCALAR or HWY_EMU128) is the highest.
  for (int64_t left = cpu_targets() & HWY_TARGETS; left != 0; left &= left - 1) {
    const int64_t bit = left & -left;
    out.push_back({bit, target_name(bit)});
  }
  return out;
}

void restrict_kernel_target(int64_t bit) {
  cpu_targets();
  // The next dispatched call re-reads SupportedTargets(), which returns `bit` from now on
  // (0: the CPU's own set again).
  hwy::SetSupportedTargetsForTest(bit);
}

AxpyF32 axpy_f32_kernel() {
  // The first call after start or after a restriction goes through Highway's chooser, which
  // fixes the table entry the pointer is then read from.
  float y = 0;
  const float x = 0;
  HWY_DYNAMIC_DISPATCH(axpy_f32)(&y, &x, 0.0f, 1);
  return &HWY_DYNAMIC_DISPATCH(axpy_f32);
}

KernelTarget dispatched_kernel_target() {
  const int64_t bit = HWY_DYNAMIC_DISPATCH(compiled_target)();
  return {bit, target_name(bit)};
}

}  // namespace p3d::sparse::detail

#endif  // HWY_ONCE
