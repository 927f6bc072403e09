// SPDX-License-Identifier: MIT
#include "eval/prediction.h"

#include <cmath>
#include <filesystem>

#include "core/atomic_file.h"
#include "core/error.h"
#include "data/tensor_convert.h"
#include "eval/resolution.h"
#include "geometry/voxelize.h"
#include "io/npz.h"
#include "io/ply.h"

namespace p3d::eval {

std::string prediction_path(const std::string& pred_root, const std::string& sample_name) {
  const size_t slash = sample_name.find('/');
  P3D_CHECK_INPUT(slash != std::string::npos && slash > 0 && slash + 1 < sample_name.size(), sample_name,
                  ": sample name must be 'scene_id/image_id'");
  return pred_root + "/" + sample_name.substr(0, slash) + "/prediction_" + sample_name.substr(slash + 1) + ".npz";
}

void write_prediction(const std::string& path, const PanopticVolume& volume, bool compressed) {
  TORCH_CHECK(volume.distance.defined() && volume.semantic.defined() && volume.instance.defined(),
              "write_prediction: distance, semantic and instance are required");
  TORCH_CHECK(volume.distance.dim() == 3 && volume.semantic.sizes() == volume.distance.sizes() &&
                  volume.instance.sizes() == volume.distance.sizes(),
              "write_prediction: volumes must share one 3D shape, got ", volume.distance.sizes(), ", ",
              volume.semantic.sizes(), ", ", volume.instance.sizes());
  const io::NdArray distance = data::tensor_to_ndarray(volume.distance.to(torch::kFloat32));
  const io::NdArray semantic = data::tensor_to_ndarray(volume.semantic.to(torch::kInt32));
  const io::NdArray instance = data::tensor_to_ndarray(volume.instance.to(torch::kInt32));
  const std::filesystem::path parent = std::filesystem::path(path).parent_path();
  if (!parent.empty()) make_directories(parent.string());
  // zlib level 1 (io::write_npz: ~2.4x faster than level 6, files ~20 % larger; the demo's
  // prediction 505 -> 623 KB).
  io::write_npz(path, {{"distance", &distance}, {"semantic", &semantic}, {"instance", &instance}}, compressed,
                /*deflate_level=*/1);
}

namespace {

io::NdArray read_key(const io::NpzReader& npz, const std::string& path, const std::string& key,
                     const std::array<int64_t, 3>& dims) {
  P3D_CHECK_INPUT(npz.contains(key), path, ": missing key '", key, "' (a prediction needs distance, semantic, instance)");
  io::NdArray a = npz.read(key);
  io::check_shape(a, {dims[0], dims[1], dims[2]}, str_cat(path, ": key '", key, "'"));
  return a;
}

std::string shape_text(const std::array<int64_t, 3>& d) { return str_cat("(", d[0], ", ", d[1], ", ", d[2], ")"); }

bool is_integer(io::DType t) {
  return t == io::DType::kUInt8 || t == io::DType::kInt16 || t == io::DType::kInt32 || t == io::DType::kUInt32 ||
         t == io::DType::kInt64 || t == io::DType::kBool;
}

torch::Tensor labels_to_int32(io::NdArray a, const std::string& path, const std::string& key) {
  P3D_CHECK_INPUT(is_integer(a.dtype), path, ": key '", key, "' must hold integers, got ", io::dtype_name(a.dtype));
  if (a.dtype != io::DType::kInt32) {
    for (int64_t i = 0; i < a.numel(); ++i) {
      const double v = a.value_as_double(i);
      P3D_CHECK_INPUT(v >= INT32_MIN && v <= INT32_MAX, path, ": key '", key, "': value ", v,
                      " outside the int32 range at index ", i);
    }
    a = a.cast(io::DType::kInt32);
  }
  return data::ndarray_to_tensor(std::move(a));
}

// Reads a prediction whose shape is one of `accepted` (the distance's shape decides; the labels
// must have the same).
PanopticVolume read_prediction_of_shape(const std::string& path, const std::vector<std::array<int64_t, 3>>& accepted) {
  const io::NpzReader npz(path);
  P3D_CHECK_INPUT(npz.contains("distance"), path,
                  ": missing key 'distance' (a prediction needs distance, semantic, instance)");
  io::NdArray distance = npz.read("distance");
  std::array<int64_t, 3> dims = accepted.front();
  bool shape_ok = false;
  for (const auto& d : accepted)
    if (distance.shape == std::vector<int64_t>{d[0], d[1], d[2]}) {
      dims = d;
      shape_ok = true;
    }
  if (!shape_ok) {
    std::string want = shape_text(accepted.front());
    for (size_t i = 1; i < accepted.size(); ++i) want += " or " + shape_text(accepted[i]);
    throw InputError(str_cat(path, ": key 'distance': expected shape ", want, ", got ", distance.shape_string()));
  }
  P3D_CHECK_INPUT(distance.dtype == io::DType::kFloat32 || distance.dtype == io::DType::kFloat64 ||
                      distance.dtype == io::DType::kFloat16,
                  path, ": key 'distance' must be floating point, got ", io::dtype_name(distance.dtype));
  if (distance.dtype != io::DType::kFloat32) distance = distance.cast(io::DType::kFloat32);
  const float* dp = distance.ptr<float>();
  for (int64_t i = 0; i < distance.numel(); ++i)
    P3D_CHECK_INPUT(!std::isnan(dp[i]), path, ": key 'distance' is NaN at voxel (", i / (dims[1] * dims[2]), ", ",
                    (i / dims[2]) % dims[1], ", ", i % dims[2], ")");
  PanopticVolume v;
  v.distance = data::ndarray_to_tensor(std::move(distance));
  v.semantic = labels_to_int32(read_key(npz, path, "semantic", dims), path, "semantic");
  v.instance = labels_to_int32(read_key(npz, path, "instance", dims), path, "instance");
  return v;
}

// A tensor that takes over `values` (no copy of the 256^3 volumes).
template <class T>
torch::Tensor owning_tensor(std::vector<T>&& values, const std::array<int64_t, 3>& dims, torch::ScalarType type) {
  auto* owner = new std::vector<T>(std::move(values));
  return torch::from_blob(
      owner->data(), {dims[0], dims[1], dims[2]}, [owner](void*) { delete owner; }, torch::TensorOptions().dtype(type));
}

}  // namespace

PanopticVolume read_prediction(const std::string& path, const std::array<int64_t, 3>& dims) {
  return read_prediction_of_shape(path, {dims});
}

std::string mesh_prediction_path(const std::string& pred_root, const std::string& sample_name) {
  std::string p = prediction_path(pred_root, sample_name);
  return p.substr(0, p.size() - 4) + ".ply";
}

PanopticVolume read_mesh_prediction(const std::string& path, const geometry::FrustumGrid& grid, int factor) {
  TORCH_CHECK(factor >= 1, "read_mesh_prediction: factor must be >= 1, got ", factor);
  const io::Mesh mesh = io::read_ply(path);
  P3D_CHECK_INPUT(!mesh.semantic.empty(), path,
                  ": the mesh has no 'semantic' vertex property (a mesh prediction needs semantic and instance)");
  // Voxels farther than the band keep its value, factor + 0.5 data voxels: still off the surface
  // (|d| >= 1) in evaluation voxels.
  geometry::VoxelizedMesh v = geometry::voxelize_mesh(mesh, grid, factor + 0.5);
  const auto& d = grid.grid_dims();
  PanopticVolume fine{owning_tensor(std::move(v.distance), d, torch::kFloat32),
                      owning_tensor(std::move(v.semantic), d, torch::kInt32),
                      owning_tensor(std::move(v.instance), d, torch::kInt32)};
  return factor > 1 ? downsample_volume(fine, factor) : fine;
}

std::string prediction_path(const std::string& pred_root, const std::string& sample_name, PredictionFormat format) {
  return format == PredictionFormat::kPly ? mesh_prediction_path(pred_root, sample_name)
                                          : prediction_path(pred_root, sample_name);
}

PanopticVolume read_prediction_for_evaluation(const std::string& path, PredictionFormat format,
                                              const geometry::FrustumGrid& grid, int factor) {
  if (format == PredictionFormat::kPly) return read_mesh_prediction(path, grid, factor);
  const auto& d = grid.grid_dims();
  if (factor == 1) return read_prediction(path, d);
  const std::array<int64_t, 3> coarse{d[0] / factor, d[1] / factor, d[2] / factor};
  PanopticVolume v = read_prediction_of_shape(path, {d, coarse});
  if (v.distance.size(0) == d[0] && v.distance.size(1) == d[1] && v.distance.size(2) == d[2])
    v = downsample_volume(v, factor);
  return v;
}

}  // namespace p3d::eval
