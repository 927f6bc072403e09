// SPDX-License-Identifier: MIT
#include "sparse/sparse_tensor.h"

#include <ATen/Parallel.h>

namespace p3d::sparse {

// ---------------------------------------------------------------------------------------------
// CoordinateManager

CoordinateSetPtr CoordinateManager::downsample(const CoordinateSetPtr& in, int64_t factor) {
  TORCH_CHECK(in != nullptr, "sparse: downsample of an undefined coordinate set");
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = downsampled_.find({in->id, factor});
    if (it != downsampled_.end()) return it->second;
  }
  CoordinateSetPtr out = downsample_coordinates(*in, factor);
  std::lock_guard<std::mutex> lock(mutex_);
  auto [it, inserted] = downsampled_.emplace(std::make_pair(in->id, factor), out);
  if (inserted) parents_[{it->second->id, factor}] = in;
  return it->second;
}

CoordinateSetPtr CoordinateManager::expand(const CoordinateSetPtr& in, int64_t kernel_size,
                                           int64_t factor, const at::Tensor& region) {
  TORCH_CHECK(in != nullptr, "sparse: expand of an undefined coordinate set");
  if (region.defined()) return expand_coordinates(*in, kernel_size, factor, region.contiguous());
  const auto key = std::make_tuple(in->id, kernel_size, factor);
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = expanded_.find(key);
    if (it != expanded_.end()) return it->second;
  }
  CoordinateSetPtr out = expand_coordinates(*in, kernel_size, factor);
  std::lock_guard<std::mutex> lock(mutex_);
  return expanded_.emplace(key, out).first->second;
}

CoordinateSetPtr CoordinateManager::parent(const CoordinateSetPtr& coarse, int64_t factor) const {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = parents_.find({coarse->id, factor});
  return it == parents_.end() ? nullptr : it->second;
}

KernelMapPtr CoordinateManager::kernel_map(const CoordinateSetPtr& in,
                                           const CoordinateSetPtr& out, int64_t kernel_size,
                                           bool transposed) {
  const auto key = std::make_tuple(in->id, out->id, kernel_size, transposed);
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = maps_.find(key);
    if (it != maps_.end()) return it->second;
  }
  KernelMapPtr map = transposed ? build_kernel_map(*in, *out, kernel_size, out->stride, -1)
                                : build_kernel_map(*in, *out, kernel_size, in->stride, +1);
  std::lock_guard<std::mutex> lock(mutex_);
  return maps_.emplace(key, map).first->second;
}

int64_t CoordinateManager::cached_kernel_maps() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return static_cast<int64_t>(maps_.size());
}

int64_t CoordinateManager::kernel_map_bytes() const {
  std::lock_guard<std::mutex> lock(mutex_);
  int64_t bytes = 0;
  for (const auto& kv : maps_) bytes += kv.second->memory_bytes();
  return bytes;
}

// ---------------------------------------------------------------------------------------------
// SparseTensor

namespace {
void check_features(const at::Tensor& f, int64_t n) {
  TORCH_CHECK(f.defined(), "sparse: features are undefined");
  TORCH_CHECK(f.dim() == 2, "sparse: features must be [N, C], got ", f.sizes());
  TORCH_CHECK(f.size(0) == n, "sparse: ", f.size(0), " feature rows for ", n, " coordinates");
  TORCH_CHECK(f.scalar_type() == at::kFloat || f.scalar_type() == at::kDouble,
              "sparse: features must be float32 or float64, got ", f.scalar_type());
  TORCH_CHECK(f.device().is_cpu(), "sparse: features on ", f.device(),
              "; only the CPU path exists so far");
}
}  // namespace

SparseTensor::SparseTensor(at::Tensor features, CoordinateSetPtr coords, ManagerPtr manager)
    : features_(std::move(features)), coords_(std::move(coords)), manager_(std::move(manager)) {
  TORCH_CHECK(coords_ != nullptr, "sparse: undefined coordinate set");
  check_features(features_, coords_->size());
  if (!manager_) manager_ = std::make_shared<CoordinateManager>();
}

SparseTensor SparseTensor::from_coordinates(const at::Tensor& coords, at::Tensor features,
                                            int64_t stride, ManagerPtr manager) {
  return SparseTensor(std::move(features), make_coordinate_set(coords, stride),
                      std::move(manager));
}

SparseTensor SparseTensor::with_features(at::Tensor features) const {
  return SparseTensor(std::move(features), coords_, manager_);
}

// ---------------------------------------------------------------------------------------------
// Construction and conversion

at::Tensor voxelize_points(const at::Tensor& points, const at::Tensor& batch, double voxel_size) {
  TORCH_CHECK(points.dim() == 2 && points.size(1) == 3, "sparse: points must be [N, 3], got ",
              points.sizes());
  TORCH_CHECK(batch.dim() == 1 && batch.size(0) == points.size(0), "sparse: batch must be [",
              points.size(0), "], got ", batch.sizes());
  TORCH_CHECK(voxel_size > 0, "sparse: voxel size must be > 0, got ", voxel_size);
  at::Tensor v = at::floor(points.to(at::kDouble) / voxel_size);
  if (v.numel() > 0) {
    TORCH_CHECK(v.min().item<double>() >= kMinCoord && v.max().item<double>() <= kMaxCoord,
                "sparse: voxelized points outside [", kMinCoord, ", ", kMaxCoord, "]");
  }
  return at::cat({batch.to(at::kInt).unsqueeze(1), v.to(at::kInt)}, 1);
}

SparseTensor quantize(const at::Tensor& coords, const at::Tensor& features, Quantization mode,
                      int64_t stride, ManagerPtr manager) {
  check_features(features, coords.size(0));
  Deduplicated d = deduplicate_coordinates(coords, stride);
  const int64_t n = coords.size(0), m = d.set->size();
  at::Tensor f;
  if (m == n) {
    f = features;
  } else if (mode == Quantization::kMean) {
    at::Tensor index = d.inverse.unsqueeze(1).expand({n, features.size(1)});
    at::Tensor sum = at::zeros({m, features.size(1)}, features.options()).scatter_add(0, index, features);
    at::Tensor count = at::bincount(d.inverse, {}, m).to(features.scalar_type());
    f = sum / count.unsqueeze(1);
  } else {
    // kFirst: the first row of every voxel; kRandom: the row of smallest random rank.
    std::vector<int64_t> chosen(static_cast<size_t>(m), -1);
    const int64_t* inv = d.inverse.data_ptr<int64_t>();
    if (mode == Quantization::kFirst) {
      for (int64_t i = n - 1; i >= 0; --i) chosen[inv[i]] = i;
    } else {
      at::Tensor rank = at::randperm(n, at::kLong);
      const int64_t* r = rank.data_ptr<int64_t>();
      std::vector<int64_t> best(static_cast<size_t>(m), INT64_MAX);
      for (int64_t i = 0; i < n; ++i)
        if (r[i] < best[inv[i]]) {
          best[inv[i]] = r[i];
          chosen[inv[i]] = i;
        }
    }
    at::Tensor idx = at::from_blob(chosen.data(), {m}, at::kLong).clone();
    f = features.index_select(0, idx);
  }
  return SparseTensor(f, d.set, std::move(manager));
}

namespace {
int64_t floor_div(int64_t a, int64_t b) { return a >= 0 ? a / b : -((-a + b - 1) / b); }
}  // namespace

at::Tensor to_dense(const SparseTensor& x, int64_t batch_size, std::array<int64_t, 3> shape,
                    std::array<int64_t, 3> origin, double default_value) {
  const int64_t n = x.size(), c = x.channels(), s = x.stride();
  at::Tensor lin = at::empty({n}, at::kLong);
  int64_t* l = lin.data_ptr<int64_t>();
  const int32_t* p = x.coordinates().data_ptr<int32_t>();
  for (int64_t i = 0; i < n; ++i) {
    const int64_t b = p[4 * i];
    TORCH_CHECK(b < batch_size, "sparse: to_dense: batch index ", b, " >= batch size ", batch_size);
    int64_t idx[3];
    for (int a = 0; a < 3; ++a) {
      const int64_t rel = p[4 * i + a + 1] - origin[a];
      idx[a] = floor_div(rel, s);
      TORCH_CHECK(rel % s == 0 && idx[a] >= 0 && idx[a] < shape[a], "sparse: to_dense: coordinate ",
                  p[4 * i + a + 1], " on axis ", a, " outside origin ", origin[a], " + [0, ",
                  shape[a], ") * ", s);
    }
    l[i] = ((b * shape[0] + idx[0]) * shape[1] + idx[1]) * shape[2] + idx[2];
  }
  at::Tensor flat = at::full({batch_size * shape[0] * shape[1] * shape[2], c}, default_value,
                             x.features().options());
  flat = flat.index_put({lin}, x.features());
  return flat.view({batch_size, shape[0], shape[1], shape[2], c}).permute({0, 4, 1, 2, 3}).contiguous();
}

SparseTensor from_dense(const at::Tensor& dense, const at::Tensor& mask, int64_t stride,
                        std::array<int64_t, 3> origin, ManagerPtr manager) {
  TORCH_CHECK(dense.dim() == 5, "sparse: from_dense needs [B, C, X, Y, Z], got ", dense.sizes());
  TORCH_CHECK(mask.dim() == 4 && mask.scalar_type() == at::kBool && mask.size(0) == dense.size(0) &&
                  mask.size(1) == dense.size(2) && mask.size(2) == dense.size(3) &&
                  mask.size(3) == dense.size(4),
              "sparse: from_dense mask must be bool [B, X, Y, Z] matching ", dense.sizes(), ", got ",
              mask.scalar_type(), " ", mask.sizes());
  at::Tensor nz = mask.nonzero();  // [M, 4] row-major order
  at::Tensor coords = nz.clone();
  for (int a = 0; a < 3; ++a) coords.select(1, a + 1).mul_(stride).add_(origin[a]);
  at::Tensor features = dense.permute({0, 2, 3, 4, 1}).index({mask});
  return SparseTensor(features.contiguous(), make_coordinate_set(coords, stride), std::move(manager));
}

std::pair<at::Tensor, at::Tensor> features_at(const SparseTensor& x, const at::Tensor& query,
                                              double default_value) {
  TORCH_CHECK(query.dim() == 2 && query.size(1) == 4, "sparse: query must be [M, 4], got ",
              query.sizes());
  at::Tensor q = query.to(at::kLong).contiguous();
  const int64_t m = q.size(0);
  at::Tensor idx = at::empty({m}, at::kLong);
  const int64_t* qp = q.data_ptr<int64_t>();
  int64_t* ip = idx.data_ptr<int64_t>();
  const CoordHash& h = x.coordinate_set()->hash();
  at::parallel_for(0, m, 4096, [&](int64_t b, int64_t e) {
    for (int64_t i = b; i < e; ++i) {
      const int64_t* c = qp + 4 * i;
      ip[i] = (c[0] < 0 || c[0] > kMaxBatch) ? -1 : h.find(c[0], c[1], c[2], c[3]);
    }
  });
  at::Tensor found = idx >= 0;
  at::Tensor out = at::full({m, x.channels()}, default_value, x.features().options());
  out = out.index_put({found}, x.features().index_select(0, idx.index({found})));
  return {out, found};
}

}  // namespace p3d::sparse
