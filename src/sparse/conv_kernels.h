// SPDX-License-Identifier: MIT
// Register-tiled feature kernels of the sparse convolution (AVX-512), on raw row-major arrays.
//
// Each kernel keeps a tile of output rows (or of weight-gradient rows) in vector registers and
// reads its input rows straight from the feature matrix through the kernel map: the gather, the
// GEMM and the scatter are one pass, no gathered matrix is written and no atomics are needed.
// They run single-threaded on the range they are given; ops.cpp splits the work over threads.
// Compiled with AVX-512 only on x86-64 with GCC or Clang (elsewhere each one raises an error),
// and called only where avx512_conv_available() (sparse/ops.h) says the CPU has AVX-512F.
//
// Weight layout: [K, rows, ldw] with ldw = cols rounded up to whole 64-byte vectors (16 floats,
// 8 doubles) and zeros in the padding columns, so that weight rows load as whole vectors.
// Feature and gradient rows are unpadded.
//
// The AVX-512 translation unit includes no C++ library header: an inline function compiled there
// could be picked by the linker for code that also runs on CPUs without AVX-512.
#pragma once

#include <cstdint>

namespace p3d::sparse::detail {

/// True when the kernels below were compiled with AVX-512 (not that the CPU can run them).
bool avx512_kernels_compiled();
/// Raises the error of a build without them (defined in ops.cpp).
[[noreturn]] void avx512_kernels_missing();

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

/// Weight gradient from the rows [j0, j1) of g, in the same block order:
///   dw[k, c, :] += sum_j x[table[k][j], c] g[j, :]   (entries -1 skipped)
/// x [*, c_in]; g [*, c_out]; dw [K, c_in, ldw] padded (the padding columns stay zero).
void blocked_weight_grad(const float* x, int64_t c_in, const int32_t* const* table,
                         int64_t K, const float* g, int64_t c_out, int64_t j0, int64_t j1,
                         int64_t ldw, float* dw);
void blocked_weight_grad(const double* x, int64_t c_in, const int32_t* const* table,
                         int64_t K, const double* g, int64_t c_out, int64_t j0, int64_t j1,
                         int64_t ldw, double* dw);

}  // namespace p3d::sparse::detail
