// SPDX-License-Identifier: MIT
#include "model3d/model3d.h"

#include <ATen/ATen.h>

#include <algorithm>
#include <functional>

#include "core/error.h"
#include "geometry/volume_blocks.h"
#include "sparse/ops.h"

namespace p3d::model3d {

using sparse::SparseTensor;

bool parse_inference_precision(const std::string& name, const std::string& source) {
  P3D_CHECK_INPUT(name == "float32" || name == "bfloat16", source,
                  ": inference precision must be \"float32\" or \"bfloat16\", got \"", name, "\"");
  return name == "bfloat16";
}

void Model3dOptions::set_inference_settings(const Model3dOptions& o) {
  prune_threshold = o.prune_threshold;
  lift_score_threshold = o.lift_score_threshold;
  instance_class_from_detection = o.instance_class_from_detection;
  thing_label_distance = o.thing_label_distance;
  bf16_inference = o.bf16_inference;
}

Model3dOptions Model3dOptions::from_config(const Config& c) {
  Model3dOptions o;
  const std::string p = "model3d.";
  o.grid_factor = c.get_int(p + "grid_factor");
  o.levels = c.get_int(p + "levels");
  P3D_CHECK_INPUT(o.levels >= 2 && o.levels <= 6, c.source(), ": model3d.levels must be in 2..6, got ", o.levels);
  P3D_CHECK_INPUT(o.grid_factor >= 1, c.source(), ": model3d.grid_factor must be >= 1, got ", o.grid_factor);
  const auto L = static_cast<size_t>(o.levels);
  o.truncation = c.get_double(p + "truncation");
  o.occupancy_thresholds = c.get_double_list(p + "occupancy_thresholds", L);
  o.num_classes = c.get_int(p + "num_classes");
  o.prune_threshold = c.get_double(p + "prune_threshold");
  o.lift_score_threshold = c.get_double(p + "lift_score_threshold");
  o.instance_match_iou = c.get_double(p + "instance_match_iou");
  o.use_features = c.get_bool(p + "use_features");
  o.use_instances = c.get_bool(p + "use_instances");
  o.hierarchy = c.get_bool(p + "hierarchy");
  if (c.has(p + "instance_class")) {
    const std::string v = c.get_string(p + "instance_class");
    P3D_CHECK_INPUT(v == "majority" || v == "detection", c.source(),
                    ": model3d.instance_class must be \"majority\" or \"detection\", got \"", v, "\"");
    o.instance_class_from_detection = v == "detection";
  }
  if (c.has(p + "thing_label_distance")) {
    o.thing_label_distance = c.get_double(p + "thing_label_distance");
    P3D_CHECK_INPUT(o.thing_label_distance >= 0, c.source(), ": model3d.thing_label_distance must be >= 0 (0: off), got ",
                    o.thing_label_distance);
  }
  if (c.has(p + "inference_precision"))
    o.bf16_inference = parse_inference_precision(c.get_string(p + "inference_precision"), c.source());
  o.finest_occupancy_block = c.get_bool(p + "finest_occupancy_block");
  o.growth_kernel = c.get_int(p + "growth_kernel");
  P3D_CHECK_INPUT(o.growth_kernel == 2 || o.growth_kernel == 4, c.source(), ": model3d.growth_kernel must be 2 or 4, got ",
                  o.growth_kernel);
  o.input_encoder = c.get_int(p + "widths.input_encoder");
  o.encoder = c.get_int_list(p + "widths.encoder", L - 1);
  o.dense = c.get_int_list(p + "widths.dense");
  o.decoder = c.get_int_list(p + "widths.decoder", L - 1);
  P3D_CHECK_INPUT(!o.dense.empty(), c.source(), ": model3d.widths.dense needs at least one width");
  o.weights.occupancy = c.get_double_list(p + "loss_weights.occupancy", L);
  o.weights.semantic = c.get_double_list(p + "loss_weights.semantic", L);
  o.weights.instance = c.get_double_list(p + "loss_weights.instance", L);
  o.weights.distance = c.get_double(p + "loss_weights.distance");
  o.weights.instance_no_object = c.get_double(p + "loss_weights.instance_no_object");
  o.semantic_class_weights = c.get_double_list(p + "semantic_class_weights", static_cast<size_t>(o.num_classes));
  o.max_instances = c.get_int("data.max_instances");
  o.theta_channels = c.get_int("model2d.theta_channels");
  P3D_CHECK_INPUT(o.truncation > 0, c.source(), ": model3d.truncation must be > 0");
  return o;
}

int64_t Model3dOptions::input_channels() const {
  return 2 + (use_features ? theta_channels : 0) + (use_instances ? instance_channels() : 0);
}

// ---------------------------------------------------------------------------------------------
// Blocks

namespace {
sparse::SparseConv3d conv(int64_t in, int64_t out, int64_t kernel, int64_t stride = 1, bool bias = false) {
  return sparse::SparseConv3d(sparse::SparseConv3dOptions(in, out, kernel).stride(stride).bias(bias));
}
sparse::SparseInstanceNorm norm(int64_t channels) {
  return sparse::SparseInstanceNorm(sparse::SparseInstanceNormOptions(channels).affine(true));
}
/// Two tensors on one coordinate set, channels concatenated.
SparseTensor cat_same(const SparseTensor& a, const SparseTensor& b) {
  TORCH_INTERNAL_ASSERT(a.coordinate_set() == b.coordinate_set(), "model3d: cat of different coordinate sets");
  return a.with_features(at::cat({a.features(), b.features()}, 1));
}
/// Union of two sets (same stride), features concatenated, zeros where one side is missing; an
/// empty side gives zero columns.
SparseTensor join(const SparseTensor& a, const SparseTensor& b) {
  if (a.size() == 0)
    return b.with_features(at::cat({at::zeros({b.size(), a.channels()}, b.features().options()), b.features()}, 1));
  if (b.size() == 0)
    return a.with_features(at::cat({a.features(), at::zeros({a.size(), b.channels()}, a.features().options())}, 1));
  return sparse::cat(a, b);
}
/// [n] bool: voxels of x (stride s) inside the grid and the level's mask [B, X, Y, Z].
at::Tensor inside(const SparseTensor& x, const at::Tensor& mask) {
  const int64_t s = x.stride();
  const at::Tensor c = x.coordinates().to(at::kLong);
  const at::Tensor b = c.select(1, 0);
  const at::Tensor xi = c.select(1, 1).div(s, "floor"), yi = c.select(1, 2).div(s, "floor"),
                   zi = c.select(1, 3).div(s, "floor");
  const int64_t X = mask.size(1), Y = mask.size(2), Z = mask.size(3);
  const at::Tensor in_grid = xi.ge(0) & xi.lt(X) & yi.ge(0) & yi.lt(Y) & zi.ge(0) & zi.lt(Z);
  const at::Tensor flat = ((b * X + xi.clamp(0, X - 1)) * Y + yi.clamp(0, Y - 1)) * Z + zi.clamp(0, Z - 1);
  return in_grid & mask.reshape({-1}).index_select(0, flat);
}
/// Values of per-sample volumes [X, Y, Z] at the voxels of x (stride s): [n].
at::Tensor lookup(const SparseTensor& x, const std::vector<at::Tensor>& volumes) {
  const int64_t s = x.stride();
  const at::Tensor c = x.coordinates().to(at::kLong);
  const int64_t X = volumes[0].size(0), Y = volumes[0].size(1), Z = volumes[0].size(2);
  const at::Tensor flat = ((c.select(1, 0) * X + c.select(1, 1).div(s, "floor")) * Y + c.select(1, 2).div(s, "floor")) * Z +
                          c.select(1, 3).div(s, "floor");
  std::vector<at::Tensor> flat_volumes;
  for (const auto& v : volumes) flat_volumes.push_back(v.reshape({-1}));
  return at::cat(flat_volumes).index_select(0, flat);
}
SparseTensor run_blocks(std::vector<SparseBasicBlock>& blocks, SparseTensor x) {
  for (auto& b : blocks) x = b(x);
  return x;
}
}  // namespace

SparseBasicBlockImpl::SparseBasicBlockImpl(int64_t in_channels, int64_t out_channels, int64_t stride)
    : in_channels(in_channels), out_channels(out_channels), stride(stride) {
  reset();
}

void SparseBasicBlockImpl::reset() {
  conv1 = register_module("conv1", conv(in_channels, out_channels, 3, stride));
  norm1 = register_module("norm1", norm(out_channels));
  conv2 = register_module("conv2", conv(out_channels, out_channels, 3));
  norm2 = register_module("norm2", norm(out_channels));
  if (in_channels != out_channels || stride != 1) {
    shortcut = register_module("shortcut", conv(in_channels, out_channels, stride == 1 ? 1 : 2, stride));
    shortcut_norm = register_module("shortcut_norm", norm(out_channels));
  }
}

SparseTensor SparseBasicBlockImpl::forward(const SparseTensor& x) {
  const SparseTensor y = norm1->forward_relu(conv1(x));
  const SparseTensor s = shortcut ? shortcut_norm(shortcut(x)) : x;
  return norm2->forward_relu(conv2(y), s);
}

// ---------------------------------------------------------------------------------------------
// The frustum U-Net

FrustumUNetImpl::FrustumUNetImpl(int64_t in_channels, std::vector<int64_t> widths)
    : in_channels(in_channels), widths(std::move(widths)) {
  reset();
}

void FrustumUNetImpl::reset() {
  TORCH_CHECK(!widths.empty(), "FrustumUNet: needs at least one width");
  const auto& d = widths;
  const auto depth = static_cast<int64_t>(d.size());
  entry = register_module("entry", conv(in_channels, d[0], 3));
  entry_norm = register_module("entry_norm", norm(d[0]));
  down.clear();
  down_norm.clear();
  blocks.clear();
  up.clear();
  up_norm.clear();
  merge.clear();
  merge_norm.clear();
  for (int64_t k = 0; k < depth; ++k) {
    const std::string n = std::to_string(k);
    if (k > 0) {
      down.push_back(register_module("down" + n, conv(d[k - 1], d[k], 4, 2)));
      down_norm.push_back(register_module("down_norm" + n, norm(d[k])));
    }
    for (int i = 0; i < 2; ++i)
      blocks.push_back(register_module("block" + n + "_" + std::to_string(i), SparseBasicBlock(d[k], d[k])));
  }
  for (int64_t k = 0; k + 1 < depth; ++k) {
    const std::string n = std::to_string(k);
    up.push_back(register_module(
        "up" + n, sparse::SparseConvTranspose3d(sparse::SparseConvTranspose3dOptions(d[k + 1], d[k], 4).stride(2).bias(false))));
    up_norm.push_back(register_module("up_norm" + n, norm(d[k])));
    merge.push_back(register_module("merge" + n, conv(2 * d[k], d[k], 3)));
    merge_norm.push_back(register_module("merge_norm" + n, norm(d[k])));
  }
}

SparseTensor FrustumUNetImpl::forward(const SparseTensor& x) {
  SparseTensor h = entry_norm->forward_relu(entry(x));
  std::vector<SparseTensor> skips;
  const auto depth = static_cast<int64_t>(widths.size());
  for (int64_t k = 0; k < depth; ++k) {
    if (k > 0) h = down_norm[k - 1]->forward_relu(down[k - 1](h));
    h = blocks[2 * k + 1](blocks[2 * k](h));
    skips.push_back(h);
  }
  for (int64_t k = depth - 2; k >= 0; --k) {
    const SparseTensor& skip = skips[k];
    const SparseTensor u = up_norm[k]->forward_relu(up[k](h, skip.coordinate_set()));
    h = merge_norm[k]->forward_relu(merge[k](cat_same(u, skip)));
  }
  return h;
}

// ---------------------------------------------------------------------------------------------
// The network

Model3dImpl::Model3dImpl(Model3dOptions options_) : options(std::move(options_)) { reset(); }

void Model3dImpl::reset() {
  const Model3dOptions& o = options;
  const int64_t L = o.levels, C = o.num_classes, I = o.use_instances ? o.instance_channels() : 0;
  const int64_t e = o.input_encoder;
  input_distance_ = register_module("input_distance", SparseBasicBlock(2, e));
  if (o.use_features) input_features_ = register_module("input_features", SparseBasicBlock(o.theta_channels, e));
  if (o.use_instances) input_instances_ = register_module("input_instances", SparseBasicBlock(o.instance_channels(), e));
  int64_t ch = e * (1 + (o.use_features ? 1 : 0) + (o.use_instances ? 1 : 0));
  encoder_down_.clear();
  encoder_.clear();
  for (int64_t j = 0; j + 1 < L; ++j) {
    const int64_t w = o.encoder[j];
    encoder_down_.push_back(register_module("encoder" + std::to_string(j) + "_down", SparseBasicBlock(ch, w, 2)));
    encoder_.push_back(register_module("encoder" + std::to_string(j), SparseBasicBlock(w, w)));
    ch = w;
  }
  // Encoder skip width at level l (stride 2^(L-1-l)), l <= L-2.
  auto skip_width = [&](int64_t l) { return o.encoder[L - 2 - l]; };

  const auto& d = o.dense;
  dense_ = register_module("dense", FrustumUNet(ch, d));
  level_.clear();
  int64_t carry = 0;  // channels of the tensor that seeds the next level
  for (int64_t l = 0; l < L; ++l) {
    const std::string n = "level" + std::to_string(l) + "_";
    const bool finest = l == L - 1;
    const bool heads = o.hierarchy || finest;
    LevelModules m;
    int64_t feat = 0;
    if (l == 0) {
      feat = d[0];
      if (heads) {
        m.occupancy = register_module(n + "occupancy", conv(feat, 1, 1, 1, true));
        for (int i = 0; i < 2; ++i)
          m.semantic_blocks.push_back(register_module(n + "semantic_block" + std::to_string(i), SparseBasicBlock(feat, feat)));
        m.semantic = register_module(n + "semantic", conv(feat, C, 3, 1, true));
        if (o.use_instances) {
          for (int i = 0; i < 2; ++i)
            m.instance_blocks.push_back(
                register_module(n + "instance_block" + std::to_string(i), SparseBasicBlock(feat, feat)));
          m.instance = register_module(n + "instance", conv(feat, I, 3, 1, true));
        }
      }
      carry = feat + (heads ? C + I : 0) + skip_width(0);
    } else {
      const int64_t w = o.decoder[l - 1];
      m.grow = register_module(n + "grow", sparse::SparseGenerativeConvTranspose3d(
                                               sparse::SparseGenerativeConvTranspose3dOptions(carry, w, o.growth_kernel).stride(2).bias(false)));
      m.grow_norm = register_module(n + "grow_norm", norm(w));
      if (!finest) {
        m.block = register_module(n + "block", SparseBasicBlock(w, w));
        if (heads) m.occupancy = register_module(n + "occupancy", conv(w, 1, 1, 1, true));
        feat = w + skip_width(l);
      } else {
        if (o.finest_occupancy_block) {
          m.occupancy_blocks.push_back(register_module(n + "occupancy_block", SparseBasicBlock(w, w)));
          m.occupancy = register_module(n + "occupancy", conv(w, 1, 3, 1, true));
        } else {
          m.occupancy = register_module(n + "occupancy", conv(w, 1, 1, 1, true));
        }
        m.distance_blocks.push_back(register_module(n + "distance_block", SparseBasicBlock(w, w)));
        m.distance = register_module(n + "distance", conv(w, 1, 3, 1, true));
        feat = w;
      }
      if (heads) {
        m.semantic_blocks.push_back(register_module(n + "semantic_block", SparseBasicBlock(feat, feat)));
        m.semantic = register_module(n + "semantic", conv(feat, C, 3, 1, true));
        if (o.use_instances) {
          m.instance_blocks.push_back(register_module(n + "instance_block", SparseBasicBlock(feat, feat)));
          m.instance = register_module(n + "instance", conv(feat, I, 3, 1, true));
        }
      }
      carry = feat + (heads ? C + I : 0);
    }
    level_.push_back(std::move(m));
  }
}

Output3d Model3dImpl::forward(const SparseTensor& input, const std::vector<torch::Tensor>& frustum,
                              int64_t active_levels, const std::vector<torch::Tensor>& keep) {
  const Model3dOptions& o = options;
  const int64_t L = o.levels;
  const int64_t active = active_levels > 0 ? std::min(active_levels, L) : L;
  TORCH_CHECK(input.defined() && input.stride() == 1, "Model3d: input must be a stride-1 sparse tensor");
  TORCH_CHECK(input.channels() == o.input_channels(), "Model3d: input has ", input.channels(),
              " channels, the model expects ", o.input_channels());
  TORCH_CHECK(static_cast<int64_t>(frustum.size()) == L, "Model3d: ", frustum.size(), " frustum masks for ", L,
              " levels");
  TORCH_CHECK(keep.empty() || static_cast<int64_t>(keep.size()) == L, "Model3d: ", keep.size(), " keep masks for ", L,
              " levels");
  const sparse::Bf16InferenceGuard reduced_precision(o.bf16_inference && !is_training());
  // Which voxels of level l (occupancy logits `occ` on the voxels of `x`) seed the next level.
  auto kept = [&](int64_t l, const SparseTensor& x, const SparseTensor& occ) {
    if (!keep.empty()) return inside(x, keep[l]);
    return at::sigmoid(occ.features().select(1, 0)).gt(o.prune_threshold);
  };

  // Per-input encoders.
  const at::Tensor& f = input.features();
  std::vector<at::Tensor> encoded{input_distance_(input.with_features(f.narrow(1, 0, 2))).features()};
  int64_t offset = 2;
  if (o.use_features) {
    encoded.push_back(input_features_(input.with_features(f.narrow(1, offset, o.theta_channels))).features());
    offset += o.theta_channels;
  }
  if (o.use_instances) encoded.push_back(input_instances_(input.with_features(f.narrow(1, offset, o.instance_channels()))).features());
  SparseTensor x = input.with_features(at::cat(encoded, 1));

  // Sparse encoder; skips[l] at level l's stride.
  std::vector<SparseTensor> skips(static_cast<size_t>(L));
  for (size_t j = 0; j < encoder_.size(); ++j) {
    x = encoder_[j](encoder_down_[j](x));
    skips[static_cast<size_t>(L - 2) - j] = x;
  }

  // Coarsest level: the U-Net on every in-frustum voxel (encoder features there, zeros elsewhere).
  const int64_t S = o.stride(0);
  const at::Tensor& fm0 = frustum[0];
  at::Tensor fcoords = fm0.nonzero();  // [n, 4] (b, i, j, k)
  fcoords.narrow(1, 1, 3).mul_(S);
  fcoords = fcoords.to(at::kInt);
  const at::Tensor coarse_features = x.size() > 0 ? sparse::features_at(x, fcoords).first
                                                  : at::zeros({fcoords.size(0), x.channels()}, f.options());
  SparseTensor h = SparseTensor::from_coordinates(fcoords, coarse_features, S, input.manager());
  Output3d out;
  if (h.size() == 0) return out;
  h = dense_(h);

  SparseTensor carry;
  for (int64_t l = 0; l < active; ++l) {
    LevelModules& m = level_[l];
    const bool finest = l == L - 1;
    const bool heads = o.hierarchy || finest;
    LevelOutput lo;
    lo.stride = o.stride(l);
    SparseTensor feats;  // the features the semantic and instance heads read
    if (l == 0) {
      feats = h;
      if (heads) lo.occupancy = m.occupancy(h);
    } else {
      // Children only inside the frustum (the same as growing everywhere and pruning).
      SparseTensor g = m.grow(carry, frustum[l]);
      if (g.size() == 0) break;
      g = m.grow_norm->forward_relu(g);
      if (!finest) {
        SparseTensor t = m.block(g);
        if (heads) {
          lo.occupancy = m.occupancy(t);
          t = sparse::prune(t, kept(l, t, lo.occupancy));
        }
        feats = join(t, skips[l]);
      } else {
        lo.occupancy = m.occupancy(run_blocks(m.occupancy_blocks, g));
        feats = sparse::prune(g, kept(l, g, lo.occupancy));
        if (feats.size() > 0) lo.distance = m.distance(run_blocks(m.distance_blocks, feats));
      }
    }
    std::vector<at::Tensor> next{feats.features()};
    if (heads && feats.size() > 0) {
      lo.semantic = m.semantic(run_blocks(m.semantic_blocks, feats));
      next.push_back(lo.semantic.features());
      if (o.use_instances) {
        lo.instance = m.instance(run_blocks(m.instance_blocks, feats));
        next.push_back(lo.instance.features());
      }
    }
    out.levels.push_back(lo);
    if (finest || l + 1 >= active || feats.size() == 0) break;
    carry = feats.with_features(at::cat(next, 1));
    if (l == 0) {
      // The coarsest level seeds only its occupied voxels, joined with the encoder skip.
      if (heads) carry = sparse::prune(carry, kept(0, carry, lo.occupancy));
      carry = join(carry, skips[0]);
    }
    if (carry.size() == 0) break;
  }
  return out;
}

LossTerms Model3dImpl::loss_terms(const Output3d& output, const std::vector<Targets3d>& targets) const {
  const Model3dOptions& o = options;
  const int64_t L = o.levels;
  LossTerms result;
  const at::Tensor semantic_weights = at::tensor(std::vector<float>(o.semantic_class_weights.begin(), o.semantic_class_weights.end()));
  std::vector<float> iw(static_cast<size_t>(o.instance_channels()), 1.0f);
  iw[0] = static_cast<float>(o.weights.instance_no_object);
  const at::Tensor instance_weights = at::tensor(iw);

  auto level_volumes = [&](int64_t l, auto member) {
    std::vector<at::Tensor> v;
    for (const auto& t : targets) v.push_back(t.levels.at(l).*member);
    return v;
  };
  // A term's mean and what it divides by.
  struct Mean {
    at::Tensor value;
    double count = 0;
  };
  // Class-weighted cross-entropy times the voxel weights, normalised by the class weights (the
  // mean torch's cross_entropy takes with class weights).
  auto weighted_ce = [](const at::Tensor& logits, const at::Tensor& labels, const at::Tensor& voxel_weights,
                        const at::Tensor& class_weights) {
    const at::Tensor nll = -at::log_softmax(logits, 1).gather(1, labels.unsqueeze(1)).squeeze(1);
    const at::Tensor cw = class_weights.index_select(0, labels);
    const double norm = cw.sum().item<double>();
    return Mean{(cw * voxel_weights * nll).sum() / std::max(norm, 1e-12), norm};
  };
  for (int64_t l = 0; l < L; ++l) {
    const std::string dim =
        std::to_string(targets.empty() ? 0 : targets[0].levels.at(l).occupancy.size(0));
    const bool counted = o.hierarchy || l == L - 1;
    const bool computed = l < static_cast<int64_t>(output.levels.size());
    auto term = [&](const std::string& key, double weight, const std::function<Mean()>& value) {
      Mean m{at::zeros({}, at::kFloat), 0};
      if (counted && computed) m = value();
      result.add(key + "_" + dim, m.value, m.count, weight);
    };
    const LevelOutput* lo = computed ? &output.levels[l] : nullptr;
    const Mean none{at::zeros({}, at::kFloat), 0};
    term("occupancy", o.weights.occupancy[l], [&]() -> Mean {
      if (!lo->occupancy.defined() || lo->occupancy.size() == 0) return none;
      const at::ScalarType type = lo->occupancy.features().scalar_type();
      const at::Tensor y = lookup(lo->occupancy, level_volumes(l, &LevelTargets::occupancy)).to(type);
      const at::Tensor w = lookup(lo->occupancy, level_volumes(l, &LevelTargets::weight)).to(type);
      return {at::binary_cross_entropy_with_logits(lo->occupancy.features().select(1, 0), y, w),
              static_cast<double>(lo->occupancy.size())};
    });
    term("semantic", o.weights.semantic[l], [&]() -> Mean {
      if (!lo->semantic.defined() || lo->semantic.size() == 0) return none;
      const at::Tensor y = lookup(lo->semantic, level_volumes(l, &LevelTargets::semantic)).to(at::kLong);
      const at::ScalarType type = lo->semantic.features().scalar_type();
      const at::Tensor w = lookup(lo->semantic, level_volumes(l, &LevelTargets::weight)).to(type);
      return weighted_ce(lo->semantic.features(), y, w, semantic_weights.to(type));
    });
    if (o.use_instances)
      term("instance", o.weights.instance[l], [&]() -> Mean {
        if (!lo->instance.defined() || lo->instance.size() == 0) return none;
        const at::Tensor y = lookup(lo->instance, level_volumes(l, &LevelTargets::instance)).to(at::kLong);
        const at::ScalarType type = lo->instance.features().scalar_type();
        const at::Tensor w = lookup(lo->instance, level_volumes(l, &LevelTargets::weight)).to(type);
        return weighted_ce(lo->instance.features(), y, w, instance_weights.to(type));
      });
    if (l == L - 1)
      term("distance", o.weights.distance, [&]() -> Mean {
        if (!lo->distance.defined() || lo->distance.size() == 0) return none;
        std::vector<at::Tensor> dist;
        for (const auto& t : targets) dist.push_back(t.distance);
        const at::ScalarType type = lo->distance.features().scalar_type();
        const at::Tensor y = lookup(lo->distance, dist).to(type);
        const at::Tensor w = lookup(lo->distance, level_volumes(l, &LevelTargets::weight)).to(type);
        return {(w * (lo->distance.features().select(1, 0) - y).abs()).mean(), static_cast<double>(lo->distance.size())};
      });
  }
  return result;
}

std::map<std::string, torch::Tensor> Model3dImpl::losses(const Output3d& output,
                                                          const std::vector<Targets3d>& targets) const {
  return loss_terms(output, targets).means();
}

std::vector<torch::Tensor> frustum_pyramid(const torch::Tensor& mask, const Model3dOptions& options) {
  TORCH_CHECK(mask.dim() == 3 && mask.scalar_type() == at::kBool, "frustum_pyramid: expected a 3D bool mask, got ",
              mask.sizes());
  std::vector<torch::Tensor> out;
  for (int64_t l = 0; l < options.levels; ++l) out.push_back(geometry::any_in_blocks(mask, options.stride(l)).unsqueeze(0));
  return out;
}

std::vector<torch::Tensor> stack_pyramids(const std::vector<std::vector<torch::Tensor>>& pyramids) {
  TORCH_CHECK(!pyramids.empty(), "stack_pyramids: empty batch");
  std::vector<torch::Tensor> out;
  for (size_t l = 0; l < pyramids[0].size(); ++l) {
    std::vector<torch::Tensor> items;
    for (const auto& p : pyramids) items.push_back(p.at(l));
    out.push_back(at::cat(items, 0));
  }
  return out;
}

}  // namespace p3d::model3d
