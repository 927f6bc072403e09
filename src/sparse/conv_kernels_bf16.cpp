// SPDX-License-Identifier: MIT
// The bfloat16 forward kernel of sparse/conv_kernels.h: rows_gemm with features and weights
// rounded to bfloat16 and float accumulators, on AVX-512 BF16 (VDPBF16PS: 16 lanes, each the
// sum of two bf16 products added to a float, so one instruction does the work of two float
// FMAs, and a gathered row of 16 channels is 32 bytes instead of 64).
//
// Highway 1.0 (Debian 12) emulates its bf16 dot products with float FMAs, so this kernel is
// written with the compiler's intrinsics, in functions compiled for those instructions alone
// (target attributes) and called only after the CPU was checked: the rest of the build keeps
// its baseline flags. Other CPUs and architectures have no such kernel (bf16_kernels_available()
// is false) and run the float kernels.

#include "sparse/conv_kernels.h"

#include <cstdint>
#include <cstring>
#include <stdexcept>

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#define P3D_BF16_X86 1
#include <immintrin.h>
#else
#define P3D_BF16_X86 0
#endif

namespace p3d::sparse::detail {

#if P3D_BF16_X86

namespace {

#define P3D_BF16_TARGET __attribute__((target("avx512f,avx512bw,avx512bf16")))
#define P3D_BF16_INLINE P3D_BF16_TARGET inline __attribute__((always_inline))
#define P3D_BF16_UNROLL _Pragma("GCC unroll 32")

constexpr int64_t kLanes = 16;  // floats per zmm; also bf16 pairs per zmm
constexpr int kMaxVectors = 4;
// The float kernel's register budget (32 zmm): R * NV accumulators + CB * NV weight vectors + the
// broadcast pair.
constexpr int tile_rows(int nv) { return nv == 1 ? 16 : nv == 2 ? 12 : nv == 3 ? 8 : 6; }
constexpr int pair_block(int nv) { return nv == 1 ? 8 : nv == 2 ? 3 : 1; }

constexpr int64_t min64(int64_t a, int64_t b) { return a < b ? a : b; }

// acc[r][v] += sum over the pairs q in [q0, q0 + CB) of the two products of p[r]'s pair q with
// the weight pair vectors w[q * ldw + v * 16 ...].
template <int R, int NV, int CB>
P3D_BF16_INLINE void accumulate_pairs(const uint32_t* const* p, int64_t q0, const uint32_t* w,
                                      int64_t ldw, __m512 (&acc)[R][NV]) {
  __m512bh b[CB][NV];
  P3D_BF16_UNROLL
  for (int cc = 0; cc < CB; ++cc)
    P3D_BF16_UNROLL
    for (int v = 0; v < NV; ++v) b[cc][v] = (__m512bh)_mm512_loadu_si512(w + (q0 + cc) * ldw + v * kLanes);
  P3D_BF16_UNROLL
  for (int r = 0; r < R; ++r) {
    const uint32_t* row = p[r] + q0;
    P3D_BF16_UNROLL
    for (int cc = 0; cc < CB; ++cc) {
      const __m512bh a = (__m512bh)_mm512_set1_epi32(static_cast<int>(row[cc]));
      P3D_BF16_UNROLL
      for (int v = 0; v < NV; ++v) acc[r][v] = _mm512_dpbf16_ps(acc[r][v], a, b[cc][v]);
    }
  }
}

template <int R, int NV>
P3D_BF16_INLINE void accumulate_all(const uint32_t* const* p, int64_t pairs, const uint32_t* w,
                                    int64_t ldw, __m512 (&acc)[R][NV]) {
  constexpr int CB = pair_block(NV);
  int64_t q = 0;
  for (; q + CB <= pairs; q += CB) accumulate_pairs<R, NV, CB>(p, q, w, ldw, acc);
  if constexpr (CB > 1)
    for (; q < pairs; ++q) accumulate_pairs<R, NV, 1>(p, q, w, ldw, acc);
}

// Output columns [col0, col0 + NV * 16) (the last vector partial at c_out) of rows [j0, j1).
template <int NV>
P3D_BF16_TARGET void rows_block_bf16(const uint32_t* src, int64_t pairs, const int32_t* const* table,
                                     int64_t K, const uint32_t* w, int64_t ldw, int64_t c_out,
                                     int64_t col0, int64_t j0, int64_t j1, const uint32_t* zero,
                                     float* out) {
  constexpr int R = tile_rows(NV);
  __mmask16 masks[NV];
  P3D_BF16_UNROLL
  for (int v = 0; v < NV; ++v) {
    const int64_t n = min64(kLanes, c_out - col0 - v * kLanes);
    masks[v] = static_cast<__mmask16>((1u << n) - 1u);
  }
  // Byte addresses for the row pointers: src + i * (4 * pairs); i * 4 * pairs fits in 64 bits and
  // both factors in 32 (VPMULDQ multiplies the low signed halves).
  const __m512i base = _mm512_set1_epi64(static_cast<long long>(reinterpret_cast<uintptr_t>(src)));
  const __m512i row_bytes = _mm512_set1_epi64(4 * pairs);
  const __m512i zero_row = _mm512_set1_epi64(static_cast<long long>(reinterpret_cast<uintptr_t>(zero)));
  for (int64_t j = j0; j < j1; j += R) {
    const int64_t rows = min64(R, j1 - j);
    __m512 acc[R][NV];
    P3D_BF16_UNROLL
    for (int r = 0; r < R; ++r)
      P3D_BF16_UNROLL
      for (int v = 0; v < NV; ++v) acc[r][v] = _mm512_setzero_ps();
    // The tile's entries of a table row as vector lanes (NV = 1; rows past j1 read as -1).
    const __mmask16 live = static_cast<__mmask16>((1u << rows) - 1u);
    for (int64_t k = 0; k < K; ++k) {
      const int32_t* t = table[k] + j;
      // K table rows are read side by side, more streams than the hardware prefetchers follow.
      __builtin_prefetch(t + 4 * R);
      alignas(64) const uint32_t* p[16];
      if constexpr (NV == 1) {
        // One output vector: the products of a (row, offset) are few, and a scalar select per
        // row cost about as much again, so the row pointers (src + i * pairs, the zero row for
        // i = -1) are made in vector registers. With more output vectors the scalar selects
        // were faster (paired runs: C = 32 / 64 slower by 10-15 / 5 %, C = 16 faster by 15-20 %).
        const __m512i idx = _mm512_mask_loadu_epi32(_mm512_set1_epi32(-1), live, t);
        const __mmask16 has = _mm512_cmpge_epi32_mask(idx, _mm512_setzero_si512());
        if (has == 0) continue;
        P3D_BF16_UNROLL
        for (int h = 0; h < (R + 7) / 8; ++h) {
          const __m256i half = h == 0 ? _mm512_castsi512_si256(idx) : _mm512_extracti64x4_epi64(idx, 1);
          const __m512i at = _mm512_add_epi64(base, _mm512_mul_epi32(_mm512_cvtepi32_epi64(half), row_bytes));
          const __m512i ptr = _mm512_mask_blend_epi64(static_cast<__mmask8>(has >> (8 * h)), zero_row, at);
          _mm512_store_si512(reinterpret_cast<__m512i*>(p + 8 * h), ptr);
        }
      } else {
        bool any = false;
        P3D_BF16_UNROLL
        for (int r = 0; r < R; ++r) {
          const int32_t i = r < rows ? t[r] : -1;
          p[r] = i >= 0 ? src + static_cast<int64_t>(i) * pairs : zero;
          any = any || i >= 0;
        }
        if (!any) continue;
      }
      accumulate_all<R, NV>(p, pairs, w + k * pairs * ldw + col0, ldw, acc);
    }
    for (int64_t r = 0; r < rows; ++r)
      P3D_BF16_UNROLL
      for (int v = 0; v < NV; ++v) {
        float* o = out + (j + r) * c_out + col0 + v * kLanes;
        // Plain stores for whole vectors: masked ones are slow on AMD Zen 4/5.
        if (masks[v] == 0xFFFF)
          _mm512_storeu_ps(o, acc[r][v]);
        else
          _mm512_mask_storeu_ps(o, masks[v], acc[r][v]);
      }
  }
}

template <int NV = kMaxVectors>
P3D_BF16_TARGET void rows_columns_bf16(int nv, const uint32_t* src, int64_t pairs,
                                       const int32_t* const* table, int64_t K, const uint32_t* w,
                                       int64_t ldw, int64_t c_out, int64_t col0, int64_t j0,
                                       int64_t j1, const uint32_t* zero, float* out) {
  if constexpr (NV > 1) {
    if (nv < NV)
      return rows_columns_bf16<NV - 1>(nv, src, pairs, table, K, w, ldw, c_out, col0, j0, j1, zero,
                                       out);
  }
  rows_block_bf16<NV>(src, pairs, table, K, w, ldw, c_out, col0, j0, j1, zero, out);
}

// n floats to n bf16 (round to nearest even), in order: a row of 2P channels becomes P pairs
// (the lower half of pair q is channel 2q, the upper half channel 2q + 1, as VDPBF16PS reads them).
P3D_BF16_TARGET void floats_to_bf16_x86(const float* src, int64_t n, uint16_t* dst) {
  int64_t i = 0;
  for (; i + 32 <= n; i += 32) {
    const __m512bh h = _mm512_cvtne2ps_pbh(_mm512_loadu_ps(src + i + 16), _mm512_loadu_ps(src + i));
    _mm512_storeu_si512(dst + i, (__m512i)h);
  }
  if (i < n) {
    const int64_t left = n - i;
    const __mmask16 lo = static_cast<__mmask16>(left >= 16 ? 0xFFFF : (1u << left) - 1u);
    const __mmask16 hi = static_cast<__mmask16>(left <= 16 ? 0 : (1u << (left - 16)) - 1u);
    const __m512bh h = _mm512_cvtne2ps_pbh(_mm512_maskz_loadu_ps(hi, src + i + 16),
                                           _mm512_maskz_loadu_ps(lo, src + i));
    const __mmask32 m = static_cast<__mmask32>(left >= 32 ? 0xFFFFFFFFu : (1u << left) - 1u);
    _mm512_mask_storeu_epi16(dst + i, m, (__m512i)h);
  }
}

bool cpu_has_bf16_dot() {
  static const bool has = __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
                          __builtin_cpu_supports("avx512bf16");
  return has;
}

}  // namespace

bool bf16_kernels_available() {
  if (!cpu_has_bf16_dot()) return false;
  // Not while the kernels are restricted to a target below AVX-512 (P3D_SIMD_TARGET=avx2 measures
  // the AVX2 machines' path, which has no bf16 dot products).
  const char* name = dispatched_kernel_target().name;
  return std::strncmp(name, "avx512", 6) == 0;
}

void floats_to_bf16(const float* src, int64_t n, uint16_t* dst) {
  floats_to_bf16_x86(src, n, dst);
}

void rows_gemm_bf16(const uint32_t* src, int64_t pairs, const int32_t* const* table, int64_t K,
                    const uint32_t* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1,
                    const uint32_t* zero, float* out) {
  // Row chunks so that the column blocks of one chunk reuse the same input rows from cache.
  constexpr int64_t kChunk = 1024;
  for (int64_t a = j0; a < j1; a += kChunk) {
    const int64_t b = min64(j1, a + kChunk);
    for (int64_t col0 = 0; col0 < c_out; col0 += kMaxVectors * kLanes) {
      const int nv = static_cast<int>(min64((c_out - col0 + kLanes - 1) / kLanes, kMaxVectors));
      rows_columns_bf16(nv, src, pairs, table, K, w, ldw, c_out, col0, a, b, zero, out);
    }
  }
}

#else  // no x86-64 bf16 kernels

// Never called: bf16_kernels_available() is false, and the callers check it.
bool bf16_kernels_available() { return false; }
void floats_to_bf16(const float*, int64_t, uint16_t*) {
  throw std::logic_error("sparse: no bf16 kernels in this build");
}
void rows_gemm_bf16(const uint32_t*, int64_t, const int32_t* const*, int64_t, const uint32_t*,
                    int64_t, int64_t, int64_t, int64_t, const uint32_t*, float*) {
  throw std::logic_error("sparse: no bf16 kernels in this build");
}

#endif

}  // namespace p3d::sparse::detail
