// SPDX-License-Identifier: MIT
// Register-tiled feature kernels of the sparse convolution, on raw row-major arrays.
//
// Each kernel keeps a tile of output rows (or of weight-gradient rows) in vector registers and
// reads its input rows straight from the feature matrix through the kernel map: the gather, the
// GEMM and the scatter are one pass, no gathered matrix is written and no atomics are needed.
// They run single-threaded on the range they are given; ops.cpp splits the work over threads.
//
// One source (conv_kernels.cpp) written on Google Highway and compiled for several instruction
// sets ("targets": AVX-512, AVX2, SSE4 on x86-64; NEON on ARM; a scalar fallback everywhere);
// each call runs the best target this CPU supports, or the one restrict_kernel_target() allows.
// The tile shapes follow the target's register file (32 vector registers on AVX-512 and NEON,
// 16 on AVX2 and SSE4), the arithmetic and the summation order do not depend on the thread.
//
// Weight layout: [K, rows, ldw] with ldw = cols rounded up to whole 64-byte blocks (16 floats,
// 8 doubles: a whole number of vectors on every target) and zeros in the padding columns, so
// that weight rows load as whole vectors. Feature and gradient rows are unpadded.
#pragma once

#include <cstdint>
#include <vector>

namespace p3d::sparse::detail {

/// Output-stationary implicit GEMM over destination rows [j0, j1):
///   out[j, :c_out] = sum_k src[table[k][j], :c_in] · w[k]     (table entry -1: no neighbour)
/// src [*, c_in]; table: K rows of int32 indexed by destination row; w [K, c_in, ldw] padded;
/// out [*, c_out] (rows [j0, j1) written);
/// zero: c_in zeros (the row read for missing neighbours inside a tile).
void rows_gemm(const float* src, int64_t c_in, const int32_t* const* table, int64_t K,
               const float* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1, const float* zero,
               float* out);
void rows_gemm(const double* src, int64_t c_in, const int32_t* const* table, int64_t K,
               const double* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1,
               const double* zero, double* out);

/// The same sum over the active pairs only, block by block: for each block of destination rows
/// and each offset k, the rows with a neighbour through k are multiplied in register tiles and
/// added to their output rows, which stay in cache across the K offsets. Same arguments.
void blocked_gemm(const float* src, int64_t c_in, const int32_t* const* table,
                  int64_t K, const float* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1,
                  const float* zero, float* out);
void blocked_gemm(const double* src, int64_t c_in, const int32_t* const* table,
                  int64_t K, const double* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1,
                  const double* zero, double* out);

/// One output channel (an occupancy or distance head): the same sum as rows_gemm with c_out = 1,
///   out[j] = sum_k src[table[k][j], :c_in] · w[k, :c_in]
/// with the products vectorised over the input channels instead of the (single) output column,
/// which would leave 15 of 16 lanes idle. w [K, c_in] contiguous (the weight's only column);
/// out [*] (rows [j0, j1) written); zero: c_in zeros.
void rows_dot(const float* src, int64_t c_in, const int32_t* const* table, int64_t K,
              const float* w, int64_t j0, int64_t j1, const float* zero, float* out);
void rows_dot(const double* src, int64_t c_in, const int32_t* const* table, int64_t K,
              const double* w, int64_t j0, int64_t j1, const double* zero, double* out);

/// Weight gradient from the rows [j0, j1) of g, in the same block order:
///   dw[k, c, :] += sum_j x[table[k][j], c] g[j, :]   (entries -1 skipped)
/// x [*, c_in]; g [*, c_out]; dw [K, c_in, ldw] padded (the padding columns stay zero).
void blocked_weight_grad(const float* x, int64_t c_in, const int32_t* const* table,
                         int64_t K, const float* g, int64_t c_out, int64_t j0, int64_t j1,
                         int64_t ldw, float* dw);
void blocked_weight_grad(const double* x, int64_t c_in, const int32_t* const* table,
                         int64_t K, const double* g, int64_t c_out, int64_t j0, int64_t j1,
                         int64_t ldw, double* dw);

/// The bfloat16 forward (conv_kernels_bf16.cpp): AVX-512 BF16 dot products, float accumulators.
/// True when this CPU has them (x86-64 with AVX512_BF16) and the kernels are not restricted to a
/// target below AVX-512 (restrict_kernel_target); the two functions below run only then.
bool bf16_kernels_available();

/// dst[i] = bf16(src[i]) for i < n, rounded to nearest even (denormals flushed to zero, as the
/// instruction does). A row of 2P floats becomes P pairs of bf16: the lower 16 bits of pair q
/// are channel 2q, the upper channel 2q + 1.
void floats_to_bf16(const float* src, int64_t n, uint16_t* dst);

/// rows_gemm on bf16 pairs: out[j, :c_out] = sum_k src[table[k][j], :] · w[k] with float
/// accumulation. src [*, pairs] (2 * pairs channels, an odd channel count padded with a zero
/// channel); w [K, pairs, ldw] pairs: lower half W[k, 2q, col], upper half W[k, 2q + 1, col],
/// ldw = c_out rounded up to 16, zero padding columns; zero: `pairs` zero pairs.
void rows_gemm_bf16(const uint32_t* src, int64_t pairs, const int32_t* const* table, int64_t K,
                    const uint32_t* w, int64_t ldw, int64_t c_out, int64_t j0, int64_t j1,
                    const uint32_t* zero, float* out);

/// One instruction set the kernels are compiled for: its Highway target bit and our name
/// ("avx512", "avx2", "sse4", "neon", "scalar", ...).
struct KernelTarget {
  int64_t bit = 0;
  const char* name = "";
};

/// The targets compiled into the kernels that this CPU can run, best first; the last one is the
/// scalar fallback, which every CPU runs. Independent of restrict_kernel_target().
std::vector<KernelTarget> kernel_targets();

/// Makes every later kernel call run `bit` (one of kernel_targets()), or the best target again
/// with 0. Changes process-wide state: not while kernels run on other threads.
void restrict_kernel_target(int64_t bit);

/// The target the kernels run now, as reported by a function called through the same dispatch.
KernelTarget dispatched_kernel_target();

/// y[0, n) += a * x[0, n) in float, compiled for every target: the copy of the target the
/// kernels run now (valid until the next restrict_kernel_target()).
using AxpyF32 = void (*)(float* y, const float* x, float a, int64_t n);
AxpyF32 axpy_f32_kernel();

}  // namespace p3d::sparse::detail
