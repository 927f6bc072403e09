// SPDX-License-Identifier: MIT
#include "eval/prediction.h"

#include <cmath>
#include <filesystem>

#include "core/atomic_file.h"
#include "core/error.h"
#include "data/tensor_convert.h"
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
  io::write_npz(path, {{"distance", &distance}, {"semantic", &semantic}, {"instance", &instance}}, compressed);
}

namespace {

io::NdArray read_key(const io::NpzReader& npz, const std::string& path, const std::string& key,
                     const std::array<int64_t, 3>& dims) {
  P3D_CHECK_INPUT(npz.contains(key), path, ": missing key '", key, "' (a prediction needs distance, semantic, instance)");
  io::NdArray a = npz.read(key);
  io::check_shape(a, {dims[0], dims[1], dims[2]}, str_cat(path, ": key '", key, "'"));
  return a;
}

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

}  // namespace

PanopticVolume read_prediction(const std::string& path, const std::array<int64_t, 3>& dims) {
  const io::NpzReader npz(path);
  PanopticVolume v;
  io::NdArray distance = read_key(npz, path, "distance", dims);
  P3D_CHECK_INPUT(distance.dtype == io::DType::kFloat32 || distance.dtype == io::DType::kFloat64 ||
                      distance.dtype == io::DType::kFloat16,
                  path, ": key 'distance' must be floating point, got ", io::dtype_name(distance.dtype));
  if (distance.dtype != io::DType::kFloat32) distance = distance.cast(io::DType::kFloat32);
  const float* dp = distance.ptr<float>();
  for (int64_t i = 0; i < distance.numel(); ++i)
    P3D_CHECK_INPUT(!std::isnan(dp[i]), path, ": key 'distance' is NaN at voxel (", i / (dims[1] * dims[2]), ", ",
                    (i / dims[2]) % dims[1], ", ", i % dims[2], ")");
  v.distance = data::ndarray_to_tensor(std::move(distance));
  v.semantic = labels_to_int32(read_key(npz, path, "semantic", dims), path, "semantic");
  v.instance = labels_to_int32(read_key(npz, path, "instance", dims), path, "instance");
  return v;
}

std::string mesh_prediction_path(const std::string& pred_root, const std::string& sample_name) {
  std::string p = prediction_path(pred_root, sample_name);
  return p.substr(0, p.size() - 4) + ".ply";
}

PanopticVolume read_mesh_prediction(const std::string& path, const geometry::FrustumGrid& grid) {
  const io::Mesh mesh = io::read_ply(path);
  P3D_CHECK_INPUT(!mesh.semantic.empty(), path, ": the mesh has no 'semantic' vertex property");
  geometry::VoxelizedMesh v = geometry::voxelize_mesh(mesh, grid);
  const auto& d = grid.grid_dims();
  PanopticVolume out;
  out.distance = torch::from_blob(v.distance.data(), {d[0], d[1], d[2]}, torch::kFloat32).clone();
  out.semantic = torch::from_blob(v.semantic.data(), {d[0], d[1], d[2]}, torch::kInt32).clone();
  out.instance = torch::from_blob(v.instance.data(), {d[0], d[1], d[2]}, torch::kInt32).clone();
  return out;
}

}  // namespace p3d::eval
