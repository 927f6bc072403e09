// SPDX-License-Identifier: MIT
#include "eval/panoptic_quality.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <cstring>
#include <unordered_map>
#include <vector>

#include "core/error.h"

namespace p3d::eval {

PanopticQualityOptions PanopticQualityOptions::for_dataset(const std::string& dataset) {
  PanopticQualityOptions o;
  if (dataset == "front3d") return o.ignored_classes({kFreeSpace, kCeiling});
  // Matterport counts the ceiling as a stuff class.
  if (dataset == "matterport") return o.ignored_classes({kFreeSpace});
  throw InputError(str_cat("unknown dataset '", dataset, "' (expected front3d or matterport)"));
}

bool PanopticQualityOptions::ignored(int32_t c) const {
  return std::find(ignored_classes_.begin(), ignored_classes_.end(), c) != ignored_classes_.end();
}

double ClassStats::prq() const {
  const double d = tp + 0.5 * fp + 0.5 * fn;
  return d > 0 ? iou_sum / d : 0.0;
}
double ClassStats::rsq() const { return tp > 0 ? iou_sum / static_cast<double>(tp) : 0.0; }
double ClassStats::rrq() const {
  const double d = tp + 0.5 * fp + 0.5 * fn;
  return d > 0 ? tp / d : 0.0;
}
ClassStats& ClassStats::operator+=(const ClassStats& o) {
  tp += o.tp;
  fp += o.fp;
  fn += o.fn;
  num_gt += o.num_gt;
  iou_sum += o.iou_sum;
  return *this;
}

PanopticStats& PanopticStats::operator+=(const PanopticStats& o) {
  for (int c = 0; c < kNumClasses; ++c) per_class[c] += o.per_class[c];
  return *this;
}

PanopticSummary summarize(const PanopticStats& stats, const PanopticQualityOptions& options) {
  PanopticSummary s;
  for (int c = 0; c < kNumClasses; ++c) {
    const ClassStats& cs = stats.per_class[c];
    if (options.ignored(c) || cs.num_gt == 0) continue;
    s.prq += cs.prq();
    s.rsq += cs.rsq();
    s.rrq += cs.rrq();
    ++s.num_classes;
    if (is_thing_class(c)) {
      s.prq_things += cs.prq();
      s.rsq_things += cs.rsq();
      s.rrq_things += cs.rrq();
      ++s.num_thing_classes;
    } else if (is_stuff_class(c)) {
      s.prq_stuff += cs.prq();
      s.rsq_stuff += cs.rsq();
      s.rrq_stuff += cs.rrq();
      ++s.num_stuff_classes;
    }
  }
  auto mean = [](double& v, int n) { v = n > 0 ? v / n : 0.0; };
  mean(s.prq, s.num_classes);
  mean(s.rsq, s.num_classes);
  mean(s.rrq, s.num_classes);
  mean(s.prq_things, s.num_thing_classes);
  mean(s.rsq_things, s.num_thing_classes);
  mean(s.rrq_things, s.num_thing_classes);
  mean(s.prq_stuff, s.num_stuff_classes);
  mean(s.rsq_stuff, s.num_stuff_classes);
  mean(s.rrq_stuff, s.num_stuff_classes);
  return s;
}

namespace {

// A set of voxels of the grid as a bit per voxel: 2 MiB for 256^3, so it stays in cache while a
// segment is dilated or intersected. Callers clear the bits they set (by their voxel lists).
class VoxelBits {
 public:
  explicit VoxelBits(int64_t n) : words_(static_cast<size_t>((n + 63) / 64), 0) {}
  bool test_and_set(int32_t i) {
    uint64_t& w = words_[static_cast<size_t>(i) >> 6];
    const uint64_t bit = uint64_t{1} << (i & 63);
    const bool was = (w & bit) != 0;
    w |= bit;
    return was;
  }
  bool test(int32_t i) const { return (words_[static_cast<size_t>(i) >> 6] >> (i & 63)) & 1u; }
  void clear(int32_t i) { words_[static_cast<size_t>(i) >> 6] &= ~(uint64_t{1} << (i & 63)); }

 private:
  std::vector<uint64_t> words_;
};

struct SurfaceVoxel {
  int32_t flat;
  int32_t id;   // instance id, or -class for a stuff voxel
  int32_t semantic;
};

template <class Sem, class Ins>
void scan_surface(const float* dist, const Sem* sem, const Ins* ins, const std::array<int64_t, 3>& d, float threshold,
                  std::vector<std::vector<SurfaceVoxel>>& chunks, std::atomic<int64_t>& bad_voxel) {
  const int64_t plane = d[1] * d[2];
  // One chunk per x slab range, concatenated in order afterwards: deterministic output.
  const int64_t grain = 8;
  chunks.assign(static_cast<size_t>((d[0] + grain - 1) / grain), {});
  at::parallel_for(0, static_cast<int64_t>(chunks.size()), 1, [&](int64_t c0, int64_t c1) {
    for (int64_t c = c0; c < c1; ++c) {
      std::vector<SurfaceVoxel>& out = chunks[static_cast<size_t>(c)];
      const int64_t begin = c * grain * plane, end = std::min(d[0], (c + 1) * grain) * plane;
      for (int64_t i = begin; i < end; ++i) {
        if (!(std::abs(dist[i]) < threshold)) continue;
        const int64_t label = static_cast<int64_t>(sem[i]);
        if (label < 0 || label >= kNumClasses) {
          bad_voxel = i;
          continue;
        }
        const int32_t l = static_cast<int32_t>(label);
        const int64_t id = static_cast<int64_t>(ins[i]);
        out.push_back({static_cast<int32_t>(i), is_stuff_class(l) ? -l : static_cast<int32_t>(id), l});
      }
    }
  });
}

template <class Fn>
void dispatch_labels(const torch::Tensor& sem, const torch::Tensor& ins, const std::string& what, const Fn& fn) {
  auto with_ins = [&](const auto* s) {
    if (ins.scalar_type() == torch::kUInt8)
      fn(s, ins.data_ptr<uint8_t>());
    else if (ins.scalar_type() == torch::kInt32)
      fn(s, ins.data_ptr<int32_t>());
    else
      throw InputError(str_cat(what, ": instance volume must be uint8 or int32, got ", ins.scalar_type()));
  };
  if (sem.scalar_type() == torch::kUInt8)
    with_ins(sem.data_ptr<uint8_t>());
  else if (sem.scalar_type() == torch::kInt32)
    with_ins(sem.data_ptr<int32_t>());
  else
    throw InputError(str_cat(what, ": semantic volume must be uint8 or int32, got ", sem.scalar_type()));
}

// out[i] = OR of in[i - o] for o in lo..hi, along the middle axis of an [outer, n, inner] byte
// volume (whole rows of `inner` bytes at a time, which the compiler vectorises).
void dilate_axis(const uint8_t* in, uint8_t* out, int64_t outer, int64_t n, int64_t inner, int lo, int hi) {
  std::memset(out, 0, static_cast<size_t>(outer * n * inner));
  for (int64_t a = 0; a < outer; ++a)
    for (int o = lo; o <= hi; ++o) {
      const int64_t i0 = std::max<int64_t>(0, o), i1 = std::min<int64_t>(n, n + o);
      for (int64_t i = i0; i < i1; ++i) {
        uint8_t* dst = out + (a * n + i) * inner;
        const uint8_t* src = in + (a * n + i - o) * inner;
        for (int64_t k = 0; k < inner; ++k) dst[k] |= src[k];
      }
    }
}

// The same along the last (contiguous) axis of [outer, n].
void dilate_last_axis(const uint8_t* in, uint8_t* out, int64_t outer, int64_t n, int lo, int hi) {
  std::memset(out, 0, static_cast<size_t>(outer * n));
  for (int64_t a = 0; a < outer; ++a) {
    const uint8_t* src = in + a * n;
    uint8_t* dst = out + a * n;
    for (int o = lo; o <= hi; ++o) {
      const int64_t i0 = std::max<int64_t>(0, o), i1 = std::min<int64_t>(n, n + o);
      for (int64_t i = i0; i < i1; ++i) dst[i] |= src[i - o];
    }
  }
}

// Dilation by look-ups: each surface voxel visits its (hi - lo + 1)^3 neighbours and a bit set
// keeps each voxel once. Cheaper than the dense passes for segments that fill little of their
// bounding box (walls spanning the grid). `bits` is all clear on entry and on return.
void dilate_sparse(const std::vector<int32_t>& surface, const std::array<int64_t, 3>& d, const bool* frustum, int lo,
                   int hi, VoxelBits& bits, Segment& seg) {
  seg.voxels.clear();
  seg.voxels.reserve(surface.size() * 4);
  std::array<int32_t, 6> box{INT32_MAX, INT32_MAX, INT32_MAX, -1, -1, -1};
  const int64_t plane = d[1] * d[2];
  for (const int32_t f : surface) {
    const int64_t x = f / plane, y = (f / d[2]) % d[1], z = f % d[2];
    for (int dx = lo; dx <= hi; ++dx) {
      const int64_t nx = x + dx;
      if (nx < 0 || nx >= d[0]) continue;
      for (int dy = lo; dy <= hi; ++dy) {
        const int64_t ny = y + dy;
        if (ny < 0 || ny >= d[1]) continue;
        const int64_t row = (nx * d[1] + ny) * d[2];
        for (int dz = lo; dz <= hi; ++dz) {
          const int64_t nz = z + dz;
          if (nz < 0 || nz >= d[2]) continue;
          const int32_t n = static_cast<int32_t>(row + nz);
          if (frustum && !frustum[n]) continue;
          if (bits.test_and_set(n)) continue;
          seg.voxels.push_back(n);
          box[0] = std::min<int32_t>(box[0], static_cast<int32_t>(nx));
          box[1] = std::min<int32_t>(box[1], static_cast<int32_t>(ny));
          box[2] = std::min<int32_t>(box[2], static_cast<int32_t>(nz));
          box[3] = std::max<int32_t>(box[3], static_cast<int32_t>(nx));
          box[4] = std::max<int32_t>(box[4], static_cast<int32_t>(ny));
          box[5] = std::max<int32_t>(box[5], static_cast<int32_t>(nz));
        }
      }
    }
  }
  for (const int32_t n : seg.voxels) bits.clear(n);
  std::sort(seg.voxels.begin(), seg.voxels.end());
  seg.box = box;
}

// Dilates `surface` (flat indices) by the box of offsets lo..hi per axis, keeping voxels inside
// the frustum mask; fills seg.voxels (ascending) and seg.box. The box is separable, so it is three
// 1D passes over the segment's bounding box: O(box volume) instead of 27 look-ups per voxel.
// `a` and `b` are scratch buffers reused across segments.
void dilate(const std::vector<int32_t>& surface, const std::array<int64_t, 3>& d, const bool* frustum, int lo, int hi,
            std::vector<uint8_t>& a, std::vector<uint8_t>& b, VoxelBits& bits, Segment& seg) {
  seg.voxels.clear();
  const int64_t plane = d[1] * d[2];
  int64_t s0[3] = {d[0], d[1], d[2]}, s1[3] = {-1, -1, -1};
  for (const int32_t f : surface) {
    const int64_t c[3] = {f / plane, (f / d[2]) % d[1], f % d[2]};
    for (int k = 0; k < 3; ++k) {
      s0[k] = std::min(s0[k], c[k]);
      s1[k] = std::max(s1[k], c[k]);
    }
  }
  if (surface.empty()) return;
  // The dilated box (offsets added to the surface box), clipped to the grid.
  int64_t b0[3], len[3];
  for (int k = 0; k < 3; ++k) {
    b0[k] = std::max<int64_t>(0, s0[k] + lo);
    len[k] = std::min<int64_t>(d[k] - 1, s1[k] + hi) - b0[k] + 1;
  }
  const size_t total = static_cast<size_t>(len[0] * len[1] * len[2]);
  // Sparse segments (a wall and a floor in one box) are cheaper by look-ups.
  if (total > 8 * surface.size() * static_cast<size_t>((hi - lo + 1) * (hi - lo + 1) * (hi - lo + 1)) / 27 + 4096) {
    dilate_sparse(surface, d, frustum, lo, hi, bits, seg);
    return;
  }
  if (a.size() < total) a.resize(total);
  if (b.size() < total) b.resize(total);
  std::memset(a.data(), 0, total);
  for (const int32_t f : surface) {
    const int64_t x = f / plane - b0[0], y = (f / d[2]) % d[1] - b0[1], z = f % d[2] - b0[2];
    a[static_cast<size_t>((x * len[1] + y) * len[2] + z)] = 1;
  }
  dilate_last_axis(a.data(), b.data(), len[0] * len[1], len[2], lo, hi);
  dilate_axis(b.data(), a.data(), len[0], len[1], len[2], lo, hi);
  dilate_axis(a.data(), b.data(), 1, len[0], len[1] * len[2], lo, hi);
  std::array<int32_t, 6> box{INT32_MAX, INT32_MAX, INT32_MAX, -1, -1, -1};
  seg.voxels.reserve(surface.size() * 3);
  for (int64_t x = 0; x < len[0]; ++x)
    for (int64_t y = 0; y < len[1]; ++y) {
      const uint8_t* row = b.data() + (x * len[1] + y) * len[2];
      const int64_t flat_row = ((x + b0[0]) * d[1] + (y + b0[1])) * d[2] + b0[2];
      for (int64_t z = 0; z < len[2]; ++z) {
        if (!row[z]) continue;
        const int32_t n = static_cast<int32_t>(flat_row + z);
        if (frustum && !frustum[n]) continue;
        seg.voxels.push_back(n);
        const int32_t c[3] = {static_cast<int32_t>(x + b0[0]), static_cast<int32_t>(y + b0[1]),
                              static_cast<int32_t>(z + b0[2])};
        for (int k = 0; k < 3; ++k) {
          box[k] = std::min(box[k], c[k]);
          box[k + 3] = std::max(box[k + 3], c[k]);
        }
      }
    }
  seg.box = box;
}

bool boxes_overlap(const Segment& a, const Segment& b) {
  for (int k = 0; k < 3; ++k)
    if (a.box[k] > b.box[k + 3] || b.box[k] > a.box[k + 3]) return false;
  return true;
}

int64_t intersection(const Segment& a, const Segment& b, VoxelBits& bits) {
  const Segment& small = a.voxels.size() <= b.voxels.size() ? a : b;
  const Segment& large = &small == &a ? b : a;
  for (const int32_t n : small.voxels) bits.test_and_set(n);
  int64_t count = 0;
  for (const int32_t n : large.voxels) count += bits.test(n);
  for (const int32_t n : small.voxels) bits.clear(n);
  return count;
}

double iou_from(int64_t inter, const Segment& a, const Segment& b) {
  const int64_t uni = static_cast<int64_t>(a.voxels.size() + b.voxels.size()) - inter;
  return uni > 0 ? static_cast<double>(inter) / static_cast<double>(uni) : 0.0;
}

void check_volume(const PanopticVolume& v, const torch::Tensor& frustum_mask, const std::string& what) {
  P3D_CHECK_INPUT(v.distance.defined() && v.semantic.defined() && v.instance.defined(), what,
                  ": distance, semantic and instance volumes are required");
  P3D_CHECK_INPUT(v.distance.dim() == 3, what, ": distance must be a 3D volume, got shape ", v.distance.sizes());
  P3D_CHECK_INPUT(v.distance.scalar_type() == torch::kFloat32, what, ": distance must be float32, got ",
                  v.distance.scalar_type());
  P3D_CHECK_INPUT(v.semantic.sizes() == v.distance.sizes() && v.instance.sizes() == v.distance.sizes(), what,
                  ": semantic ", v.semantic.sizes(), " and instance ", v.instance.sizes(),
                  " must have the distance's shape ", v.distance.sizes());
  P3D_CHECK_INPUT(!frustum_mask.defined() ||
                      (frustum_mask.sizes() == v.distance.sizes() && frustum_mask.scalar_type() == torch::kBool),
                  what, ": frustum mask must be bool of shape ", v.distance.sizes());
  P3D_CHECK_INPUT(v.distance.numel() < INT32_MAX, what, ": volume too large (", v.distance.numel(), " voxels)");
}

}  // namespace

std::vector<Segment> extract_segments(const PanopticVolume& volume, const torch::Tensor& frustum_mask,
                                      const PanopticQualityOptions& options, const std::string& what) {
  check_volume(volume, frustum_mask, what);
  const torch::Tensor dist = volume.distance.contiguous();
  const torch::Tensor sem = volume.semantic.contiguous();
  const torch::Tensor ins = volume.instance.contiguous();
  const torch::Tensor mask = frustum_mask.defined() ? frustum_mask.contiguous() : frustum_mask;
  const std::array<int64_t, 3> d{dist.size(0), dist.size(1), dist.size(2)};

  std::vector<std::vector<SurfaceVoxel>> chunks;
  std::atomic<int64_t> bad_voxel{-1};
  dispatch_labels(sem, ins, what, [&](const auto* s, const auto* i) {
    scan_surface(dist.data_ptr<float>(), s, i, d, static_cast<float>(options.surface_threshold()), chunks,
                 bad_voxel);
  });
  if (bad_voxel >= 0) {
    const int64_t v = bad_voxel;
    const int64_t label = sem.scalar_type() == torch::kUInt8 ? sem.data_ptr<uint8_t>()[v] : sem.data_ptr<int32_t>()[v];
    throw InputError(str_cat(what, ": semantic label ", label, " outside 0..", kNumClasses - 1, " at voxel (",
                             v / (d[1] * d[2]), ", ", (v / d[2]) % d[1], ", ", v % d[2], ")"));
  }

  // Group surface voxels into instances (things) and classes (stuff).
  struct Group {
    int32_t id = 0;
    std::vector<int32_t> surface;
    std::array<int64_t, kNumClasses> counts{};
  };
  std::unordered_map<int32_t, size_t> instance_index;
  std::vector<Group> instances;
  std::array<Group, kNumClasses> stuff;
  for (const auto& chunk : chunks)
    for (const SurfaceVoxel& v : chunk) {
      if (v.id < 0) {
        stuff[static_cast<size_t>(-v.id)].surface.push_back(v.flat);
        continue;
      }
      if (v.id == 0) continue;  // thing or free label without an instance: no segment
      auto [it, inserted] = instance_index.try_emplace(v.id, instances.size());
      if (inserted) {
        instances.emplace_back();
        instances.back().id = v.id;
      }
      Group& g = instances[it->second];
      g.surface.push_back(v.flat);
      g.counts[static_cast<size_t>(v.semantic)]++;
    }
  std::sort(instances.begin(), instances.end(), [](const Group& a, const Group& b) { return a.id < b.id; });

  std::vector<Segment> segments;
  std::vector<const std::vector<int32_t>*> surfaces;
  for (const Group& g : instances) {
    int32_t label = 0;
    int64_t best = 0;
    for (int c = kFirstThingClass; c <= kLastThingClass; ++c)
      if (g.counts[c] > best) {
        best = g.counts[c];
        label = c;
      }
    if (label == 0 || options.ignored(label)) continue;
    Segment s;
    s.id = g.id;
    s.semantic = label;
    s.surface_voxels = static_cast<int64_t>(g.surface.size());
    segments.push_back(std::move(s));
    surfaces.push_back(&g.surface);
  }
  for (int c = 0; c < kNumClasses; ++c) {
    if (stuff[c].surface.empty() || options.ignored(c)) continue;
    Segment s;
    s.semantic = c;
    s.surface_voxels = static_cast<int64_t>(stuff[c].surface.size());
    segments.push_back(std::move(s));
    surfaces.push_back(&stuff[c].surface);
  }

  const int r = static_cast<int>(options.dilation());
  TORCH_CHECK(r >= 0, "PanopticQualityOptions: dilation must be >= 0, got ", r);
  const int lo = options.reference_dilation() ? 0 : -r;
  const int hi = options.reference_dilation() ? 2 * r : r;
  const bool* fm = mask.defined() ? mask.data_ptr<bool>() : nullptr;
  at::parallel_for(0, static_cast<int64_t>(segments.size()), 1, [&](int64_t s0, int64_t s1) {
    std::vector<uint8_t> a, b;
    VoxelBits bits(dist.numel());
    for (int64_t s = s0; s < s1; ++s) dilate(*surfaces[s], d, fm, lo, hi, a, b, bits, segments[s]);
  });
  segments.erase(std::remove_if(segments.begin(), segments.end(), [](const Segment& s) { return s.voxels.empty(); }),
                 segments.end());
  return segments;
}

double segment_iou(const Segment& a, const Segment& b, const std::array<int64_t, 3>& dims) {
  if (a.voxels.empty() || b.voxels.empty() || !boxes_overlap(a, b)) return 0.0;
  VoxelBits bits(dims[0] * dims[1] * dims[2]);
  return iou_from(intersection(a, b, bits), a, b);
}

std::vector<SegmentMatch> match_segments(const std::vector<Segment>& gt, const std::vector<Segment>& pred,
                                         const std::array<int64_t, 3>& dims, const PanopticQualityOptions& options,
                                         PanopticStats& stats) {
  // Candidate pairs per ground-truth segment, computed in parallel.
  std::vector<std::vector<SegmentMatch>> candidates(gt.size());
  const int64_t n = dims[0] * dims[1] * dims[2];
  at::parallel_for(0, static_cast<int64_t>(gt.size()), 1, [&](int64_t g0, int64_t g1) {
    VoxelBits bits(n);
    for (int64_t g = g0; g < g1; ++g)
      for (size_t p = 0; p < pred.size(); ++p) {
        if (pred[p].semantic != gt[g].semantic || !boxes_overlap(gt[g], pred[p])) continue;
        const double iou = iou_from(intersection(gt[g], pred[p], bits), gt[g], pred[p]);
        if (iou > options.iou_threshold())
          candidates[g].push_back({static_cast<int32_t>(g), static_cast<int32_t>(p), iou});
      }
  });
  std::vector<SegmentMatch> all;
  for (auto& c : candidates) all.insert(all.end(), c.begin(), c.end());
  std::stable_sort(all.begin(), all.end(), [](const SegmentMatch& a, const SegmentMatch& b) {
    if (a.iou != b.iou) return a.iou > b.iou;
    if (a.gt != b.gt) return a.gt < b.gt;
    return a.pred < b.pred;
  });
  std::vector<char> gt_used(gt.size(), 0), pred_used(pred.size(), 0);
  std::vector<SegmentMatch> matches;
  for (const SegmentMatch& m : all) {
    if (gt_used[m.gt] || pred_used[m.pred]) continue;
    gt_used[m.gt] = pred_used[m.pred] = 1;
    matches.push_back(m);
    ClassStats& cs = stats.per_class[gt[m.gt].semantic];
    cs.tp++;
    cs.iou_sum += m.iou;
  }
  for (size_t g = 0; g < gt.size(); ++g) {
    stats.per_class[gt[g].semantic].num_gt++;
    if (!gt_used[g]) stats.per_class[gt[g].semantic].fn++;
  }
  for (size_t p = 0; p < pred.size(); ++p)
    if (!pred_used[p]) stats.per_class[pred[p].semantic].fp++;
  return matches;
}

double SurfaceCounts::precision() const { return pred > 0 ? static_cast<double>(pred_correct) / pred : 0.0; }
double SurfaceCounts::recall() const { return gt > 0 ? static_cast<double>(gt_covered) / gt : 0.0; }
double SurfaceCounts::f1() const {
  const double p = precision(), r = recall();
  return p + r > 0 ? 2 * p * r / (p + r) : 0.0;
}
SurfaceCounts& SurfaceCounts::operator+=(const SurfaceCounts& o) {
  gt += o.gt;
  pred += o.pred;
  gt_covered += o.gt_covered;
  pred_correct += o.pred_correct;
  return *this;
}
SurfaceCounts SurfaceCounts::operator-(const SurfaceCounts& o) const {
  return {gt - o.gt, pred - o.pred, gt_covered - o.gt_covered, pred_correct - o.pred_correct};
}
VisibleByDepth& VisibleByDepth::operator+=(const VisibleByDepth& o) {
  for (int g = 0; g < kGroups; ++g)
    for (int b = 0; b < kBins; ++b) {
      gt[g][b] += o.gt[g][b];
      covered[g][b] += o.covered[g][b];
    }
  return *this;
}
GeometryCounts& GeometryCounts::operator+=(const GeometryCounts& o) {
  SurfaceCounts::operator+=(o);
  observed += o.observed;
  visible += o.visible;
  by_depth = images == 0 ? o.by_depth : by_depth && o.by_depth;
  split = images == 0 ? o.split : split && o.split;  // a sum is split when every image is
  images += o.images;
  return *this;
}

namespace {

// The surface voxels of a volume for GeometryCounts, one byte per voxel (one pass, no
// temporaries: a 256^3 volume is 16.7M voxels).
std::vector<uint8_t> geometry_surface(const PanopticVolume& v, const torch::Tensor& frustum_mask,
                                      const PanopticQualityOptions& o) {
  const torch::Tensor d = v.distance.contiguous();
  const torch::Tensor sem = v.semantic.contiguous();
  const torch::Tensor fm = frustum_mask.defined() ? frustum_mask.contiguous() : frustum_mask;
  const int64_t n = d.numel();
  const float* dist = d.data_ptr<float>();
  const bool* mask = fm.defined() ? fm.data_ptr<bool>() : nullptr;
  std::array<uint8_t, kNumClasses> excluded{};
  for (int32_t c : o.ignored_classes())
    if (c != kFreeSpace && c >= 0 && c < kNumClasses) excluded[static_cast<size_t>(c)] = 1;
  const auto thr = static_cast<float>(o.surface_threshold());
  std::vector<uint8_t> out(static_cast<size_t>(n));
  auto fill = [&](const auto* labels) {
    at::parallel_for(0, n, 1 << 16, [&](int64_t b, int64_t e) {
      for (int64_t i = b; i < e; ++i) {
        const auto c = static_cast<int64_t>(labels[i]);
        const bool ignored = c >= 0 && c < kNumClasses && excluded[static_cast<size_t>(c)];
        out[static_cast<size_t>(i)] = std::abs(dist[i]) < thr && (!mask || mask[i]) && !ignored;
      }
    });
  };
  if (sem.scalar_type() == torch::kUInt8)
    fill(sem.data_ptr<uint8_t>());
  else
    fill(sem.to(torch::kInt32).data_ptr<int32_t>());
  return out;
}

// `m` ([D0, D1, D2], one byte per voxel) dilated by the symmetric (2r+1)^3 box, with the
// segments' separable passes.
void dilate_box(std::vector<uint8_t>& m, const std::array<int64_t, 3>& d, int64_t r) {
  std::vector<uint8_t> t(m.size());
  const int lo = -static_cast<int>(r), hi = static_cast<int>(r);
  dilate_last_axis(m.data(), t.data(), d[0] * d[1], d[2], lo, hi);
  dilate_axis(t.data(), m.data(), d[0], d[1], d[2], lo, hi);
  dilate_axis(m.data(), t.data(), 1, d[0], d[1] * d[2], lo, hi);
  m.swap(t);
}

// Voxels set in a and b (and in `region` when given).
int64_t count_both(const std::vector<uint8_t>& a, const std::vector<uint8_t>& b,
                   const std::vector<uint8_t>* region = nullptr) {
  int64_t n = 0;
  if (region)
    for (size_t i = 0; i < a.size(); ++i) n += a[i] & b[i] & (*region)[i];
  else
    for (size_t i = 0; i < a.size(); ++i) n += a[i] & b[i];
  return n;
}

// VisibleByDepth of one image: every ground-truth surface voxel (gs) in the observed region,
// by its group and the depth bin of its z slice; covered when near_pred has it.
void add_visible_by_depth(const PanopticVolume& gt, const std::vector<uint8_t>& gs, const std::vector<uint8_t>& near_pred,
                          const std::vector<uint8_t>& region, const std::vector<double>& slice_depth, GeometryCounts& g) {
  const int64_t D2 = gt.distance.size(2);
  P3D_CHECK_INPUT(static_cast<int64_t>(slice_depth.size()) == D2, "geometry: ", slice_depth.size(),
                  " slice depths for a volume of ", D2, " z slices");
  const torch::Tensor sem = gt.semantic.to(torch::kInt).contiguous();
  const int32_t* label = sem.data_ptr<int32_t>();
  std::vector<int> bin(static_cast<size_t>(D2));
  for (int64_t k = 0; k < D2; ++k)
    bin[static_cast<size_t>(k)] = std::clamp(static_cast<int>(std::floor(slice_depth[static_cast<size_t>(k)])), 0,
                                             VisibleByDepth::kBins - 1);
  for (size_t i = 0; i < gs.size(); ++i) {
    if (!(gs[i] & region[i])) continue;
    const int32_t c = label[i];
    const int group = surface_kind(c);
    if (group < 0) continue;
    const int b = bin[i % static_cast<size_t>(D2)];
    ++g.visible.gt[group][b];
    g.visible.covered[group][b] += near_pred[i];
  }
  g.by_depth = true;
}

}  // namespace

GeometryCounts geometry_counts(const PanopticVolume& gt, const PanopticVolume* pred, const torch::Tensor& frustum_mask,
                               const PanopticQualityOptions& options, const torch::Tensor& observed,
                               const std::vector<double>& slice_depth) {
  GeometryCounts g;
  g.images = 1;
  const std::array<int64_t, 3> dims{gt.distance.size(0), gt.distance.size(1), gt.distance.size(2)};
  std::vector<uint8_t> region;
  if (observed.defined()) {
    P3D_CHECK_INPUT(observed.sizes() == gt.distance.sizes() && observed.scalar_type() == torch::kBool,
                    "geometry: the observed region must be bool of the volume's shape ", gt.distance.sizes());
    const torch::Tensor oc = observed.contiguous();
    region.assign(oc.data_ptr<bool>(), oc.data_ptr<bool>() + oc.numel());
    g.split = true;
  }
  const std::vector<uint8_t>* in_region = g.split ? &region : nullptr;
  const std::vector<uint8_t> gs = geometry_surface(gt, frustum_mask, options);
  g.gt = std::count(gs.begin(), gs.end(), uint8_t{1});
  if (in_region) g.observed.gt = count_both(gs, gs, in_region);
  if (!pred) {
    if (in_region && !slice_depth.empty()) add_visible_by_depth(gt, gs, std::vector<uint8_t>(gs.size(), 0), region, slice_depth, g);
    return g;
  }
  std::vector<uint8_t> ps = geometry_surface(*pred, frustum_mask, options);
  g.pred = std::count(ps.begin(), ps.end(), uint8_t{1});
  std::vector<uint8_t> near_gt = gs;
  dilate_box(near_gt, dims, options.dilation());
  g.pred_correct = count_both(ps, near_gt);
  if (in_region) {
    g.observed.pred = count_both(ps, ps, in_region);
    g.observed.pred_correct = count_both(ps, near_gt, in_region);
  }
  std::vector<uint8_t>& near_pred = ps;
  dilate_box(near_pred, dims, options.dilation());
  g.gt_covered = count_both(gs, near_pred);
  if (in_region) g.observed.gt_covered = count_both(gs, near_pred, in_region);
  if (in_region && !slice_depth.empty()) add_visible_by_depth(gt, gs, near_pred, region, slice_depth, g);
  return g;
}

ImageResult evaluate_image(const PanopticVolume& gt, const PanopticVolume* pred, const torch::Tensor& frustum_mask,
                           const PanopticQualityOptions& options, const std::string& name,
                           const torch::Tensor& observed, const std::vector<double>& slice_depth) {
  ImageResult r;
  r.name = name;
  const std::vector<Segment> gt_segments =
      extract_segments(gt, frustum_mask, options, name.empty() ? "ground truth" : name + ": ground truth");
  std::vector<Segment> pred_segments;
  if (pred) {
    P3D_CHECK_INPUT(pred->distance.defined() && pred->distance.sizes() == gt.distance.sizes(), name,
                    ": prediction shape ", pred->distance.defined() ? pred->distance.sizes() : torch::IntArrayRef{},
                    " differs from the ground truth's ", gt.distance.sizes());
    pred_segments = extract_segments(*pred, frustum_mask, options, name.empty() ? "prediction" : name + ": prediction");
  } else {
    r.missing_prediction = true;
  }
  r.num_gt_segments = static_cast<int64_t>(gt_segments.size());
  r.num_pred_segments = static_cast<int64_t>(pred_segments.size());
  const std::array<int64_t, 3> dims{gt.distance.size(0), gt.distance.size(1), gt.distance.size(2)};
  r.matches = match_segments(gt_segments, pred_segments, dims, options, r.stats);
  r.geometry = geometry_counts(gt, pred, frustum_mask, options, observed, slice_depth);
  return r;
}

void PanopticAccumulator::add(ImageResult result) {
  totals_ += result.stats;
  geometry_ += result.geometry;
  images_.push_back(std::move(result));
}

}  // namespace p3d::eval
