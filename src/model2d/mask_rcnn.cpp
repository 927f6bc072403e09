// SPDX-License-Identifier: MIT
#include "model2d/mask_rcnn.h"

#include <ATen/CPUGeneratorImpl.h>
#include <torch/nn/functional/loss.h>
#include <torch/nn/init.h>

#include <ATen/Parallel.h>

#include "model2d/autocast.h"

#include <algorithm>
#include <cmath>

#include "core/module_state.h"
#include "model2d/backbone2d.h"
#include "model2d/detection_ops.h"

namespace p3d::model2d {

namespace F = torch::nn::functional;

namespace {

torch::nn::Sequential make_stage(const MaskRcnnOptions& o, int64_t first_stride) {
  torch::nn::Sequential s;
  int64_t in = o.in_channels;
  for (int64_t i = 0; i < o.head_blocks; ++i) {
    s->push_back(Bottleneck(in, o.head_bottleneck, o.head_channels, i == 0 ? first_stride : 1));
    in = o.head_channels;
  }
  return s;
}

torch::Tensor zero_of(const torch::Tensor& t) { return t.sum() * 0; }

torch::Tensor rois_of(const std::vector<torch::Tensor>& boxes) {
  std::vector<torch::Tensor> parts;
  for (size_t b = 0; b < boxes.size(); ++b)
    parts.push_back(torch::cat({torch::full({boxes[b].size(0), 1}, static_cast<float>(b)), boxes[b].to(torch::kFloat)}, 1));
  return parts.empty() ? torch::zeros({0, 5}) : torch::cat(parts, 0);
}

}  // namespace

BottleneckImpl::BottleneckImpl(int64_t in, int64_t mid, int64_t out, int64_t s)
    : in_channels(in), mid_channels(mid), out_channels(out), stride(s) {
  reset();
}

void BottleneckImpl::reset() {
  conv1 = register_module("conv1", make_conv(in_channels, mid_channels, 1));
  bn1 = register_module("bn1", make_norm(mid_channels));
  conv2 = register_module("conv2", make_conv(mid_channels, mid_channels, 3, stride));
  bn2 = register_module("bn2", make_norm(mid_channels));
  conv3 = register_module("conv3", make_conv(mid_channels, out_channels, 1));
  bn3 = register_module("bn3", make_norm(out_channels));
  if (auto ds = make_downsample(in_channels, out_channels, stride)) downsample = register_module("downsample", ds);
  torch::NoGradGuard no_grad;
  bn3->weight.zero_();  // residual branch starts at zero (see BasicBlock)
}

torch::Tensor BottleneckImpl::forward(const torch::Tensor& x) {
  // In-place relu/add on fresh norm outputs: GroupNorm's backward needs its input, not its output.
  torch::Tensor y = bn1(conv1(x)).relu_();
  y = bn2(conv2(y)).relu_();
  y = bn3(conv3(y));
  return y.add_(downsample ? downsample->forward(x) : x).relu_();
}

torch::Tensor deconv_2x2(const torch::Tensor& x, const torch::nn::ConvTranspose2dImpl& deconv) {
  const auto& o = deconv.options;
  auto all = [](const torch::ExpandingArray<2>& a, int64_t v) { return (*a)[0] == v && (*a)[1] == v; };
  const auto* padding = c10::get_if<torch::ExpandingArray<2>>(&o.padding());
  TORCH_CHECK(all(o.kernel_size(), 2) && all(o.stride(), 2) && padding && all(*padding, 0) && all(o.output_padding(), 0) &&
                  all(o.dilation(), 1) && o.groups() == 1 && o.bias(),
              "deconv_2x2: needs a 2x2 stride-2 transposed conv with bias, no padding, groups or dilation");
  TORCH_CHECK(x.dim() == 4 && x.size(1) == o.in_channels(), "deconv_2x2: expected [R, ", o.in_channels(), ", h, w], got ",
              x.sizes());
  const int64_t R = x.size(0), h = x.size(2), w = x.size(3), ci = o.in_channels(), co = o.out_channels();
  // Each input pixel writes its own 2x2 output block: out[r, :, 2y + i, 2x + j] = W[:, :, i, j]^T x[r, :, y, x] + b.
  // As one GEMM over channels-last rows: [R*h*w, ci] x [ci, (i, j, co)].
  const torch::Tensor rows = x.permute({0, 2, 3, 1}).reshape({R * h * w, ci});
  const torch::Tensor weight = deconv.weight.permute({0, 2, 3, 1}).reshape({ci, 4 * co});
  const torch::Tensor y = torch::addmm(deconv.bias.repeat({4}), rows, weight);  // [R*h*w, (i, j, co)]
  return y.view({R, h, w, 2, 2, co}).permute({0, 1, 3, 2, 4, 5}).reshape({R, 2 * h, 2 * w, co}).permute({0, 3, 1, 2});
}

torch::Tensor rpn_loss_objectness(const torch::Tensor& logits, const torch::Tensor& labels) {
  if (logits.numel() == 0) return zero_of(logits);
  return F::binary_cross_entropy_with_logits(logits, labels.to(logits.scalar_type()));
}

torch::Tensor box_regression_loss(const torch::Tensor& deltas, const torch::Tensor& targets, int64_t num_sampled,
                                  double beta) {
  if (deltas.numel() == 0 || num_sampled == 0) return zero_of(deltas);
  return torch::smooth_l1_loss(deltas, targets, at::Reduction::Sum, beta) / static_cast<double>(num_sampled);
}

torch::Tensor roi_classification_loss(const torch::Tensor& class_logits, const torch::Tensor& labels) {
  if (class_logits.size(0) == 0) return zero_of(class_logits);
  return F::cross_entropy(class_logits, labels);
}

torch::Tensor mask_loss(const torch::Tensor& mask_logits, const torch::Tensor& labels, const torch::Tensor& targets) {
  if (mask_logits.size(0) == 0) return zero_of(mask_logits);
  const torch::Tensor idx = torch::arange(mask_logits.size(0), torch::kLong);
  const torch::Tensor picked = mask_logits.index({idx, labels});  // [P, M, M]
  return F::binary_cross_entropy_with_logits(picked, targets.to(picked.scalar_type()));
}

torch::Tensor paste_masks(const torch::Tensor& mask_probs, const torch::Tensor& boxes, int64_t out_h, int64_t out_w,
                          double scale) {
  TORCH_CHECK(mask_probs.dim() == 3 && mask_probs.size(1) == mask_probs.size(2) && boxes.dim() == 2 &&
                  boxes.size(0) == mask_probs.size(0) && boxes.size(1) == 4,
              "paste_masks: expected masks [D, M, M] and boxes [D, 4], got ", mask_probs.sizes(), " and ", boxes.sizes());
  const int64_t D = mask_probs.size(0), M = mask_probs.size(1);
  torch::Tensor out = torch::zeros({D, out_h, out_w});
  if (D == 0) return out;
  const torch::Tensor masks = mask_probs.detach().to(torch::kFloat).contiguous();
  const torch::Tensor b = (boxes.detach().to(torch::kFloat) * scale).contiguous();  // output pixels
  const float* mp = masks.data_ptr<float>();
  const float* bp = b.data_ptr<float>();
  float* op = out.data_ptr<float>();
  // Per axis: the box coordinate u in [-1, 1] of each pixel centre, and from it the mask cell
  // (align_corners = false, clamped to the edge cells). Pixels whose centre lies outside the box
  // stay 0 and are never visited, so the cost is the boxes' area, not D * out_h * out_w.
  struct Tap {
    int64_t i0, i1;
    float t;
  };
  auto taps = [M](int64_t n, float lo, float hi, std::vector<Tap>& out_taps, int64_t& first) {
    const float size = std::max(hi - lo, 1e-6f);
    out_taps.clear();
    first = -1;
    for (int64_t p = 0; p < n; ++p) {
      const float u = (static_cast<float>(p) + 0.5f - lo) / size * 2 - 1;
      if (std::abs(u) > 1) {
        if (first >= 0) break;  // u grows with p: the inside pixels are one run
        continue;
      }
      if (first < 0) first = p;
      const float x = std::min(static_cast<float>(M - 1), std::max(((u + 1) * static_cast<float>(M) - 1) / 2, 0.0f));
      const auto i0 = static_cast<int64_t>(x);
      out_taps.push_back({i0, std::min(i0 + 1, M - 1), x - static_cast<float>(i0)});
    }
  };
  at::parallel_for(0, D, 1, [&](int64_t begin, int64_t end) {
    std::vector<Tap> tx, ty;
    for (int64_t d = begin; d < end; ++d) {
      const float* box = bp + 4 * d;
      int64_t x_first = 0, y_first = 0;
      taps(out_w, box[0], box[2], tx, x_first);
      taps(out_h, box[1], box[3], ty, y_first);
      const float* m = mp + d * M * M;
      for (size_t j = 0; j < ty.size(); ++j) {
        const float* r0 = m + ty[j].i0 * M;
        const float* r1 = m + ty[j].i1 * M;
        const float wy = ty[j].t;
        float* row = op + (d * out_h + y_first + static_cast<int64_t>(j)) * out_w + x_first;
        for (size_t i = 0; i < tx.size(); ++i) {
          const float wx = tx[i].t;
          const float top = (1 - wx) * r0[tx[i].i0] + wx * r0[tx[i].i1];
          const float bottom = (1 - wx) * r1[tx[i].i0] + wx * r1[tx[i].i1];
          row[i] = (1 - wy) * top + wy * bottom;
        }
      }
    }
  });
  return out;
}

MaskRcnnImpl::MaskRcnnImpl(MaskRcnnOptions options_) : options(std::move(options_)) { reset(); }

void MaskRcnnImpl::reset() {
  const auto& o = options;
  TORCH_CHECK(o.num_classes >= 2, "MaskRcnn: num_classes must be >= 2, got ", o.num_classes);
  TORCH_CHECK(o.mask_stage_stride == 1 || o.mask_stage_stride == 2, "MaskRcnn: mask_stage_stride must be 1 or 2, got ",
              o.mask_stage_stride);
  const int64_t A = o.num_anchors();
  rpn_conv = register_module("rpn_conv", make_conv(o.in_channels, o.in_channels, 3, 1, true));
  rpn_objectness = register_module("rpn_objectness", make_conv(o.in_channels, A, 1, 1, true));
  rpn_deltas = register_module("rpn_deltas", make_conv(o.in_channels, 4 * A, 1, 1, true));
  box_stage = register_module("box_stage", make_stage(o, 2));
  cls_score = register_module("cls_score", torch::nn::Linear(o.head_channels, o.num_classes));
  bbox_pred = register_module("bbox_pred", torch::nn::Linear(o.head_channels, 4 * o.num_classes));
  mask_stage = register_module("mask_stage", make_stage(o, o.mask_stage_stride));
  mask_deconv = register_module(
      "mask_deconv", torch::nn::ConvTranspose2d(torch::nn::ConvTranspose2dOptions(o.head_channels, o.head_channels / 2, 2).stride(2)));
  mask_logits = register_module("mask_logits", make_conv(o.head_channels / 2, o.num_classes, 1, 1, true));
  mask_laterals.clear();
  for (const auto& f : o.mask_fine) {
    TORCH_CHECK(f.channels > 0 && f.stride > 0, "MaskRcnn: fine mask feature ", f.name, " needs channels and a stride");
    mask_laterals.push_back(register_module(f.name, make_conv(f.channels, o.in_channels, 1)));
  }
  if (SkipParameterInit::active()) return;  // the weights come from a file
  torch::NoGradGuard no_grad;
  for (auto& l : mask_laterals) torch::nn::init::zeros_(l->weight);
  for (auto* c : {rpn_conv.get(), rpn_objectness.get(), rpn_deltas.get()}) {
    torch::nn::init::normal_(c->weight, 0, 0.01);
    torch::nn::init::zeros_(c->bias);
  }
  torch::nn::init::normal_(cls_score->weight, 0, 0.01);
  torch::nn::init::zeros_(cls_score->bias);
  torch::nn::init::normal_(bbox_pred->weight, 0, 0.001);
  torch::nn::init::zeros_(bbox_pred->bias);
  for (auto& m : box_stage->modules(false))
    if (auto* c = m->as<torch::nn::Conv2d>()) torch::nn::init::kaiming_normal_(c->weight, 0.0, torch::kFanOut, torch::kReLU);
  for (auto& m : mask_stage->modules(false))
    if (auto* c = m->as<torch::nn::Conv2d>()) torch::nn::init::kaiming_normal_(c->weight, 0.0, torch::kFanOut, torch::kReLU);
  torch::nn::init::kaiming_normal_(mask_deconv->weight, 0.0, torch::kFanOut, torch::kReLU);
  torch::nn::init::zeros_(mask_deconv->bias);
  torch::nn::init::kaiming_normal_(mask_logits->weight, 0.0, torch::kFanOut, torch::kReLU);
  torch::nn::init::zeros_(mask_logits->bias);
}

MaskRcnnImpl::RpnOutput MaskRcnnImpl::rpn(const torch::Tensor& c4, std::array<int64_t, 2> image_size, bool training) {
  const auto& o = options;
  const int64_t B = c4.size(0), h = c4.size(2), w = c4.size(3), A = o.num_anchors();
  const torch::Tensor t = rpn_conv(c4).relu_();
  RpnOutput out;
  out.objectness = rpn_objectness(t).permute({0, 2, 3, 1}).reshape({B, -1});
  out.deltas = rpn_deltas(t).view({B, A, 4, h, w}).permute({0, 3, 4, 1, 2}).reshape({B, -1, 4});
  out.anchors = make_anchors(h, w, o.feature_stride, o.anchor_sizes, o.anchor_ratios);
  const int64_t pre = training ? o.rpn_pre_nms_train : o.rpn_pre_nms_test;
  const int64_t post = training ? o.rpn_post_nms_train : o.rpn_post_nms_test;
  torch::NoGradGuard no_grad;
  const BoxCoder coder;
  for (int64_t b = 0; b < B; ++b) {
    const torch::Tensor scores = out.objectness[b].detach();
    const int64_t k = std::min(pre, scores.size(0));
    const torch::Tensor top = std::get<1>(scores.topk(k));
    torch::Tensor boxes = coder.decode(out.deltas[b].detach().index({top}), out.anchors.index({top}));
    boxes = clip_boxes(boxes, image_size[1], image_size[0]);
    torch::Tensor s = scores.index({top});
    const torch::Tensor wh = boxes.slice(1, 2, 4) - boxes.slice(1, 0, 2);
    const torch::Tensor ok = ((wh.select(1, 0) >= 1e-3) & (wh.select(1, 1) >= 1e-3)).nonzero().reshape({-1});
    boxes = boxes.index({ok});
    s = s.index({ok});
    const torch::Tensor keep = nms(boxes, s, o.rpn_nms).slice(0, 0, post);
    out.proposals.push_back(boxes.index({keep}));
  }
  return out;
}

std::pair<torch::Tensor, torch::Tensor> MaskRcnnImpl::box_head(const torch::Tensor& c4, const torch::Tensor& rois,
                                                               bool bfloat16_autocast) {
  const torch::Tensor pooled = roi_align(c4, rois, options.roi_size, 1.0 / options.feature_stride, options.sampling_ratio);
  const Bfloat16Autocast autocast(bfloat16_autocast);
  const torch::Tensor f = box_stage->forward(pooled).mean({2, 3});
  return {cls_score(f).to(torch::kFloat), bbox_pred(f).to(torch::kFloat)};
}

torch::Tensor MaskRcnnImpl::mask_head(const torch::Tensor& c4, const torch::Tensor& rois, bool bfloat16_autocast,
                                     const std::vector<torch::Tensor>& fine) {
  const auto& o = options;
  TORCH_CHECK(fine.size() == o.mask_fine.size(), "MaskRcnn::mask_head: ", fine.size(), " fine maps for ",
              o.mask_fine.size(), " fine mask features");
  torch::Tensor pooled = roi_align(c4, rois, o.roi_size, 1.0 / o.feature_stride, o.sampling_ratio);
  const Bfloat16Autocast autocast(bfloat16_autocast);
  // The 1x1 convolution after the RoIAlign (both linear, so the same as before it): it then
  // runs on the RoIs' bins, not on the whole map.
  for (size_t i = 0; i < fine.size(); ++i)
    pooled = pooled + mask_laterals[i](roi_align(fine[i], rois, o.roi_size, 1.0 / o.mask_fine[i].stride, o.sampling_ratio));
  return mask_logits(deconv_2x2(mask_stage->forward(pooled), *mask_deconv).relu_()).to(torch::kFloat);
}

LossTerms MaskRcnnImpl::losses(const torch::Tensor& c4, std::array<int64_t, 2> image_size,
                               const std::vector<InstanceTargets>& targets, bool bfloat16_autocast,
                               const std::vector<torch::Tensor>& fine) {
  const auto& o = options;
  const int64_t B = c4.size(0);
  TORCH_CHECK(static_cast<int64_t>(targets.size()) == B, "MaskRcnn::losses: ", targets.size(), " targets for batch ", B);
  RpnOutput r = rpn(c4, image_size, /*training=*/true);
  const BoxCoder rpn_coder;
  BoxCoder roi_coder;
  roi_coder.weights = o.box_weights;
  const double H = static_cast<double>(image_size[0]), W = static_cast<double>(image_size[1]);
  const torch::Tensor& anchors = r.anchors;
  const torch::Tensor outside = (anchors.select(1, 0) < 0) | (anchors.select(1, 1) < 0) | (anchors.select(1, 2) > W) |
                                (anchors.select(1, 3) > H);

  std::vector<torch::Tensor> obj_logits, obj_labels, rpn_pred, rpn_target;
  std::vector<torch::Tensor> roi_boxes, roi_labels, roi_targets, pos_boxes, pos_labels, mask_targets;
  int64_t rpn_sampled = 0;
  for (int64_t b = 0; b < B; ++b) {
    const InstanceTargets& t = targets[b];
    c10::optional<at::Generator> generator;
    if (t.sampling_seed) generator = at::make_generator<at::CPUGeneratorImpl>(*t.sampling_seed);
    const torch::Tensor gt = t.boxes.to(torch::kFloat).reshape({-1, 4});
    // --- RPN targets: border-crossing anchors ignored ---
    torch::Tensor labels;
    torch::Tensor matched;
    {
      torch::NoGradGuard no_grad;
      torch::Tensor iou = box_iou(gt, anchors);
      if (gt.size(0) > 0) iou.masked_fill_(outside.unsqueeze(0), -1);
      matched = match_boxes(iou, anchors.size(0), o.rpn_positive_iou, o.rpn_negative_iou, true);
      labels = torch::full({anchors.size(0)}, -1, torch::kLong);
      labels.masked_fill_(matched >= 0, 1);
      labels.masked_fill_(matched == -1, 0);
      labels.masked_fill_(outside, -1);
    }
    const auto [pos, neg] = sample_labels(labels, o.rpn_batch, o.rpn_positive_fraction, generator);
    const torch::Tensor sampled = torch::cat({pos, neg});
    obj_logits.push_back(r.objectness[b].index({sampled}));
    obj_labels.push_back(torch::cat({torch::ones({pos.size(0)}), torch::zeros({neg.size(0)})}));
    rpn_sampled += sampled.size(0);
    if (pos.size(0) > 0) {
      rpn_pred.push_back(r.deltas[b].index({pos}));
      rpn_target.push_back(rpn_coder.encode(gt.index({matched.index({pos})}), anchors.index({pos})));
    }
    // --- RoI targets: proposals + GT boxes, matched at roi_positive_iou ---
    torch::NoGradGuard no_grad;
    const torch::Tensor props = torch::cat({r.proposals[b], gt}, 0);
    const torch::Tensor m = match_boxes(box_iou(gt, props), props.size(0), o.roi_positive_iou, o.roi_positive_iou, false);
    torch::Tensor cls = torch::zeros({props.size(0)}, torch::kLong);
    const torch::Tensor fg = m >= 0;
    if (gt.size(0) > 0) cls.index_put_({fg}, t.labels.to(torch::kLong).index({m.index({fg})}));
    const torch::Tensor roi_flag = torch::where(fg, torch::ones_like(cls), torch::zeros_like(cls));
    const auto [rpos, rneg] = sample_labels(roi_flag, o.roi_batch, o.roi_positive_fraction, generator);
    const torch::Tensor keep = torch::cat({rpos, rneg});
    roi_boxes.push_back(props.index({keep}));
    roi_labels.push_back(cls.index({keep}));
    torch::Tensor tgt = torch::zeros({keep.size(0), 4});
    if (rpos.size(0) > 0) {
      const torch::Tensor gi = m.index({rpos});
      tgt.slice(0, 0, rpos.size(0)).copy_(roi_coder.encode(gt.index({gi}), props.index({rpos})));
      pos_boxes.push_back(props.index({rpos}));
      pos_labels.push_back(cls.index({rpos}));
      // Mask targets: the matched GT mask resampled into the RoI's M x M grid, binarised.
      const torch::Tensor mrois =
          torch::cat({gi.to(torch::kFloat).unsqueeze(1), props.index({rpos}) * static_cast<float>(t.mask_scale)}, 1);
      const torch::Tensor mt = roi_align(t.masks.to(torch::kFloat).unsqueeze(1), mrois, o.mask_size(), 1.0, 2).squeeze(1);
      mask_targets.push_back((mt >= 0.5).to(torch::kFloat));
    } else {
      pos_boxes.push_back(torch::zeros({0, 4}));
      pos_labels.push_back(torch::zeros({0}, torch::kLong));
    }
    roi_targets.push_back(tgt);
  }

  LossTerms out;
  const auto sampled_anchors = static_cast<double>(rpn_sampled);
  out.add("rpn_objectness", rpn_loss_objectness(torch::cat(obj_logits), torch::cat(obj_labels)), sampled_anchors);
  out.add("rpn_box",
          rpn_pred.empty() ? zero_of(r.deltas)
                           : box_regression_loss(torch::cat(rpn_pred), torch::cat(rpn_target), rpn_sampled, 1.0 / 9),
          sampled_anchors);
  const torch::Tensor rois = rois_of(roi_boxes);
  const torch::Tensor labels = torch::cat(roi_labels);
  const auto [class_logits, deltas] = box_head(c4, rois, bfloat16_autocast);
  const auto sampled_rois = static_cast<double>(labels.size(0));
  out.add("roi_class", roi_classification_loss(class_logits, labels), sampled_rois);
  const torch::Tensor pos_idx = (labels > 0).nonzero().reshape({-1});
  const torch::Tensor pd = deltas.view({deltas.size(0), -1, 4}).index({pos_idx, labels.index({pos_idx})});
  out.add("roi_box", box_regression_loss(pd, torch::cat(roi_targets).index({pos_idx}), labels.size(0), 1.0 / 9),
          sampled_rois);
  const torch::Tensor prois = rois_of(pos_boxes);
  if (prois.size(0) > 0) {
    const torch::Tensor mask_logits = mask_head(c4, prois, bfloat16_autocast, fine);
    out.add("mask", mask_loss(mask_logits, torch::cat(pos_labels), torch::cat(mask_targets)),
            static_cast<double>(prois.size(0) * mask_logits.size(2) * mask_logits.size(3)));
  } else {
    out.add("mask", zero_of(class_logits), 0);
  }
  return out;
}

std::vector<Detections> MaskRcnnImpl::detect(const torch::Tensor& c4, std::array<int64_t, 2> image_size,
                                             const std::vector<torch::Tensor>& fine) {
  const auto& o = options;
  const int64_t B = c4.size(0), K = o.num_classes;
  RpnOutput r = rpn(c4, image_size, /*training=*/false);
  BoxCoder coder;
  coder.weights = o.box_weights;
  const torch::Tensor rois = rois_of(r.proposals);
  const auto [class_logits, deltas] = box_head(c4, rois);
  const torch::Tensor probs = torch::softmax(class_logits, 1);
  const torch::Tensor boxes_all = coder.decode(deltas, rois.slice(1, 1, 5));  // [R, 4K]
  std::vector<Detections> out(static_cast<size_t>(B));
  std::vector<torch::Tensor> det_boxes;
  int64_t start = 0;
  for (int64_t b = 0; b < B; ++b) {
    const int64_t n = r.proposals[b].size(0);
    torch::Tensor bx = clip_boxes(boxes_all.slice(0, start, start + n).reshape({-1, 4}), image_size[1], image_size[0])
                           .reshape({n, K, 4})
                           .slice(1, 1, K)
                           .reshape({-1, 4});
    torch::Tensor sc = probs.slice(0, start, start + n).slice(1, 1, K).reshape({-1});
    torch::Tensor lb = torch::arange(1, K, torch::kLong).repeat({n});
    start += n;
    const torch::Tensor wh = bx.slice(1, 2, 4) - bx.slice(1, 0, 2);
    const torch::Tensor ok = ((sc >= o.score_threshold) & (wh.select(1, 0) >= 1e-2) & (wh.select(1, 1) >= 1e-2)).nonzero().reshape({-1});
    bx = bx.index({ok});
    sc = sc.index({ok});
    lb = lb.index({ok});
    const torch::Tensor keep =
        (o.class_agnostic_nms ? nms(bx, sc, o.detection_nms) : batched_nms(bx, sc, lb, o.detection_nms))
            .slice(0, 0, o.max_detections);
    out[b].boxes = bx.index({keep});
    out[b].scores = sc.index({keep});
    out[b].labels = lb.index({keep});
    det_boxes.push_back(out[b].boxes);
  }
  const torch::Tensor drois = rois_of(det_boxes);
  torch::Tensor mprobs = torch::zeros({0, o.mask_size(), o.mask_size()});
  if (drois.size(0) > 0) {
    const torch::Tensor logits = mask_head(c4, drois, false, fine);
    const torch::Tensor labels = torch::cat([&] {
      std::vector<torch::Tensor> l;
      for (const auto& d : out) l.push_back(d.labels);
      return l;
    }());
    mprobs = torch::sigmoid(logits.index({torch::arange(logits.size(0), torch::kLong), labels}));
  }
  start = 0;
  for (auto& d : out) {
    const int64_t n = d.boxes.size(0);
    d.mask_probs = mprobs.slice(0, start, start + n);
    start += n;
  }
  return out;
}

}  // namespace p3d::model2d
