// SPDX-License-Identifier: MIT
#include "sparse/ops.h"

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <torch/csrc/autograd/custom_function.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <initializer_list>
#include <cstdlib>
#include <cstring>

#include "sparse/conv_kernels.h"

namespace p3d::sparse {

using torch::autograd::AutogradContext;
using torch::autograd::tensor_list;

namespace {

// The parts of a kernel map the feature kernels read; rebuilt from ctx->saved_data in backward.
struct MapView {
  int64_t K = 0, n_in = 0, n_out = 0;
  bool symmetric = false;
  at::Tensor nbr, rev;  // rev undefined when symmetric
  std::vector<int64_t> begin;
  std::vector<int64_t> identity;
  int64_t pairs() const { return begin.back(); }
  // Pairs of the busiest kernel offset: the size of the per-offset gather buffers.
  int64_t max_pairs() const {
    int64_t m = 0;
    for (int64_t k = 0; k < K; ++k) m = std::max(m, begin[k + 1] - begin[k]);
    return m;
  }
  int64_t rows(bool forward) const { return forward ? n_out : n_in; }
  // The K table rows indexed by destination row: nbr (forward, output <- input) or the reverse
  // table (input gradient, input <- output).
  std::vector<const int32_t*> table(bool forward) const {
    std::vector<const int32_t*> t(static_cast<size_t>(K));
    const int32_t* n = nbr.data_ptr<int32_t>();
    for (int64_t k = 0; k < K; ++k)
      t[k] = forward ? n + k * n_out
                     : symmetric ? n + (K - 1 - k) * n_out : rev.data_ptr<int32_t>() + k * n_in;
    return t;
  }
};

MapView view_of(const KernelMap& m) {
  MapView v;
  v.K = m.kernel_volume;
  v.n_in = m.n_in;
  v.n_out = m.n_out;
  v.symmetric = m.symmetric;
  v.nbr = m.nbr;
  v.rev = m.rev;
  v.begin = m.pair_begin;
  v.identity.assign(m.identity.begin(), m.identity.end());
  return v;
}

void save_view(AutogradContext* ctx, const MapView& v) {
  ctx->saved_data["nbr"] = v.nbr;
  if (!v.symmetric) ctx->saved_data["rev"] = v.rev;
  ctx->saved_data["symmetric"] = v.symmetric;
  ctx->saved_data["begin"] = v.begin;
  ctx->saved_data["identity"] = v.identity;
  ctx->saved_data["K"] = v.K;
  ctx->saved_data["n_in"] = v.n_in;
  ctx->saved_data["n_out"] = v.n_out;
}

MapView load_view(AutogradContext* ctx) {
  MapView v;
  v.nbr = ctx->saved_data["nbr"].toTensor();
  v.symmetric = ctx->saved_data["symmetric"].toBool();
  if (!v.symmetric) v.rev = ctx->saved_data["rev"].toTensor();
  v.begin = ctx->saved_data["begin"].toIntVector();
  v.identity = ctx->saved_data["identity"].toIntVector();
  v.K = ctx->saved_data["K"].toInt();
  v.n_in = ctx->saved_data["n_in"].toInt();
  v.n_out = ctx->saved_data["n_out"].toInt();
  return v;
}

// [rows, cols] uninitialised (large ones come huge-page backed and recycled from the caching
// allocator of core/runtime.h: sparse features reach hundreds of MiB).
at::Tensor empty_features(int64_t rows, int64_t cols, const at::Tensor& like) {
  return at::empty({rows, cols}, at::TensorOptions().dtype(like.scalar_type()));
}

// The pairs of offset k in destination order: src_idx[t] = table_k[dst_idx[t]] >= 0.
int64_t compact_pairs(const int32_t* table_k, int64_t n_dst, int32_t* src_idx, int32_t* dst_idx) {
  int64_t m = 0;
  for (int64_t j = 0; j < n_dst; ++j) {
    if (table_k[j] < 0) continue;
    src_idx[m] = table_k[j];
    dst_idx[m] = static_cast<int32_t>(j);
    ++m;
  }
  return m;
}

// dst[t] = src[idx[t]] for t < n; rows of c values.
template <class T>
void gather_rows(const T* src, int64_t c, const int32_t* idx, int64_t n, T* dst) {
  at::parallel_for(0, n, 2048, [&](int64_t b, int64_t e) {
    for (int64_t t = b; t < e; ++t) std::memcpy(dst + t * c, src + idx[t] * c, sizeof(T) * c);
  });
}

// dst[idx[t]] += src[t]; idx unique, so rows never collide.
template <class T>
void scatter_add_rows(const T* src, int64_t c, const int32_t* idx, int64_t n, T* dst) {
  at::parallel_for(0, n, 2048, [&](int64_t b, int64_t e) {
    for (int64_t t = b; t < e; ++t) {
      T* d = dst + idx[t] * c;
      const T* s = src + t * c;
      for (int64_t i = 0; i < c; ++i) d[i] += s[i];
    }
  });
}

// A[r, k*c : (k+1)*c] = src[table[k][j0 + r]] (zeros where -1), for r < rows. CC > 0 fixes the
// row width at compile time so that the row copies are inlined vector moves.
template <class T, int64_t CC = 0>
void gather_neighbours_impl(const T* src, int64_t c_runtime, const int32_t* const* table,
                            int64_t K, int64_t j0, int64_t rows, T* A) {
  const int64_t c = CC > 0 ? CC : c_runtime;
  at::parallel_for(0, rows, 256, [&](int64_t b, int64_t e) {
    for (int64_t r = b; r < e; ++r) {
      T* row = A + r * K * c;
      for (int64_t k = 0; k < K; ++k) {
        const int32_t i = table[k][j0 + r];
        if (i >= 0)
          std::memcpy(row + k * c, src + static_cast<int64_t>(i) * c, sizeof(T) * c);
        else
          std::memset(row + k * c, 0, sizeof(T) * c);
      }
    }
  });
}

template <class T>
void gather_neighbours(const T* src, int64_t c, const int32_t* const* table, int64_t K,
                       int64_t j0, int64_t rows, T* A) {
  switch (c) {
    case 8: return gather_neighbours_impl<T, 8>(src, c, table, K, j0, rows, A);
    case 16: return gather_neighbours_impl<T, 16>(src, c, table, K, j0, rows, A);
    case 32: return gather_neighbours_impl<T, 32>(src, c, table, K, j0, rows, A);
    case 64: return gather_neighbours_impl<T, 64>(src, c, table, K, j0, rows, A);
    default: return gather_neighbours_impl<T>(src, c, table, K, j0, rows, A);
  }
}

// Rows per fused GEMM block: the gathered block stays around 2^19 elements (2 MiB in float).
int64_t block_rows(int64_t width) { return std::max<int64_t>(128, (int64_t{1} << 19) / std::max<int64_t>(width, 1)); }

// kAuto: fused only where most neighbours exist (fill = pairs / (K * rows)); below that the zero
// rows cost more than the scatter. Measured on random sets of ~150k voxels, C = 16 and 32: with
// BLAS the per-offset GEMMs win below ~0.55; the SIMD blocked per-offset kernel (no scatter
// pass, output block in cache) wins up to ~0.85 and ties there (AVX-512).
constexpr double kFusedMinFillBlas = 0.55;
constexpr double kFusedMinFillSimd = 0.85;

bool use_fused(ConvAlgorithm a, int64_t pairs, int64_t K, int64_t rows, bool simd) {
  if (a == ConvAlgorithm::kFused) return true;
  if (a == ConvAlgorithm::kPerOffset) return false;
  const double min_fill = simd ? kFusedMinFillSimd : kFusedMinFillBlas;
  return rows > 0 && static_cast<double>(pairs) >= min_fill * static_cast<double>(K * rows);
}

// BLAS backend. out[n_dst, c_out] = sum_k src[table_k rows] W_k with the destination-indexed
// table of `forward` (MapView::table); wflat is the [K*c_in, c_out] stack of the W_k.
at::Tensor apply_map(const at::Tensor& src, const at::Tensor& wflat, int64_t c_out,
                     const MapView& v, bool forward, bool fused) {
  const int64_t K = v.K, c_in = src.size(1), n_dst = v.rows(forward);
  const std::vector<const int32_t*> table = v.table(forward);
  at::Tensor out = empty_features(n_dst, c_out, src);
  if (fused) {
    const int64_t R = std::min<int64_t>(block_rows(K * c_in), std::max<int64_t>(n_dst, 1));
    at::Tensor buf = at::empty({R, K * c_in}, src.options());
    for (int64_t j0 = 0; j0 < n_dst; j0 += R) {
      const int64_t rows = std::min(R, n_dst - j0);
      AT_DISPATCH_FLOATING_TYPES(src.scalar_type(), "sparse_gather", [&] {
        gather_neighbours(src.data_ptr<scalar_t>(), c_in, table.data(), K, j0, rows,
                          buf.data_ptr<scalar_t>());
      });
      at::Tensor o = out.narrow(0, j0, rows);
      at::mm_out(o, buf.narrow(0, 0, rows), wflat);
    }
    return out;
  }
  out.zero_();
  const int64_t max_pairs = v.max_pairs();
  at::Tensor g = at::empty({max_pairs, c_in}, src.options());
  at::Tensor p = at::empty({max_pairs, c_out}, src.options());
  at::Tensor idx = at::empty({2, max_pairs}, at::kInt);
  int32_t* src_idx = idx.data_ptr<int32_t>();
  int32_t* dst_idx = src_idx + max_pairs;
  for (int64_t k = 0; k < K; ++k) {
    const int64_t n = v.begin[k + 1] - v.begin[k];
    if (n == 0) continue;
    at::Tensor wk = wflat.narrow(0, k * c_in, c_in);
    if (v.identity[k]) {
      out.addmm_(src, wk);
      continue;
    }
    TORCH_INTERNAL_ASSERT(compact_pairs(table[k], n_dst, src_idx, dst_idx) == n);
    at::Tensor gk = g.narrow(0, 0, n), pk = p.narrow(0, 0, n);
    AT_DISPATCH_FLOATING_TYPES(src.scalar_type(), "sparse_gather", [&] {
      gather_rows(src.data_ptr<scalar_t>(), c_in, src_idx, n, gk.data_ptr<scalar_t>());
    });
    at::mm_out(pk, gk, wk);
    AT_DISPATCH_FLOATING_TYPES(src.scalar_type(), "sparse_scatter", [&] {
      scatter_add_rows(pk.data_ptr<scalar_t>(), c_out, dst_idx, n, out.data_ptr<scalar_t>());
    });
  }
  return out;
}

// BLAS backend. dW [K, c_in, c_out] = sum over pairs x[in]^T g[out], per offset.
at::Tensor weight_grad(const at::Tensor& x, const at::Tensor& g, const MapView& v, bool fused) {
  const int64_t K = v.K, c_in = x.size(1), c_out = g.size(1);
  const std::vector<const int32_t*> table = v.table(/*forward=*/true);
  at::Tensor dw = at::zeros({K * c_in, c_out}, x.options());
  if (fused) {
    const int64_t R = std::min<int64_t>(block_rows(K * c_in), std::max<int64_t>(v.n_out, 1));
    at::Tensor buf = at::empty({R, K * c_in}, x.options());
    for (int64_t j0 = 0; j0 < v.n_out; j0 += R) {
      const int64_t rows = std::min(R, v.n_out - j0);
      AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "sparse_gather", [&] {
        gather_neighbours(x.data_ptr<scalar_t>(), c_in, table.data(), K, j0, rows,
                          buf.data_ptr<scalar_t>());
      });
      dw.addmm_(buf.narrow(0, 0, rows).t(), g.narrow(0, j0, rows));
    }
    return dw.view({K, c_in, c_out});
  }
  const int64_t max_pairs = v.max_pairs();
  at::Tensor gx = at::empty({max_pairs, c_in}, x.options());
  at::Tensor gg = at::empty({max_pairs, c_out}, x.options());
  at::Tensor idx = at::empty({2, max_pairs}, at::kInt);
  int32_t* in_idx = idx.data_ptr<int32_t>();
  int32_t* out_idx = in_idx + max_pairs;
  for (int64_t k = 0; k < K; ++k) {
    const int64_t n = v.begin[k + 1] - v.begin[k];
    if (n == 0) continue;
    at::Tensor dwk = dw.narrow(0, k * c_in, c_in);
    if (v.identity[k]) {
      at::mm_out(dwk, x.t(), g);
      continue;
    }
    TORCH_INTERNAL_ASSERT(compact_pairs(table[k], v.n_out, in_idx, out_idx) == n);
    at::Tensor xk = gx.narrow(0, 0, n), gk = gg.narrow(0, 0, n);
    AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "sparse_gather", [&] {
      gather_rows(x.data_ptr<scalar_t>(), c_in, in_idx, n, xk.data_ptr<scalar_t>());
      gather_rows(g.data_ptr<scalar_t>(), c_out, out_idx, n, gk.data_ptr<scalar_t>());
    });
    at::mm_out(dwk, xk.t(), gk);
  }
  return dw.view({K, c_in, c_out});
}

// ---------------------------------------------------------------------------------------------
// The register-tiled (SIMD) backend: the threading and buffers around sparse/conv_kernels.h.

// The target named by set_simd_target() or P3D_SIMD_TARGET ("" while none is).
std::string& requested_target() {
  static std::string name;
  return name;
}

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

// `source` names the setting in the error message.
void apply_target(const std::string& name, const char* source) {
  const std::string want = lower(name);
  if (want.empty()) {
    detail::restrict_kernel_target(0);
    requested_target().clear();
    return;
  }
  std::string known;
  for (const detail::KernelTarget& t : detail::kernel_targets()) {
    if (want == t.name) {
      detail::restrict_kernel_target(t.bit);
      requested_target() = want;
      return;
    }
    known += std::string(known.empty() ? "" : ", ") + t.name;
  }
  TORCH_CHECK(false, "sparse: ", source, " '", name,
              "' is not a SIMD target this build and CPU run (", known, ")");
}

// P3D_SIMD_TARGET, applied once before the first use of the SIMD targets; an error there is
// raised again at every use until the variable is fixed (the static stays unset).
void apply_environment() {
  static const bool applied = [] {
    const char* env = std::getenv("P3D_SIMD_TARGET");
    if (env != nullptr && *env != '\0') apply_target(env, "P3D_SIMD_TARGET");
    return true;
  }();
  (void)applied;
}

bool use_simd(ConvBackend backend) {
  if (backend == ConvBackend::kBlas) return false;
  apply_environment();
  if (backend == ConvBackend::kSimd) return true;
  // kAuto: the scalar fallback is slower than BLAS; it runs only when asked for.
  static const bool vector_target = detail::kernel_targets().size() > 1;
  return vector_target || !requested_target().empty();
}

// [K, rows, cols] -> [K, rows, ldw] contiguous, zero padding columns (conv_kernels.h layout).
at::Tensor padded_weight(const at::Tensor& w) {
  const int64_t lanes = 64 / static_cast<int64_t>(w.element_size());
  const int64_t cols = w.size(2), ldw = (cols + lanes - 1) / lanes * lanes;
  return (ldw == cols ? w : at::constant_pad_nd(w, {0, ldw - cols})).contiguous();
}

// Same contract as apply_map; wpad [K, c_in, ldw] from padded_weight. Both formulations run
// over contiguous destination row ranges per thread (neighbouring rows share their inputs) and
// write disjoint rows, so no atomics.
at::Tensor tiled_apply(const at::Tensor& src, const at::Tensor& wpad, int64_t c_out,
                       const MapView& v, bool forward, bool fused) {
  const int64_t K = v.K, c_in = src.size(1), ldw = wpad.size(2);
  const int64_t n_dst = v.rows(forward);
  const std::vector<const int32_t*> table = v.table(forward);
  at::Tensor zero = at::zeros({c_in}, src.options());
  at::Tensor out = empty_features(n_dst, c_out, src);
  // One output column: products over the input channels (both formulations; a missing
  // neighbour costs one vector product per input vector there, not a whole tile of them).
  const at::Tensor column = c_out == 1 ? wpad.select(2, 0).contiguous() : at::Tensor();
  AT_DISPATCH_FLOATING_TYPES(src.scalar_type(), "sparse_tiled_conv", [&] {
    const scalar_t* x = src.data_ptr<scalar_t>();
    const scalar_t* w = wpad.data_ptr<scalar_t>();
    const scalar_t* z = zero.data_ptr<scalar_t>();
    scalar_t* o = out.data_ptr<scalar_t>();
    at::parallel_for(0, n_dst, 256, [&](int64_t b, int64_t e) {
      if (c_out == 1)
        detail::rows_dot(x, c_in, table.data(), K, column.data_ptr<scalar_t>(), b, e, z, o);
      else if (fused)
        detail::rows_gemm(x, c_in, table.data(), K, w, ldw, c_out, b, e, z, o);
      else
        detail::blocked_gemm(x, c_in, table.data(), K, w, ldw, c_out, b, e, z, o);
    });
  });
  return out;
}

// dW [K, c_in, c_out] over the active pairs, in output-row blocks: per-thread partial sums over
// contiguous row ranges, added in thread order (deterministic for a given thread count).
at::Tensor tiled_weight_grad(const at::Tensor& x, const at::Tensor& g, const MapView& v) {
  const int64_t K = v.K, c_in = x.size(1), c_out = g.size(1), n_out = v.n_out;
  const int64_t lanes = 64 / static_cast<int64_t>(x.element_size());
  const int64_t ldw = (c_out + lanes - 1) / lanes * lanes;
  const int64_t threads = at::get_num_threads();
  at::Tensor partial = at::zeros({threads, K, c_in, ldw}, x.options());
  const std::vector<const int32_t*> table = v.table(/*forward=*/true);
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "sparse_tiled_weight_grad", [&] {
    const scalar_t* xp = x.data_ptr<scalar_t>();
    const scalar_t* gp = g.data_ptr<scalar_t>();
    scalar_t* acc = partial.data_ptr<scalar_t>();
    at::parallel_for(0, n_out, 256, [&](int64_t b, int64_t e) {
      const int64_t tid = at::get_thread_num();
      TORCH_INTERNAL_ASSERT(tid >= 0 && tid < threads, "sparse: thread ", tid, " of ", threads);
      detail::blocked_weight_grad(xp, c_in, table.data(), K, gp, c_out, b, e, ldw,
                                  acc + tid * K * c_in * ldw);
    });
  });
  return partial.sum(0).narrow(2, 0, c_out).contiguous();
}

bool& bf16_requested_flag() {
  thread_local bool requested = false;
  return requested;
}

// Float rows [n, c] -> bf16 pairs [n, ceil(c / 2)] (int32 storage), a zero channel after an odd c.
at::Tensor to_bf16_pairs(const at::Tensor& x) {
  const at::Tensor even = x.size(1) % 2 == 0 ? x : at::constant_pad_nd(x, {0, 1});
  const int64_t n = even.size(0), pairs = even.size(1) / 2;
  at::Tensor out = at::empty({n, pairs}, at::TensorOptions().dtype(at::kInt));
  const float* src = even.data_ptr<float>();
  auto* dst = reinterpret_cast<uint16_t*>(out.data_ptr<int32_t>());
  at::parallel_for(0, n, 4096, [&](int64_t b, int64_t e) {
    detail::floats_to_bf16(src + b * 2 * pairs, (e - b) * 2 * pairs, dst + b * 2 * pairs);
  });
  return out;
}

// out[j] = sum_k x[table_k[j]] · W_k on bf16 pairs (conv_kernels.h: rows_gemm_bf16), float out.
// w [K, c_in, c_out] float.
at::Tensor bf16_apply(const at::Tensor& x, const at::Tensor& w, const MapView& v) {
  const int64_t K = v.K, c_out = w.size(2), n_dst = v.rows(/*forward=*/true);
  const int64_t ldw = (c_out + 15) / 16 * 16;
  const at::Tensor xb = to_bf16_pairs(x);
  const int64_t pairs = xb.size(1);
  // [K, 2 * pairs, ldw] zero-padded, then channel pairs interleaved per column:
  // [K, pairs, ldw, 2] -> bf16 pairs [K, pairs, ldw].
  const at::Tensor wp = at::constant_pad_nd(w, {0, ldw - c_out, 0, 2 * pairs - w.size(1)})
                            .view({K, pairs, 2, ldw})
                            .transpose(2, 3)
                            .contiguous();
  at::Tensor wb = at::empty({K, pairs, ldw}, at::TensorOptions().dtype(at::kInt));
  detail::floats_to_bf16(wp.data_ptr<float>(), wp.numel(), reinterpret_cast<uint16_t*>(wb.data_ptr<int32_t>()));
  const at::Tensor zero = at::zeros({pairs}, at::TensorOptions().dtype(at::kInt));
  at::Tensor out = empty_features(n_dst, c_out, x);
  const std::vector<const int32_t*> table = v.table(/*forward=*/true);
  const auto* src = reinterpret_cast<const uint32_t*>(xb.data_ptr<int32_t>());
  const auto* wt = reinterpret_cast<const uint32_t*>(wb.data_ptr<int32_t>());
  const auto* z = reinterpret_cast<const uint32_t*>(zero.data_ptr<int32_t>());
  float* o = out.data_ptr<float>();
  at::parallel_for(0, n_dst, 256, [&](int64_t b, int64_t e) {
    detail::rows_gemm_bf16(src, pairs, table.data(), K, wt, ldw, c_out, b, e, z, o);
  });
  return out;
}

class SparseConvFunction : public torch::autograd::Function<SparseConvFunction> {
 public:
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& features,
                            const at::Tensor& weight, const KernelMapPtr& map,
                            ConvAlgorithm algorithm, ConvBackend backend) {
    MapView v = view_of(*map);
    at::Tensor x = features.contiguous();
    at::Tensor w = weight.contiguous();
    const int64_t c_out = w.size(2);
    const bool simd = use_simd(backend);
    const bool fused = use_fused(algorithm, v.pairs(), v.K, v.n_out, simd);
    at::Tensor out =
        simd
            ? tiled_apply(x, padded_weight(w), c_out, v, /*forward=*/true, fused)
            : apply_map(x, w.view({v.K * w.size(1), c_out}), c_out, v, /*forward=*/true, fused);
    save_view(ctx, v);
    ctx->saved_data["algorithm"] = static_cast<int64_t>(algorithm);
    ctx->saved_data["backend"] = static_cast<int64_t>(backend);
    ctx->save_for_backward({x, w});
    return out;
  }

  static tensor_list backward(AutogradContext* ctx, tensor_list grads) {
    const MapView v = load_view(ctx);
    const auto algorithm = static_cast<ConvAlgorithm>(ctx->saved_data["algorithm"].toInt());
    const bool simd = use_simd(static_cast<ConvBackend>(ctx->saved_data["backend"].toInt()));
    const auto saved = ctx->get_saved_variables();
    const at::Tensor& x = saved[0];
    const at::Tensor& w = saved[1];
    at::Tensor g = grads[0].contiguous();
    const int64_t c_in = w.size(1), c_out = w.size(2);
    at::Tensor dx, dw;
    if (ctx->needs_input_grad(0)) {
      // Transposed weights [K, c_out, c_in], applied through the reverse table.
      at::Tensor wt = w.transpose(1, 2).contiguous();
      const bool fused = use_fused(algorithm, v.pairs(), v.K, v.n_in, simd);
      dx = simd ? tiled_apply(g, padded_weight(wt), c_in, v, /*forward=*/false, fused)
                : apply_map(g, wt.view({v.K * c_out, c_in}), c_in, v, /*forward=*/false, fused);
    }
    if (ctx->needs_input_grad(1))
      dw = simd ? tiled_weight_grad(x, g, v)
                : weight_grad(x, g, v, use_fused(algorithm, v.pairs(), v.K, v.n_out, false));
    return {dx, dw, at::Tensor(), at::Tensor(), at::Tensor()};
  }
};

void check_conv_inputs(const SparseTensor& x, const at::Tensor& weight, const at::Tensor& bias,
                       int64_t kernel_size) {
  TORCH_CHECK(x.defined(), "sparse: convolution of an undefined tensor");
  TORCH_CHECK(kernel_size >= 1 && kernel_size <= 7, "sparse: kernel size must be in [1, 7], got ",
              kernel_size);
  const int64_t K = kernel_size * kernel_size * kernel_size;
  TORCH_CHECK(weight.dim() == 3 && weight.size(0) == K && weight.size(1) == x.channels(),
              "sparse: weight must be [", K, ", ", x.channels(), ", C_out], got ", weight.sizes());
  TORCH_CHECK(weight.scalar_type() == x.features().scalar_type(), "sparse: weight dtype ",
              weight.scalar_type(), " differs from the features' ", x.features().scalar_type());
  TORCH_CHECK(weight.device() == x.device(), "sparse: weight on ", weight.device(),
              ", features on ", x.device());
  if (bias.defined())
    TORCH_CHECK(bias.dim() == 1 && bias.size(0) == weight.size(2), "sparse: bias must be [",
                weight.size(2), "], got ", bias.sizes());
}

SparseTensor finish_conv(const SparseTensor& x, const at::Tensor& weight, const at::Tensor& bias,
                         const CoordinateSetPtr& out_set, bool transposed,
                         const ConvOptions& options) {
  KernelMapPtr map = x.manager()->kernel_map(x.coordinate_set(), out_set, options.kernel_size(),
                                             transposed);
  at::Tensor f = conv_features(x.features(), weight, map, options.algorithm(), options.backend());
  if (bias.defined()) f.add_(bias);  // in place: f is this op's own fresh output
  return SparseTensor(f, out_set, x.manager());
}

}  // namespace

std::vector<std::string> simd_targets() {
  std::vector<std::string> out;
  for (const detail::KernelTarget& t : detail::kernel_targets()) out.emplace_back(t.name);
  return out;
}

std::string simd_target() {
  apply_environment();
  return detail::dispatched_kernel_target().name;
}

void set_simd_target(const std::string& name) {
  // The environment first, so that it cannot override this call later.
  apply_environment();
  apply_target(name, "set_simd_target");
}

AxpyKernel simd_axpy() {
  apply_environment();
  return detail::axpy_f32_kernel();
}

at::Tensor conv_features(const at::Tensor& features, const at::Tensor& weight,
                         const KernelMapPtr& map, ConvAlgorithm algorithm, ConvBackend backend) {
  TORCH_CHECK(map != nullptr, "sparse: undefined kernel map");
  TORCH_CHECK(features.dim() == 2 && features.size(0) == map->n_in, "sparse: features ",
              features.sizes(), " for a kernel map with ", map->n_in, " inputs");
  TORCH_CHECK(weight.dim() == 3 && weight.size(0) == map->kernel_volume &&
                  weight.size(1) == features.size(1),
              "sparse: weight ", weight.sizes(), " for ", map->kernel_volume, " offsets and ",
              features.size(1), " input channels");
  const bool records_gradient =
      at::GradMode::is_enabled() && (features.requires_grad() || weight.requires_grad());
  if (!records_gradient && bf16_requested_flag() && features.scalar_type() == at::kFloat &&
      weight.size(2) > 1 && use_simd(backend) && bf16_inference_available()) {
    const MapView v = view_of(*map);
    if (use_fused(algorithm, v.pairs(), v.K, v.n_out, /*simd=*/true))
      return bf16_apply(features.contiguous(), weight.contiguous(), v);
  }
  return SparseConvFunction::apply(features, weight, map, algorithm, backend);
}

Bf16InferenceGuard::Bf16InferenceGuard(bool enabled) : previous_(bf16_requested_flag()) {
  bf16_requested_flag() = enabled;
}

Bf16InferenceGuard::~Bf16InferenceGuard() { bf16_requested_flag() = previous_; }

bool bf16_inference_requested() { return bf16_requested_flag(); }

bool bf16_inference_available() {
  apply_environment();
  return detail::bf16_kernels_available();
}

SparseTensor conv3d(const SparseTensor& x, const at::Tensor& weight, const at::Tensor& bias,
                    const ConvOptions& options) {
  check_conv_inputs(x, weight, bias, options.kernel_size());
  TORCH_CHECK(options.stride() >= 1, "sparse: stride must be >= 1, got ", options.stride());
  CoordinateSetPtr out = options.stride() == 1
                             ? x.coordinate_set()
                             : x.manager()->downsample(x.coordinate_set(), options.stride());
  return finish_conv(x, weight, bias, out, /*transposed=*/false, options);
}

SparseTensor conv_transpose3d(const SparseTensor& x, const at::Tensor& weight,
                              const at::Tensor& bias, const ConvOptions& options,
                              const CoordinateSetPtr& target) {
  check_conv_inputs(x, weight, bias, options.kernel_size());
  const int64_t S = options.stride();
  TORCH_CHECK(S >= 1 && x.stride() % S == 0, "sparse: transposed stride ", S,
              " must divide the tensor stride ", x.stride());
  CoordinateSetPtr out = target;
  if (out) {
    TORCH_CHECK(out->stride == x.stride() / S, "sparse: target has stride ", out->stride,
                ", expected ", x.stride() / S);
  } else if (S == 1) {
    out = x.coordinate_set();
  } else {
    out = x.manager()->parent(x.coordinate_set(), S);
    if (!out) {
      TORCH_CHECK(S == 2, "sparse: no target coordinates for transposed stride ", S,
                  " (children are generated for stride 2 only)");
      out = x.manager()->expand(x.coordinate_set(), 2, 2);
    }
  }
  return finish_conv(x, weight, bias, out, /*transposed=*/true, options);
}

SparseTensor generative_conv_transpose3d(const SparseTensor& x, const at::Tensor& weight,
                                         const at::Tensor& bias, const ConvOptions& options,
                                         const at::Tensor& region) {
  check_conv_inputs(x, weight, bias, options.kernel_size());
  const int64_t S = options.stride();
  TORCH_CHECK(S >= 1 && x.stride() % S == 0, "sparse: transposed stride ", S,
              " must divide the tensor stride ", x.stride());
  CoordinateSetPtr out = x.manager()->expand(x.coordinate_set(), options.kernel_size(), S, region);
  return finish_conv(x, weight, bias, out, /*transposed=*/true, options);
}

at::Tensor weight_from_dense(const at::Tensor& w) {
  TORCH_CHECK(w.dim() == 5 && w.size(2) == w.size(3) && w.size(3) == w.size(4),
              "sparse: dense conv weight must be [C_out, C_in, k, k, k], got ", w.sizes());
  const int64_t k = w.size(2);
  return w.permute({2, 3, 4, 1, 0}).reshape({k * k * k, w.size(1), w.size(0)}).contiguous();
}

at::Tensor weight_from_dense_transposed(const at::Tensor& w) {
  TORCH_CHECK(w.dim() == 5 && w.size(2) == w.size(3) && w.size(3) == w.size(4),
              "sparse: dense transposed conv weight must be [C_in, C_out, k, k, k], got ",
              w.sizes());
  const int64_t k = w.size(2);
  return w.permute({2, 3, 4, 0, 1}).reshape({k * k * k, w.size(0), w.size(1)}).contiguous();
}

// ---------------------------------------------------------------------------------------------
// Structure ops

SparseTensor prune(const SparseTensor& x, const at::Tensor& mask) {
  TORCH_CHECK(mask.dim() == 1 && mask.size(0) == x.size() && mask.scalar_type() == at::kBool,
              "sparse: prune mask must be bool [", x.size(), "], got ", mask.scalar_type(), " ",
              mask.sizes());
  at::Tensor idx = mask.nonzero().squeeze(1);
  CoordinateSetPtr set = make_coordinate_set(x.coordinates().index_select(0, idx), x.stride());
  return SparseTensor(x.features().index_select(0, idx), set, x.manager());
}

namespace {
struct Aligned {
  CoordinateSetPtr set;
  at::Tensor fa, fb;
};
Aligned align(const SparseTensor& a, const SparseTensor& b) {
  TORCH_CHECK(a.defined() && b.defined(), "sparse: union of undefined tensors");
  TORCH_CHECK(a.stride() == b.stride(), "sparse: union of tensor strides ", a.stride(), " and ",
              b.stride());
  TORCH_CHECK(a.features().scalar_type() == b.features().scalar_type(), "sparse: union of ",
              a.features().scalar_type(), " and ", b.features().scalar_type(), " features");
  if (a.coordinate_set()->id == b.coordinate_set()->id)
    return {a.coordinate_set(), a.features(), b.features()};
  UnionResult u = union_coordinates(*a.coordinate_set(), *b.coordinate_set());
  const int64_t n = u.set->size();
  at::Tensor fa = a.features();
  if (n > a.size())
    fa = at::cat({fa, at::zeros({n - a.size(), a.channels()}, fa.options())}, 0);
  at::Tensor fb = at::zeros({n, b.channels()}, b.features().options()).index_put({u.rows_b}, b.features());
  return {u.set, fa, fb};
}
}  // namespace

SparseTensor cat(const SparseTensor& a, const SparseTensor& b) {
  Aligned u = align(a, b);
  return SparseTensor(at::cat({u.fa, u.fb}, 1), u.set, a.manager());
}

SparseTensor add(const SparseTensor& a, const SparseTensor& b) {
  TORCH_CHECK(a.channels() == b.channels(), "sparse: add of ", a.channels(), " and ", b.channels(),
              " channels");
  Aligned u = align(a, b);
  return SparseTensor(u.fa + u.fb, u.set, a.manager());
}

// ---------------------------------------------------------------------------------------------
// Normalisation and activations

SparseTensor batch_norm(const SparseTensor& x, const at::Tensor& weight, const at::Tensor& bias,
                        const at::Tensor& running_mean, const at::Tensor& running_var,
                        bool training, double momentum, double eps) {
  return x.with_features(at::batch_norm(x.features(), weight, bias, running_mean, running_var,
                                        training, momentum, eps, /*cudnn_enabled=*/false));
}

namespace {

/// Whether the batch column of x holds one item only (every voxel in item 0).
bool single_item(const SparseTensor& x) { return x.coordinate_set()->batches() == 1; }

bool records_gradient(std::initializer_list<const at::Tensor*> tensors) {
  if (!at::GradMode::is_enabled()) return false;
  for (const at::Tensor* t : tensors)
    if (t->defined() && t->requires_grad()) return true;
  return false;
}

// Rows per block of the statistics pass: partial sums per block, added in block order.
constexpr int64_t kNormRows = 2048;

/// The fused inference path of instance_norm / instance_norm_relu on one batch item:
/// y = act((f - mean) * scale + bias [+ residual]), scale = weight / sqrt(var + eps).
template <typename T>
void fused_instance_norm(const T* f, int64_t n, int64_t c, const T* weight, const T* bias, double eps,
                         const T* residual, bool relu, T* y) {
  const int64_t blocks = (n + kNormRows - 1) / kNormRows;
  std::vector<double> partial(static_cast<size_t>(blocks * 2 * c), 0.0);
  at::parallel_for(0, blocks, 1, [&](int64_t b0, int64_t b1) {
    for (int64_t b = b0; b < b1; ++b) {
      double* sum = partial.data() + b * 2 * c;
      double* sq = sum + c;
      const int64_t r1 = std::min(n, (b + 1) * kNormRows);
      for (int64_t r = b * kNormRows; r < r1; ++r) {
        const T* row = f + r * c;
        for (int64_t ch = 0; ch < c; ++ch) {
          const double v = row[ch];
          sum[ch] += v;
          sq[ch] += v * v;
        }
      }
    }
  });
  std::vector<T> mean(static_cast<size_t>(c)), scale(static_cast<size_t>(c)), shift(static_cast<size_t>(c));
  for (int64_t ch = 0; ch < c; ++ch) {
    double s = 0, q = 0;
    for (int64_t b = 0; b < blocks; ++b) {
      s += partial[static_cast<size_t>(b * 2 * c + ch)];
      q += partial[static_cast<size_t>(b * 2 * c + c + ch)];
    }
    const double m = s / static_cast<double>(n);
    const double var = std::max(q / static_cast<double>(n) - m * m, 0.0);
    mean[ch] = static_cast<T>(m);
    scale[ch] = static_cast<T>((weight != nullptr ? static_cast<double>(weight[ch]) : 1.0) / std::sqrt(var + eps));
    shift[ch] = bias != nullptr ? bias[ch] : T(0);
  }
  const T* mp = mean.data();
  const T* sp = scale.data();
  const T* hp = shift.data();
  at::parallel_for(0, n, kNormRows, [&](int64_t r0, int64_t r1) {
    for (int64_t r = r0; r < r1; ++r) {
      const T* row = f + r * c;
      const T* res = residual != nullptr ? residual + r * c : nullptr;
      T* out = y + r * c;
      for (int64_t ch = 0; ch < c; ++ch) {
        T v = (row[ch] - mp[ch]) * sp[ch] + hp[ch];
        if (res != nullptr) v += res[ch];
        out[ch] = relu ? std::max(v, T(0)) : v;
      }
    }
  });
}

/// The fused path on x's features, or an undefined tensor when it does not apply (a gradient
/// to record, several batch items, an empty set).
at::Tensor try_fused_instance_norm(const SparseTensor& x, const at::Tensor& weight, const at::Tensor& bias,
                                   double eps, const at::Tensor& residual, bool relu) {
  const at::Tensor& f = x.features();
  if (x.size() == 0 || records_gradient({&f, &weight, &bias, &residual}) || !single_item(x)) return {};
  const int64_t n = x.size(), c = x.channels();
  const at::Tensor fc = f.contiguous();
  const at::Tensor w = weight.defined() ? weight.to(f.scalar_type()).contiguous() : at::Tensor();
  const at::Tensor b = bias.defined() ? bias.to(f.scalar_type()).contiguous() : at::Tensor();
  at::Tensor r;
  if (residual.defined()) {
    TORCH_CHECK(residual.sizes() == f.sizes(), "sparse: residual of shape ", residual.sizes(),
                " added to features of shape ", f.sizes());
    r = residual.to(f.scalar_type()).contiguous();
  }
  at::Tensor y = at::empty_like(fc);
  AT_DISPATCH_FLOATING_TYPES(f.scalar_type(), "sparse_instance_norm", [&] {
    fused_instance_norm<scalar_t>(fc.data_ptr<scalar_t>(), n, c, w.defined() ? w.data_ptr<scalar_t>() : nullptr,
                                  b.defined() ? b.data_ptr<scalar_t>() : nullptr, eps,
                                  r.defined() ? r.data_ptr<scalar_t>() : nullptr, relu, y.data_ptr<scalar_t>());
  });
  return y;
}

}  // namespace

SparseTensor instance_norm_relu(const SparseTensor& x, const at::Tensor& weight, const at::Tensor& bias,
                                double eps, const at::Tensor& residual) {
  if (at::Tensor y = try_fused_instance_norm(x, weight, bias, eps, residual, true); y.defined())
    return x.with_features(y);
  const SparseTensor n = instance_norm(x, weight, bias, eps);
  return x.with_features(at::relu(residual.defined() ? n.features() + residual : n.features()));
}

SparseTensor instance_norm(const SparseTensor& x, const at::Tensor& weight,
                           const at::Tensor& bias, double eps) {
  const at::Tensor& f = x.features();
  const int64_t n = x.size(), c = x.channels();
  if (n == 0) return x;
  if (at::Tensor y = try_fused_instance_norm(x, weight, bias, eps, {}, false); y.defined())
    return x.with_features(y);
  const int64_t batches = x.coordinate_set()->batches();
  if (batches == 1) {
    // One item (inference, batch-1 training): plain column reductions, which LibTorch runs
    // vectorised on all threads; the scatter_add below is serial and was ~14 % of a cpu forward.
    const at::Tensor mean = f.mean(0, /*keepdim=*/true);
    const at::Tensor centred = f - mean;
    at::Tensor y = centred * at::rsqrt((centred * centred).mean(0, /*keepdim=*/true) + eps);
    if (weight.defined()) y = y * weight;
    if (bias.defined()) y = y + bias;
    return x.with_features(y);
  }
  const at::Tensor b = x.coordinates().select(1, 0).to(at::kLong);
  at::Tensor count = at::bincount(b, {}, batches).to(f.scalar_type()).clamp_min(1).unsqueeze(1);
  at::Tensor index = b.unsqueeze(1).expand({n, c});
  at::Tensor mean = at::zeros({batches, c}, f.options()).scatter_add(0, index, f) / count;
  at::Tensor centred = f - mean.index_select(0, b);
  at::Tensor var =
      at::zeros({batches, c}, f.options()).scatter_add(0, index, centred * centred) / count;
  at::Tensor y = centred * at::rsqrt(var + eps).index_select(0, b);
  if (weight.defined()) y = y * weight;
  if (bias.defined()) y = y + bias;
  return x.with_features(y);
}

SparseTensor relu(const SparseTensor& x) { return x.with_features(at::relu(x.features())); }
SparseTensor leaky_relu(const SparseTensor& x, double negative_slope) {
  return x.with_features(at::leaky_relu(x.features(), negative_slope));
}
SparseTensor sigmoid(const SparseTensor& x) { return x.with_features(at::sigmoid(x.features())); }

// ---------------------------------------------------------------------------------------------
// Pooling

namespace {

class MaxPoolFunction : public torch::autograd::Function<MaxPoolFunction> {
 public:
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& features,
                            const KernelMapPtr& map) {
    at::Tensor x = features.contiguous();
    const int64_t K = map->kernel_volume, n_out = map->n_out, c = x.size(1);
    at::Tensor out = at::zeros({n_out, c}, x.options());
    at::Tensor arg = at::full({n_out, c}, -1, at::kInt);
    const int32_t* nbr = map->nbr.data_ptr<int32_t>();
    int32_t* a = arg.data_ptr<int32_t>();
    AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "sparse_max_pool", [&] {
      const scalar_t* xp = x.data_ptr<scalar_t>();
      scalar_t* op = out.data_ptr<scalar_t>();
      at::parallel_for(0, n_out, 1024, [&](int64_t b, int64_t e) {
        for (int64_t j = b; j < e; ++j)
          for (int64_t k = 0; k < K; ++k) {
            const int32_t i = nbr[k * n_out + j];
            if (i < 0) continue;
            for (int64_t ch = 0; ch < c; ++ch) {
              const scalar_t v = xp[i * c + ch];
              if (a[j * c + ch] < 0 || v > op[j * c + ch]) {
                op[j * c + ch] = v;
                a[j * c + ch] = i;
              }
            }
          }
      });
    });
    ctx->saved_data["arg"] = arg;
    ctx->saved_data["n_in"] = map->n_in;
    return out;
  }

  static tensor_list backward(AutogradContext* ctx, tensor_list grads) {
    at::Tensor g = grads[0].contiguous();
    at::Tensor arg = ctx->saved_data["arg"].toTensor();
    const int64_t n_in = ctx->saved_data["n_in"].toInt(), n_out = g.size(0), c = g.size(1);
    at::Tensor dx = at::zeros({n_in, c}, g.options());
    const int32_t* a = arg.data_ptr<int32_t>();
    // Windows overlap, so outputs may share an arg-max row: parallel over channels only.
    AT_DISPATCH_FLOATING_TYPES(g.scalar_type(), "sparse_max_pool_backward", [&] {
      const scalar_t* gp = g.data_ptr<scalar_t>();
      scalar_t* dp = dx.data_ptr<scalar_t>();
      at::parallel_for(0, c, 1, [&](int64_t b, int64_t e) {
        for (int64_t j = 0; j < n_out; ++j)
          for (int64_t ch = b; ch < e; ++ch) {
            const int32_t i = a[j * c + ch];
            if (i >= 0) dp[i * c + ch] += gp[j * c + ch];
          }
      });
    });
    return {dx, at::Tensor()};
  }
};

class AvgPoolFunction : public torch::autograd::Function<AvgPoolFunction> {
 public:
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& features,
                            const KernelMapPtr& map) {
    at::Tensor x = features.contiguous();
    const int64_t K = map->kernel_volume, n_out = map->n_out, c = x.size(1);
    at::Tensor out = at::zeros({n_out, c}, x.options());
    const int32_t* nbr = map->nbr.data_ptr<int32_t>();
    AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "sparse_avg_pool", [&] {
      const scalar_t* xp = x.data_ptr<scalar_t>();
      scalar_t* op = out.data_ptr<scalar_t>();
      at::parallel_for(0, n_out, 1024, [&](int64_t b, int64_t e) {
        for (int64_t j = b; j < e; ++j) {
          int64_t count = 0;
          for (int64_t k = 0; k < K; ++k) {
            const int32_t i = nbr[k * n_out + j];
            if (i < 0) continue;
            ++count;
            for (int64_t ch = 0; ch < c; ++ch) op[j * c + ch] += xp[i * c + ch];
          }
          if (count > 0)
            for (int64_t ch = 0; ch < c; ++ch) op[j * c + ch] /= static_cast<scalar_t>(count);
        }
      });
    });
    ctx->saved_data["nbr"] = map->nbr;
    ctx->saved_data["n_in"] = map->n_in;
    return out;
  }

  static tensor_list backward(AutogradContext* ctx, tensor_list grads) {
    at::Tensor g = grads[0].contiguous();
    at::Tensor nbr_t = ctx->saved_data["nbr"].toTensor();
    const int64_t n_in = ctx->saved_data["n_in"].toInt(), n_out = g.size(0), c = g.size(1);
    const int64_t K = nbr_t.size(0);
    const int32_t* nbr = nbr_t.data_ptr<int32_t>();
    at::Tensor dx = at::zeros({n_in, c}, g.options());
    AT_DISPATCH_FLOATING_TYPES(g.scalar_type(), "sparse_avg_pool_backward", [&] {
      const scalar_t* gp = g.data_ptr<scalar_t>();
      scalar_t* dp = dx.data_ptr<scalar_t>();
      std::vector<scalar_t> inv(static_cast<size_t>(n_out), 0);
      at::parallel_for(0, n_out, 4096, [&](int64_t b, int64_t e) {
        for (int64_t j = b; j < e; ++j) {
          int64_t count = 0;
          for (int64_t k = 0; k < K; ++k) count += nbr[k * n_out + j] >= 0;
          inv[j] = count > 0 ? scalar_t(1) / static_cast<scalar_t>(count) : scalar_t(0);
        }
      });
      // Per offset an input feeds at most one output: rows never collide within one k.
      for (int64_t k = 0; k < K; ++k)
        at::parallel_for(0, n_out, 4096, [&](int64_t b, int64_t e) {
          for (int64_t j = b; j < e; ++j) {
            const int32_t i = nbr[k * n_out + j];
            if (i < 0) continue;
            for (int64_t ch = 0; ch < c; ++ch) dp[i * c + ch] += gp[j * c + ch] * inv[j];
          }
        });
    });
    return {dx, at::Tensor()};
  }
};

std::pair<CoordinateSetPtr, KernelMapPtr> pool_map(const SparseTensor& x, int64_t kernel_size,
                                                   int64_t stride) {
  TORCH_CHECK(x.defined(), "sparse: pooling of an undefined tensor");
  TORCH_CHECK(kernel_size >= 1 && stride >= 1, "sparse: pooling kernel ", kernel_size,
              " and stride ", stride, " must be >= 1");
  CoordinateSetPtr out =
      stride == 1 ? x.coordinate_set() : x.manager()->downsample(x.coordinate_set(), stride);
  return {out, x.manager()->kernel_map(x.coordinate_set(), out, kernel_size, false)};
}

}  // namespace

SparseTensor max_pool3d(const SparseTensor& x, int64_t kernel_size, int64_t stride) {
  auto [out, map] = pool_map(x, kernel_size, stride);
  return SparseTensor(MaxPoolFunction::apply(x.features(), map), out, x.manager());
}

SparseTensor avg_pool3d(const SparseTensor& x, int64_t kernel_size, int64_t stride) {
  auto [out, map] = pool_map(x, kernel_size, stride);
  return SparseTensor(AvgPoolFunction::apply(x.features(), map), out, x.manager());
}

}  // namespace p3d::sparse
