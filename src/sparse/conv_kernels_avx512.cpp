// SPDX-License-Identifier: MIT
// AVX-512 bodies of sparse/conv_kernels.h. Built with -mavx512f on x86-64 (CMakeLists.txt) and
// only called after avx512_conv_available(); no C++ library header is included (conv_kernels.h).
//
// Tiles: R rows x NV vectors of accumulators (NV * R <= 24 of the 32 vector registers, the rest
// for the weight vectors and the broadcast). Per input channel c the NV weight vectors of row c
// are loaded once and multiplied with the broadcast value x[row_r, c] of every tile row r, so
// each loaded weight feeds R FMAs and each broadcast NV FMAs.
#include "sparse/conv_kernels.h"

#if defined(__AVX512F__)

#include <immintrin.h>

namespace p3d::sparse::detail {
namespace {

struct F32 {
  using T = float;
  using V = __m512;
  using M = __mmask16;
  static constexpr int64_t kLanes = 16;
  static V zero() { return _mm512_setzero_ps(); }
  static V load(const T* p) { return _mm512_loadu_ps(p); }
  static V load(const T* p, M m) { return _mm512_maskz_loadu_ps(m, p); }
  static void store(T* p, V v) { _mm512_storeu_ps(p, v); }
  static void store(T* p, V v, M m) { _mm512_mask_storeu_ps(p, m, v); }
  static V set1(T a) { return _mm512_set1_ps(a); }
  static V fma(V a, V b, V c) { return _mm512_fmadd_ps(a, b, c); }
  static V add(V a, V b) { return _mm512_add_ps(a, b); }
  static M mask(int64_t n) { return n <= 0 ? M(0) : n >= kLanes ? M(0xFFFF) : M((1u << n) - 1); }
};

struct F64 {
  using T = double;
  using V = __m512d;
  using M = __mmask8;
  static constexpr int64_t kLanes = 8;
  static V zero() { return _mm512_setzero_pd(); }
  static V load(const T* p) { return _mm512_loadu_pd(p); }
  static V load(const T* p, M m) { return _mm512_maskz_loadu_pd(m, p); }
  static void store(T* p, V v) { _mm512_storeu_pd(p, v); }
  static void store(T* p, V v, M m) { _mm512_mask_storeu_pd(p, m, v); }
  static V set1(T a) { return _mm512_set1_pd(a); }
  static V fma(V a, V b, V c) { return _mm512_fmadd_pd(a, b, c); }
  static V add(V a, V b) { return _mm512_add_pd(a, b); }
  static M mask(int64_t n) { return n <= 0 ? M(0) : n >= kLanes ? M(0xFF) : M((1u << n) - 1); }
};

constexpr int64_t min64(int64_t a, int64_t b) { return a < b ? a : b; }

// Loops over the register tile are unrolled completely, so that the accumulators are registers
// (without it GCC keeps the tile in memory and stores it back on every iteration).
#define P3D_UNROLL _Pragma("GCC unroll 32")

// Masked stores are slow on some CPUs (AMD Zen 4/5 among them): whole vectors use plain ones.
template <class S>
inline void store_part(typename S::T* p, typename S::V v, typename S::M m, bool whole) {
  if (whole)
    S::store(p, v);
  else
    S::store(p, v, m);
}
template <class S>
inline typename S::V load_part(const typename S::T* p, typename S::M m, bool whole) {
  return whole ? S::load(p) : S::load(p, m);
}

// Most vectors per tile row; wider outputs are done in column blocks of this many vectors.
constexpr int kMaxVectors = 4;
// Tile rows for NV vectors per row.
constexpr int tile_rows(int nv) { return nv == 1 ? 16 : nv == 2 ? 12 : nv == 3 ? 8 : 6; }

// acc[r][v] += sum_c p[r][c] * w[c * ldw + v * lanes] for the R rows p.
template <class S, int R, int NV>
inline void accumulate(const typename S::T* const* p, int64_t c_in, const typename S::T* w,
                       int64_t ldw, typename S::V (&acc)[R][NV]) {
  for (int64_t c = 0; c < c_in; ++c) {
    typename S::V b[NV];
    P3D_UNROLL
    for (int v = 0; v < NV; ++v) b[v] = S::load(w + c * ldw + v * S::kLanes);
    P3D_UNROLL
    for (int r = 0; r < R; ++r) {
      const typename S::V a = S::set1(p[r][c]);
      P3D_UNROLL
      for (int v = 0; v < NV; ++v) acc[r][v] = S::fma(a, b[v], acc[r][v]);
    }
  }
}

// rows_gemm for the output columns [col0, col0 + NV * lanes) (masked at c_out).
template <class S, int NV>
void rows_block(const typename S::T* src, int64_t c_in, const int32_t* const* table,
                int64_t K, const typename S::T* w, int64_t ldw, int64_t c_out, int64_t col0,
                int64_t j0, int64_t j1, const typename S::T* zero, typename S::T* out) {
  using T = typename S::T;
  using V = typename S::V;
  constexpr int R = tile_rows(NV);
  typename S::M m[NV];
  bool whole[NV];
  P3D_UNROLL
  for (int v = 0; v < NV; ++v) {
    m[v] = S::mask(c_out - col0 - v * S::kLanes);
    whole[v] = c_out - col0 - v * S::kLanes >= S::kLanes;
  }
  for (int64_t j = j0; j < j1; j += R) {
    const int64_t rows = min64(R, j1 - j);
    V acc[R][NV];
    P3D_UNROLL
    for (int r = 0; r < R; ++r)
      P3D_UNROLL
      for (int v = 0; v < NV; ++v) acc[r][v] = S::zero();
    for (int64_t k = 0; k < K; ++k) {
      const int32_t* t = table[k] + j;
      // K table rows are read side by side, more streams than the hardware prefetchers follow.
      _mm_prefetch(reinterpret_cast<const char*>(t + 4 * R), _MM_HINT_T0);
      const T* p[R];
      bool any = false;
      P3D_UNROLL
      for (int r = 0; r < R; ++r) {
        const int32_t i = r < rows ? t[r] : -1;
        p[r] = i >= 0 ? src + static_cast<int64_t>(i) * c_in : zero;
        any = any || i >= 0;
      }
      if (any) accumulate<S, R, NV>(p, c_in, w + k * c_in * ldw + col0, ldw, acc);
    }
    for (int64_t r = 0; r < rows; ++r)
      P3D_UNROLL
      for (int v = 0; v < NV; ++v)
        store_part<S>(out + (j + r) * c_out + col0 + v * S::kLanes, acc[r][v], m[v], whole[v]);
  }
}

template <class S, int NV>
void pairs_block(const typename S::T* src, int64_t c_in, const int32_t* src_idx,
                 const int32_t* dst_idx, int64_t n, const typename S::T* w, int64_t ldw,
                 int64_t c_out, int64_t col0, const typename S::T* zero, typename S::T* out) {
  using T = typename S::T;
  using V = typename S::V;
  constexpr int R = tile_rows(NV);
  typename S::M m[NV];
  bool whole[NV];
  P3D_UNROLL
  for (int v = 0; v < NV; ++v) {
    m[v] = S::mask(c_out - col0 - v * S::kLanes);
    whole[v] = c_out - col0 - v * S::kLanes >= S::kLanes;
  }
  for (int64_t t = 0; t < n; t += R) {
    const int64_t rows = min64(R, n - t);
    V acc[R][NV];
    P3D_UNROLL
    for (int r = 0; r < R; ++r)
      P3D_UNROLL
      for (int v = 0; v < NV; ++v) acc[r][v] = S::zero();
    const T* p[R];
    P3D_UNROLL
    for (int r = 0; r < R; ++r) p[r] = r < rows ? src + static_cast<int64_t>(src_idx[t + r]) * c_in : zero;
    accumulate<S, R, NV>(p, c_in, w + col0, ldw, acc);
    for (int64_t r = 0; r < rows; ++r) {
      T* o = out + static_cast<int64_t>(dst_idx[t + r]) * c_out + col0;
      P3D_UNROLL
      for (int v = 0; v < NV; ++v)
        store_part<S>(o + v * S::kLanes, S::add(load_part<S>(o + v * S::kLanes, m[v], whole[v]), acc[r][v]),
                      m[v], whole[v]);
    }
  }
}

// dw[c0 + rc, col0 + v * lanes ...] += sum_t x[x_idx[t], c0 + rc] g[g_idx[t], col0 + ...].
template <class S, int RC, int NV>
void weight_grad_block(const typename S::T* x, int64_t c_in, const int32_t* x_idx,
                       const typename S::T* g, int64_t c_out, const int32_t* g_idx, int64_t n,
                       int64_t c0, int64_t col0, int64_t ldw, typename S::T* dw) {
  using T = typename S::T;
  using V = typename S::V;
  typename S::M m[NV];
  bool whole[NV];
  P3D_UNROLL
  for (int v = 0; v < NV; ++v) {
    m[v] = S::mask(c_out - col0 - v * S::kLanes);
    whole[v] = c_out - col0 - v * S::kLanes >= S::kLanes;
  }
  V acc[RC][NV];
  P3D_UNROLL
  for (int rc = 0; rc < RC; ++rc)
    P3D_UNROLL
    for (int v = 0; v < NV; ++v) acc[rc][v] = S::load(dw + (c0 + rc) * ldw + col0 + v * S::kLanes);
  for (int64_t t = 0; t < n; ++t) {
    const T* gr = g + static_cast<int64_t>(g_idx[t]) * c_out + col0;
    const T* xr = x + static_cast<int64_t>(x_idx[t]) * c_in + c0;
    V b[NV];
    P3D_UNROLL
    for (int v = 0; v < NV; ++v) b[v] = load_part<S>(gr + v * S::kLanes, m[v], whole[v]);
    P3D_UNROLL
    for (int rc = 0; rc < RC; ++rc) {
      const V a = S::set1(xr[rc]);
      P3D_UNROLL
      for (int v = 0; v < NV; ++v) acc[rc][v] = S::fma(a, b[v], acc[rc][v]);
    }
  }
  P3D_UNROLL
  for (int rc = 0; rc < RC; ++rc)
    P3D_UNROLL
    for (int v = 0; v < NV; ++v) S::store(dw + (c0 + rc) * ldw + col0 + v * S::kLanes, acc[rc][v]);
}

// Channel rows per weight-gradient tile for NV vectors (the register budget of tile_rows).
constexpr int grad_rows(int nv) { return tile_rows(nv); }

template <class S, int NV, int RC>
void weight_grad_rows(const typename S::T* x, int64_t c_in, const int32_t* x_idx,
                      const typename S::T* g, int64_t c_out, const int32_t* g_idx, int64_t n,
                      int64_t c0, int64_t rows, int64_t col0, int64_t ldw, typename S::T* dw) {
  if constexpr (RC > 1) {
    if (rows < RC)
      return weight_grad_rows<S, NV, RC - 1>(x, c_in, x_idx, g, c_out, g_idx, n, c0, rows, col0, ldw, dw);
  }
  weight_grad_block<S, RC, NV>(x, c_in, x_idx, g, c_out, g_idx, n, c0, col0, ldw, dw);
}

// Vectors of the column block starting at col0.
template <class S>
int vectors_at(int64_t c_out, int64_t col0) {
  const int64_t left = (c_out - col0 + S::kLanes - 1) / S::kLanes;
  return static_cast<int>(min64(left, kMaxVectors));
}

template <class S>
void rows_gemm_impl(const typename S::T* src, int64_t c_in, const int32_t* const* table,
                    int64_t K, const typename S::T* w, int64_t ldw, int64_t c_out, int64_t j0,
                    int64_t j1, const typename S::T* zero, typename S::T* out) {
  // Row chunks so that the column blocks of one chunk reuse the same input rows from cache.
  constexpr int64_t kChunk = 1024;
  for (int64_t a = j0; a < j1; a += kChunk) {
    const int64_t b = min64(j1, a + kChunk);
    for (int64_t col0 = 0; col0 < c_out; col0 += kMaxVectors * S::kLanes) {
      switch (vectors_at<S>(c_out, col0)) {
        case 1: rows_block<S, 1>(src, c_in, table, K, w, ldw, c_out, col0, a, b, zero, out); break;
        case 2: rows_block<S, 2>(src, c_in, table, K, w, ldw, c_out, col0, a, b, zero, out); break;
        case 3: rows_block<S, 3>(src, c_in, table, K, w, ldw, c_out, col0, a, b, zero, out); break;
        default: rows_block<S, 4>(src, c_in, table, K, w, ldw, c_out, col0, a, b, zero, out); break;
      }
    }
  }
}

// Rows of the block [a, b) that have a neighbour through offset k, and those neighbours.
inline int64_t compact(const int32_t* table_k, int64_t a, int64_t b, int32_t* src_rows,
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

template <class S>
void pairs_gemm_add_columns(const typename S::T* src, int64_t c_in, const int32_t* src_idx,
                            const int32_t* dst_idx, int64_t n, const typename S::T* w, int64_t ldw,
                            int64_t c_out, const typename S::T* zero, typename S::T* out) {
  for (int64_t col0 = 0; col0 < c_out; col0 += kMaxVectors * S::kLanes) {
    switch (vectors_at<S>(c_out, col0)) {
      case 1: pairs_block<S, 1>(src, c_in, src_idx, dst_idx, n, w, ldw, c_out, col0, zero, out); break;
      case 2: pairs_block<S, 2>(src, c_in, src_idx, dst_idx, n, w, ldw, c_out, col0, zero, out); break;
      case 3: pairs_block<S, 3>(src, c_in, src_idx, dst_idx, n, w, ldw, c_out, col0, zero, out); break;
      default: pairs_block<S, 4>(src, c_in, src_idx, dst_idx, n, w, ldw, c_out, col0, zero, out); break;
    }
  }
}

template <class S>
void blocked_gemm_impl(const typename S::T* src, int64_t c_in, const int32_t* const* table,
                       int64_t K, const typename S::T* w, int64_t ldw,
                       int64_t c_out, int64_t j0, int64_t j1, const typename S::T* zero,
                       typename S::T* out) {
  int32_t src_rows[kBlock], dst_rows[kBlock];
  for (int64_t a = j0; a < j1; a += kBlock) {
    const int64_t b = min64(j1, a + kBlock);
    for (int64_t e = a * c_out; e < b * c_out; ++e) out[e] = 0;
    for (int64_t k = 0; k < K; ++k) {
      const int64_t n = compact(table[k], a, b, src_rows, dst_rows);
      if (n > 0)
        pairs_gemm_add_columns<S>(src, c_in, src_rows, dst_rows, n, w + k * c_in * ldw, ldw, c_out,
                                  zero, out);
    }
  }
}

template <class S, int NV>
void weight_grad_columns(const typename S::T* x, int64_t c_in, const int32_t* x_idx,
                         const typename S::T* g, int64_t c_out, const int32_t* g_idx, int64_t n,
                         int64_t col0, int64_t ldw, typename S::T* dw) {
  constexpr int RC = grad_rows(NV);
  for (int64_t c0 = 0; c0 < c_in; c0 += RC)
    weight_grad_rows<S, NV, RC>(x, c_in, x_idx, g, c_out, g_idx, n, c0, min64(RC, c_in - c0), col0, ldw, dw);
}

template <class S>
void weight_grad_pairs(const typename S::T* x, int64_t c_in, const int32_t* x_idx,
                       const typename S::T* g, int64_t c_out, const int32_t* g_idx, int64_t n,
                       int64_t ldw, typename S::T* dw) {
  for (int64_t col0 = 0; col0 < c_out; col0 += kMaxVectors * S::kLanes) {
    switch (vectors_at<S>(c_out, col0)) {
      case 1: weight_grad_columns<S, 1>(x, c_in, x_idx, g, c_out, g_idx, n, col0, ldw, dw); break;
      case 2: weight_grad_columns<S, 2>(x, c_in, x_idx, g, c_out, g_idx, n, col0, ldw, dw); break;
      case 3: weight_grad_columns<S, 3>(x, c_in, x_idx, g, c_out, g_idx, n, col0, ldw, dw); break;
      default: weight_grad_columns<S, 4>(x, c_in, x_idx, g, c_out, g_idx, n, col0, ldw, dw); break;
    }
  }
}

template <class S>
void blocked_weight_grad_impl(const typename S::T* x, int64_t c_in, const int32_t* const* table,
                              int64_t K, const typename S::T* g, int64_t c_out,
                              int64_t j0, int64_t j1, int64_t ldw, typename S::T* dw) {
  int32_t x_rows[kBlock], g_rows[kBlock];
  for (int64_t a = j0; a < j1; a += kBlock) {
    const int64_t b = min64(j1, a + kBlock);
    for (int64_t k = 0; k < K; ++k) {
      const int64_t n = compact(table[k], a, b, x_rows, g_rows);
      if (n > 0) weight_grad_pairs<S>(x, c_in, x_rows, g, c_out, g_rows, n, ldw, dw + k * c_in * ldw);
    }
  }
}

}  // namespace

bool avx512_kernels_compiled() { return true; }

void rows_gemm(const float* src, int64_t c_in, const int32_t* const* table, int64_t K,
               const float* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1, const float* zero,
               float* out) {
  rows_gemm_impl<F32>(src, c_in, table, K, w, ldw, c_out, j0, j1, zero, out);
}
void rows_gemm(const double* src, int64_t c_in, const int32_t* const* table, int64_t K,
               const double* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1,
               const double* zero, double* out) {
  rows_gemm_impl<F64>(src, c_in, table, K, w, ldw, c_out, j0, j1, zero, out);
}

void blocked_gemm(const float* src, int64_t c_in, const int32_t* const* table,
                  int64_t K, const float* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1,
                  const float* zero, float* out) {
  blocked_gemm_impl<F32>(src, c_in, table, K, w, ldw, c_out, j0, j1, zero, out);
}
void blocked_gemm(const double* src, int64_t c_in, const int32_t* const* table,
                  int64_t K, const double* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1,
                  const double* zero, double* out) {
  blocked_gemm_impl<F64>(src, c_in, table, K, w, ldw, c_out, j0, j1, zero, out);
}

void blocked_weight_grad(const float* x, int64_t c_in, const int32_t* const* table,
                         int64_t K, const float* g, int64_t c_out, int64_t j0, int64_t j1,
                         int64_t ldw, float* dw) {
  blocked_weight_grad_impl<F32>(x, c_in, table, K, g, c_out, j0, j1, ldw, dw);
}
void blocked_weight_grad(const double* x, int64_t c_in, const int32_t* const* table,
                         int64_t K, const double* g, int64_t c_out, int64_t j0, int64_t j1,
                         int64_t ldw, double* dw) {
  blocked_weight_grad_impl<F64>(x, c_in, table, K, g, c_out, j0, j1, ldw, dw);
}

}  // namespace p3d::sparse::detail

#else  // no AVX-512 in this build: avx512_conv_available() is false and nothing calls these.

namespace p3d::sparse::detail {

bool avx512_kernels_compiled() { return false; }
void rows_gemm(const float*, int64_t, const int32_t* const*, int64_t, const float*, int64_t,
               int64_t, int64_t, int64_t, const float*, float*) {
  avx512_kernels_missing();
}
void rows_gemm(const double*, int64_t, const int32_t* const*, int64_t, const double*, int64_t,
               int64_t, int64_t, int64_t, const double*, double*) {
  avx512_kernels_missing();
}
void blocked_gemm(const float*, int64_t, const int32_t* const*, int64_t, const float*, int64_t,
                  int64_t, int64_t, int64_t, const float*, float*) {
  avx512_kernels_missing();
}
void blocked_gemm(const double*, int64_t, const int32_t* const*, int64_t, const double*,
                  int64_t, int64_t, int64_t, int64_t, const double*, double*) {
  avx512_kernels_missing();
}
void blocked_weight_grad(const float*, int64_t, const int32_t* const*, int64_t, const float*,
                         int64_t, int64_t, int64_t, int64_t, float*) {
  avx512_kernels_missing();
}
void blocked_weight_grad(const double*, int64_t, const int32_t* const*, int64_t, const double*,
                         int64_t, int64_t, int64_t, int64_t, double*) {
  avx512_kernels_missing();
}

}  // namespace p3d::sparse::detail

#endif
