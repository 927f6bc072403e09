// SPDX-License-Identifier: MIT
#include "model2d/detection_ops.h"

#include <ATen/Parallel.h>
#include <torch/csrc/autograd/custom_function.h>

#include <algorithm>
#include <cmath>
#include <numeric>

#include "sparse/ops.h"

namespace p3d::model2d {

torch::Tensor box_area(const torch::Tensor& b) {
  return (b.select(1, 2) - b.select(1, 0)) * (b.select(1, 3) - b.select(1, 1));
}

torch::Tensor box_iou(const torch::Tensor& a, const torch::Tensor& b) {
  TORCH_CHECK(a.dim() == 2 && a.size(1) == 4 && b.dim() == 2 && b.size(1) == 4, "box_iou: expected [N,4] and [M,4], got ",
              a.sizes(), " and ", b.sizes());
  const torch::Tensor lt = torch::max(a.slice(1, 0, 2).unsqueeze(1), b.slice(1, 0, 2).unsqueeze(0));
  const torch::Tensor rb = torch::min(a.slice(1, 2, 4).unsqueeze(1), b.slice(1, 2, 4).unsqueeze(0));
  const torch::Tensor wh = (rb - lt).clamp_min(0);
  const torch::Tensor inter = wh.select(2, 0) * wh.select(2, 1);
  const torch::Tensor uni = box_area(a).unsqueeze(1) + box_area(b).unsqueeze(0) - inter;
  return inter / uni.clamp_min(1e-12);
}

torch::Tensor clip_boxes(const torch::Tensor& boxes, int64_t width, int64_t height) {
  const auto w = static_cast<double>(width), h = static_cast<double>(height);
  return torch::stack({boxes.select(1, 0).clamp(0, w), boxes.select(1, 1).clamp(0, h), boxes.select(1, 2).clamp(0, w),
                       boxes.select(1, 3).clamp(0, h)},
                      1);
}

torch::Tensor nms(const torch::Tensor& boxes_in, const torch::Tensor& scores_in, double iou_threshold) {
  TORCH_CHECK(boxes_in.dim() == 2 && boxes_in.size(1) == 4 && scores_in.dim() == 1 && scores_in.size(0) == boxes_in.size(0),
              "nms: expected boxes [N,4] and scores [N], got ", boxes_in.sizes(), " and ", scores_in.sizes());
  const int64_t n = boxes_in.size(0);
  const torch::Tensor boxes = boxes_in.detach().to(torch::kFloat).contiguous();
  const torch::Tensor scores = scores_in.detach().to(torch::kFloat).contiguous();
  const float* b = boxes.data_ptr<float>();
  const float* s = scores.data_ptr<float>();
  std::vector<int64_t> order(static_cast<size_t>(n));
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [s](int64_t i, int64_t j) { return s[i] > s[j]; });
  std::vector<char> removed(static_cast<size_t>(n), 0);
  std::vector<int64_t> keep;
  for (size_t oi = 0; oi < order.size(); ++oi) {
    const int64_t i = order[oi];
    if (removed[i]) continue;
    keep.push_back(i);
    const float* bi = b + 4 * i;
    const float area_i = (bi[2] - bi[0]) * (bi[3] - bi[1]);
    for (size_t oj = oi + 1; oj < order.size(); ++oj) {
      const int64_t j = order[oj];
      if (removed[j]) continue;
      const float* bj = b + 4 * j;
      const float w = std::max(0.0f, std::min(bi[2], bj[2]) - std::max(bi[0], bj[0]));
      const float h = std::max(0.0f, std::min(bi[3], bj[3]) - std::max(bi[1], bj[1]));
      const float inter = w * h;
      const float uni = area_i + (bj[2] - bj[0]) * (bj[3] - bj[1]) - inter;
      if (uni > 0 && inter / uni > iou_threshold) removed[j] = 1;
    }
  }
  return torch::tensor(keep, torch::kLong);
}

torch::Tensor batched_nms(const torch::Tensor& boxes, const torch::Tensor& scores, const torch::Tensor& labels,
                          double iou_threshold) {
  if (boxes.size(0) == 0) return torch::empty({0}, torch::kLong);
  // Shift each label's boxes to a disjoint region so that one NMS pass never mixes labels.
  const torch::Tensor offset = labels.to(boxes.scalar_type()) * (boxes.max() - boxes.min() + 1);
  return nms(boxes + offset.unsqueeze(1), scores, iou_threshold);
}

// ---- RoIAlign ----

namespace {

/// One coordinate of a sample point: its two neighbouring rows (or columns) and their bilinear
/// weights; invalid when the point lies outside [-1, size].
struct AxisTap {
  int64_t lo = 0, hi = 0;
  double w_lo = 0, w_hi = 0;
  bool valid = false;
};

AxisTap axis_tap(double v, int64_t size) {
  AxisTap t;
  if (v < -1.0 || v > static_cast<double>(size)) return t;
  v = std::max(v, 0.0);
  t.lo = static_cast<int64_t>(v);
  if (t.lo >= size - 1) {
    t.lo = t.hi = size - 1;
    v = static_cast<double>(t.lo);
  } else {
    t.hi = t.lo + 1;
  }
  t.w_hi = v - static_cast<double>(t.lo);
  t.w_lo = 1 - t.w_hi;
  t.valid = true;
  return t;
}

/// The sample points of all RoIs. Bilinear sampling is separable: sample (iy, ix) of bin
/// (ph, pw) has its y from bin row ph and its x from bin column pw alone, so the table stores
/// P * sr taps per axis and RoI (not P^2 * sr^2 * 4 offsets and weights, which for 256 RoIs
/// would be a fresh 13 MB on every call).
struct SampleTable {
  std::vector<AxisTap> y, x;   // [R, P, sr]
  std::vector<int64_t> batch;  // [R]
  int64_t P = 0, sr = 0;

  /// Calls f(pixel offset in the H*W plane, weight) for the taps of bin (ph, pw) of RoI k, in
  /// the order sample (iy, ix), then (lo, lo), (lo, hi), (hi, lo), (hi, hi); samples outside
  /// the map and zero weights are skipped (they add nothing).
  template <typename F>
  void for_each_tap(int64_t k, int64_t ph, int64_t pw, int64_t W, F&& f) const {
    for (int64_t iy = 0; iy < sr; ++iy) {
      const AxisTap& ty = y[(k * P + ph) * sr + iy];
      if (!ty.valid) continue;
      for (int64_t ix = 0; ix < sr; ++ix) {
        const AxisTap& tx = x[(k * P + pw) * sr + ix];
        if (!tx.valid) continue;
        const double w[4] = {ty.w_lo * tx.w_lo, ty.w_lo * tx.w_hi, ty.w_hi * tx.w_lo, ty.w_hi * tx.w_hi};
        const int64_t o[4] = {ty.lo * W + tx.lo, ty.lo * W + tx.hi, ty.hi * W + tx.lo, ty.hi * W + tx.hi};
        for (int i = 0; i < 4; ++i)
          if (w[i] != 0) f(o[i], w[i]);
      }
    }
  }
};

SampleTable make_table(const torch::Tensor& rois, int64_t H, int64_t W, int64_t P, double scale, int64_t sr) {
  const torch::Tensor r = rois.detach().to(torch::kDouble).contiguous();
  const double* rp = r.data_ptr<double>();
  const int64_t R = rois.size(0);
  SampleTable t;
  t.P = P;
  t.sr = sr;
  t.y.resize(static_cast<size_t>(R * P * sr));
  t.x.resize(t.y.size());
  t.batch.resize(static_cast<size_t>(R));
  for (int64_t k = 0; k < R; ++k) {
    const double* q = rp + 5 * k;
    t.batch[k] = static_cast<int64_t>(q[0]);
    const double x0 = q[1] * scale - 0.5, y0 = q[2] * scale - 0.5;
    const double bw = (q[3] - q[1]) * scale / P, bh = (q[4] - q[2]) * scale / P;
    for (int64_t p = 0; p < P; ++p)
      for (int64_t i = 0; i < sr; ++i) {
        t.y[(k * P + p) * sr + i] = axis_tap(y0 + p * bh + (i + 0.5) * bh / sr, H);
        t.x[(k * P + p) * sr + i] = axis_tap(x0 + p * bw + (i + 0.5) * bw / sr, W);
      }
  }
  return t;
}

// Both kernels work on channels-last (NHWC) maps: every bilinear tap is then one axpy over the
// C contiguous channels of a pixel, and the RoI features come out in the layout the heads'
// convolutions run fastest in. Taps are accumulated in the input's precision, in a fixed order.

// y += a * x over n elements. Float (training and inference) runs on the SIMD target of the
// sparse kernels (sparse::simd_axpy(): AVX-512, AVX2, ..., the one P3D_SIMD_TARGET or
// set_simd_target() names), so tests and benchmarks reach each target's code on any CPU that has
// it; vectors carry RoIAlign, ~5x faster than scalar code on 256-channel maps. Double (the
// float64 gradient checks) is a plain loop.
struct Axpy {
  sparse::AxpyKernel f32 = sparse::simd_axpy();
  void operator()(float* y, const float* x, float a, int64_t n) const { f32(y, x, a, n); }
  void operator()(double* y, const double* x, double a, int64_t n) const {
    for (int64_t i = 0; i < n; ++i) y[i] += a * x[i];
  }
};

template <typename T>
void roi_align_forward_kernel(const T* in, T* out, const SampleTable& t, int64_t R, int64_t C, int64_t H, int64_t W) {
  const int64_t P = t.P, bins = P * P;
  const T norm = static_cast<T>(1.0 / static_cast<double>(t.sr * t.sr));
  const Axpy axpy;
  at::parallel_for(0, R * bins, 1, [&](int64_t begin, int64_t end) {
    for (int64_t kb = begin; kb < end; ++kb) {
      const int64_t k = kb / bins, bin = kb % bins;
      const T* image = in + t.batch[k] * H * W * C;
      T* o = out + kb * C;
      std::fill(o, o + C, T(0));
      t.for_each_tap(k, bin / P, bin % P, W,
                     [&](int64_t offset, double w) { axpy(o, image + offset * C, static_cast<T>(w), C); });
      for (int64_t c = 0; c < C; ++c) o[c] *= norm;
    }
  });
}

template <typename T>
void roi_align_backward_kernel(const T* grad_out, T* grad_in, const SampleTable& t, int64_t R, int64_t C, int64_t H,
                               int64_t W) {
  const int64_t P = t.P, bins = P * P;
  const T norm = static_cast<T>(1.0 / static_cast<double>(t.sr * t.sr));
  const Axpy axpy;
  // Parallel over channel ranges: each thread owns its channels of every pixel, so the scatter
  // needs no atomics.
  at::parallel_for(0, C, 16, [&](int64_t c0, int64_t c1) {
    std::vector<T> gb(static_cast<size_t>(c1 - c0));
    for (int64_t kb = 0; kb < R * bins; ++kb) {
      const int64_t k = kb / bins, bin = kb % bins;
      T* image = grad_in + t.batch[k] * H * W * C + c0;
      const T* g = grad_out + kb * C + c0;
      bool any = false;
      for (int64_t c = 0; c < c1 - c0; ++c) any |= (gb[c] = g[c] * norm) != 0;
      if (!any) continue;
      t.for_each_tap(k, bin / P, bin % P, W,
                     [&](int64_t offset, double w) { axpy(image + offset * C, gb.data(), static_cast<T>(w), c1 - c0); });
    }
  });
}

class RoIAlignFunction : public torch::autograd::Function<RoIAlignFunction> {
 public:
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& input, const torch::Tensor& rois,
                               int64_t P, double scale, int64_t sr) {
    const torch::Tensor x = input.contiguous(at::MemoryFormat::ChannelsLast);
    const int64_t N = x.size(0), C = x.size(1), H = x.size(2), W = x.size(3), R = rois.size(0);
    const SampleTable table = make_table(rois, H, W, P, scale, sr);
    for (int64_t b : table.batch) TORCH_CHECK(b >= 0 && b < N, "roi_align: batch index ", b, " outside [0, ", N, ")");
    // [R, C, P, P] in channels-last memory (a permuted view of [R, P, P, C]).
    torch::Tensor out = torch::empty({R, P, P, C}, x.options()).permute({0, 3, 1, 2});
    AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "roi_align_forward", [&] {
      roi_align_forward_kernel<scalar_t>(x.data_ptr<scalar_t>(), out.data_ptr<scalar_t>(), table, R, C, H, W);
    });
    ctx->saved_data["sizes"] = x.sizes().vec();
    ctx->saved_data["P"] = P;
    // The sample table is rebuilt from the RoIs in backward (cheap next to the kernel).
    ctx->saved_data["scale"] = scale;
    ctx->saved_data["sr"] = sr;
    ctx->save_for_backward({rois});
    return out;
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    const auto sizes = ctx->saved_data["sizes"].toIntVector();
    const int64_t P = ctx->saved_data["P"].toInt(), sr = ctx->saved_data["sr"].toInt();
    const double scale = ctx->saved_data["scale"].toDouble();
    const torch::Tensor rois = ctx->get_saved_variables()[0];
    const torch::Tensor g = grads[0].contiguous(at::MemoryFormat::ChannelsLast);
    const int64_t C = sizes[1], H = sizes[2], W = sizes[3], R = rois.size(0);
    const SampleTable table = make_table(rois, H, W, P, scale, sr);
    torch::Tensor grad_in = torch::zeros({sizes[0], H, W, C}, g.options()).permute({0, 3, 1, 2});
    AT_DISPATCH_FLOATING_TYPES(g.scalar_type(), "roi_align_backward", [&] {
      roi_align_backward_kernel<scalar_t>(g.data_ptr<scalar_t>(), grad_in.data_ptr<scalar_t>(), table, R, C, H, W);
    });
    return {grad_in, torch::Tensor(), torch::Tensor(), torch::Tensor(), torch::Tensor()};
  }
};

}  // namespace

torch::Tensor roi_align(const torch::Tensor& input, const torch::Tensor& rois, int64_t output_size, double spatial_scale,
                        int64_t sampling_ratio) {
  TORCH_CHECK(input.dim() == 4, "roi_align: input must be [N, C, H, W], got ", input.sizes());
  TORCH_CHECK(rois.dim() == 2 && rois.size(1) == 5, "roi_align: rois must be [R, 5], got ", rois.sizes());
  TORCH_CHECK(output_size > 0 && sampling_ratio > 0, "roi_align: output_size and sampling_ratio must be positive, got ",
              output_size, ", ", sampling_ratio);
  return RoIAlignFunction::apply(input, rois.detach(), output_size, spatial_scale, sampling_ratio);
}

// ---- box coding, anchors, matching, sampling ----

torch::Tensor BoxCoder::encode(const torch::Tensor& target, const torch::Tensor& ref) const {
  const torch::Tensor pw = ref.select(1, 2) - ref.select(1, 0), ph = ref.select(1, 3) - ref.select(1, 1);
  const torch::Tensor px = ref.select(1, 0) + 0.5 * pw, py = ref.select(1, 1) + 0.5 * ph;
  const torch::Tensor gw = target.select(1, 2) - target.select(1, 0), gh = target.select(1, 3) - target.select(1, 1);
  const torch::Tensor gx = target.select(1, 0) + 0.5 * gw, gy = target.select(1, 1) + 0.5 * gh;
  return torch::stack({weights[0] * (gx - px) / pw, weights[1] * (gy - py) / ph, weights[2] * torch::log(gw / pw),
                       weights[3] * torch::log(gh / ph)},
                      1);
}

torch::Tensor BoxCoder::decode(const torch::Tensor& deltas, const torch::Tensor& ref) const {
  const int64_t n = deltas.size(0);
  const torch::Tensor d = deltas.reshape({n, -1, 4});
  const torch::Tensor pw = (ref.select(1, 2) - ref.select(1, 0)).unsqueeze(1);
  const torch::Tensor ph = (ref.select(1, 3) - ref.select(1, 1)).unsqueeze(1);
  const torch::Tensor px = ref.select(1, 0).unsqueeze(1) + 0.5 * pw, py = ref.select(1, 1).unsqueeze(1) + 0.5 * ph;
  const torch::Tensor dx = d.select(2, 0) / weights[0], dy = d.select(2, 1) / weights[1];
  const torch::Tensor dw = (d.select(2, 2) / weights[2]).clamp_max(clip), dh = (d.select(2, 3) / weights[3]).clamp_max(clip);
  const torch::Tensor cx = dx * pw + px, cy = dy * ph + py, w = torch::exp(dw) * pw, h = torch::exp(dh) * ph;
  return torch::stack({cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h}, 2).reshape({n, -1});
}

torch::Tensor make_anchors(int64_t fh, int64_t fw, double stride, const std::vector<double>& sizes,
                           const std::vector<double>& ratios) {
  std::vector<float> base;
  for (double s : sizes)
    for (double r : ratios) {
      const double w = s / std::sqrt(r), h = s * std::sqrt(r);
      base.insert(base.end(), {static_cast<float>(-w / 2), static_cast<float>(-h / 2), static_cast<float>(w / 2),
                               static_cast<float>(h / 2)});
    }
  const auto A = static_cast<int64_t>(sizes.size() * ratios.size());
  const torch::Tensor b = torch::tensor(base).reshape({1, A, 4});
  const torch::Tensor xs = (torch::arange(fw, torch::kFloat) + 0.5) * stride;
  const torch::Tensor ys = (torch::arange(fh, torch::kFloat) + 0.5) * stride;
  const auto grid = torch::meshgrid({ys, xs}, "ij");
  const torch::Tensor cy = grid[0].reshape({-1}), cx = grid[1].reshape({-1});
  const torch::Tensor shifts = torch::stack({cx, cy, cx, cy}, 1).unsqueeze(1);  // [HW, 1, 4]
  return (shifts + b).reshape({-1, 4});
}

torch::Tensor match_boxes(const torch::Tensor& iou, int64_t num_columns, double high, double low, bool allow_low_quality) {
  if (iou.size(0) == 0) return torch::full({num_columns}, -1, torch::kLong);
  const auto [best, idx] = iou.max(0);
  torch::Tensor matched = idx.clone();
  matched.masked_fill_(best < low, -1);
  matched.masked_fill_((best >= low) & (best < high), -2);
  if (allow_low_quality) {
    const torch::Tensor best_per_row = std::get<0>(iou.max(1));  // [G]
    // (row, column) pairs reaching their row's best IoU (> 0: rows with no overlap stay out).
    const torch::Tensor hits = ((iou == best_per_row.unsqueeze(1)) & (best_per_row.unsqueeze(1) > 0)).nonzero();
    const torch::Tensor cols = hits.select(1, 1);
    matched.index_put_({cols}, idx.index({cols}));
  }
  return matched;
}

std::pair<torch::Tensor, torch::Tensor> sample_labels(const torch::Tensor& labels, int64_t batch, double positive_fraction,
                                                      c10::optional<at::Generator> generator) {
  const torch::Tensor pos = (labels == 1).nonzero().reshape({-1});
  const torch::Tensor neg = (labels == 0).nonzero().reshape({-1});
  const int64_t num_pos = std::min(pos.size(0), static_cast<int64_t>(batch * positive_fraction));
  const int64_t num_neg = std::min(neg.size(0), batch - num_pos);
  const torch::Tensor p = pos.index({torch::randperm(pos.size(0), generator, torch::kLong).slice(0, 0, num_pos)});
  const torch::Tensor n = neg.index({torch::randperm(neg.size(0), generator, torch::kLong).slice(0, 0, num_neg)});
  return {p, n};
}

}  // namespace p3d::model2d
