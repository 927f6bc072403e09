// SPDX-License-Identifier: MIT
#include "data/inspect.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <map>

#include "core/atomic_file.h"
#include "core/labels.h"
#include "io/image.h"
#include "io/mesh.h"
#include "io/ply.h"

namespace p3d::data {

double BackprojectionCheck::label_agreement() const {
  return labelled ? static_cast<double>(agreeing) / labelled : std::numeric_limits<double>::quiet_NaN();
}

BackprojectionCheck check_backprojection(const geometry::FrustumGrid& grid, const torch::Tensor& depth,
                                         const torch::Tensor& semantic2d, const torch::Tensor& distance,
                                         const torch::Tensor& semantic3d) {
  const auto& d = grid.grid_dims();
  TORCH_CHECK(depth.dim() == 2 && depth.scalar_type() == torch::kFloat32, "check_backprojection: depth must be [h, w] float32, got ",
              depth.sizes(), " ", depth.scalar_type());
  TORCH_CHECK(semantic2d.sizes() == depth.sizes() && semantic2d.scalar_type() == torch::kInt64,
              "check_backprojection: semantic2d must be int64 of the depth's size ", depth.sizes(), ", got ",
              semantic2d.sizes(), " ", semantic2d.scalar_type());
  TORCH_CHECK(distance.sizes() == torch::IntArrayRef(d.data(), 3) && distance.scalar_type() == torch::kFloat32,
              "check_backprojection: distance must be float32 of the grid's dims, got ", distance.sizes());
  TORCH_CHECK(semantic3d.sizes() == torch::IntArrayRef(d.data(), 3) && semantic3d.scalar_type() == torch::kUInt8,
              "check_backprojection: semantic3d must be uint8 of the grid's dims, got ", semantic3d.sizes());
  const torch::Tensor dep = depth.contiguous();
  const auto pixels = geometry::backproject_depth(grid, dep.data_ptr<float>(), static_cast<int>(dep.size(1)),
                                                  static_cast<int>(dep.size(0)));
  const auto dist = distance.accessor<float, 3>();
  const auto sem3 = semantic3d.accessor<uint8_t, 3>();
  const auto sem2 = semantic2d.accessor<int64_t, 2>();
  BackprojectionCheck c;
  c.pixels = static_cast<int64_t>(pixels.size());
  for (const auto& px : pixels) {
    const geometry::Index3 v = px.voxel;
    if (grid.in_bounds(v) && std::abs(dist[v[0]][v[1]][v[2]]) < 1.0f) ++c.hits;
    // Labels sit on surface voxels only: look along z, the axis closest to the viewing ray.
    for (const int64_t o : {0, 1, -1, 2, -2}) {
      const geometry::Index3 n{v[0], v[1], v[2] + o};
      if (!grid.in_bounds(n)) continue;
      const int64_t label = sem3[n[0]][n[1]][n[2]];
      if (label == 0) continue;
      ++c.labelled;
      if (sem2[px.v][px.u] == label) ++c.agreeing;
      break;
    }
  }
  return c;
}

nlohmann::json inspect_sample(const Dataset& dataset, size_t index, const std::string& out_dir) {
  const Sample s = dataset.load(index);
  const DatasetOptions& o = dataset.options();
  geometry::FrustumGridOptions go = o.grid;
  go.intrinsics = s.depth_intrinsics;
  const geometry::FrustumGrid grid(go);
  make_directories(out_dir);

  nlohmann::json j;
  j["name"] = s.name;
  j["dataset"] = dataset_kind_name(o.kind);
  j["image_width"] = s.color_u8.size(1);
  j["image_height"] = s.color_u8.size(0);

  const torch::Tensor valid = s.depth_full.gt(0);
  const int64_t num_valid = valid.sum().item<int64_t>();
  j["depth_valid_pixels"] = num_valid;
  if (num_valid > 0) {
    const torch::Tensor values = s.depth_full.masked_select(valid);
    j["depth_min"] = values.min().item<double>();
    j["depth_max"] = values.max().item<double>();
  } else {
    j["depth_min"] = nullptr;
    j["depth_max"] = nullptr;
  }

  j["num_instances_2d"] = s.instances2d.size();
  nlohmann::json instances = nlohmann::json::array();
  for (const Instance2d& inst : s.instances2d)
    instances.push_back({{"id", inst.stored_id}, {"target_id", inst.id}, {"semantic", inst.semantic},
                         {"class", class_name(inst.semantic)}, {"pixels", inst.pixels},
                         {"box", {inst.box[0], inst.box[1], inst.box[2], inst.box[3]}}});
  j["instances_2d"] = instances;

  j["frustum_voxels"] = s.frustum_mask.sum().item<int64_t>();
  const torch::Tensor surface = s.distance.abs().lt(1.0);
  j["surface_voxels"] = surface.sum().item<int64_t>();

  // Surface voxels: counts per class and the two coloured point clouds.
  const torch::Tensor coords = surface.nonzero();  // [S, 3] int64
  const auto acc = coords.accessor<int64_t, 2>();
  const auto sem = s.semantic3d.accessor<uint8_t, 3>();
  const auto ins = s.instance3d.accessor<uint8_t, 3>();
  // Instance ids of the PLY are the stored ids (as in the files), mapped back from target ids.
  std::map<int32_t, int32_t> target_to_stored;
  for (const Instance2d& inst : s.instances2d) target_to_stored[inst.id] = inst.stored_id;
  std::map<int32_t, int64_t> counts;
  io::Mesh by_class, by_instance;
  for (int64_t r = 0; r < acc.size(0); ++r) {
    const int64_t x = acc[r][0], y = acc[r][1], z = acc[r][2];
    const int32_t c = sem[x][y][z];
    const int32_t target = ins[x][y][z];
    const int32_t stored = target ? target_to_stored[target] : 0;
    counts[c]++;
    const geometry::Vec3 p = grid.grid_to_camera({static_cast<double>(x), static_cast<double>(y), static_cast<double>(z)});
    const std::array<float, 3> pf{static_cast<float>(p[0]), static_cast<float>(p[1]), static_cast<float>(p[2])};
    by_class.positions.push_back(pf);
    by_class.colors.push_back(class_color(c));
    by_class.semantic.push_back(c);
    by_class.instance.push_back(stored);
    by_instance.positions.push_back(pf);
    by_instance.colors.push_back(instance_color(stored));
    by_instance.semantic.push_back(c);
    by_instance.instance.push_back(stored);
  }
  nlohmann::json semantic_counts = nlohmann::json::object();
  for (const auto& [c, n] : counts) semantic_counts[std::to_string(c)] = n;
  j["surface_semantic_counts"] = semantic_counts;

  // Back-projection of the 160x120 depth: hit rate and a point cloud coloured by the image.
  const torch::Tensor depth = s.depth.contiguous();
  const auto pixels = geometry::backproject_depth(grid, depth.data_ptr<float>(), static_cast<int>(depth.size(1)),
                                                  static_cast<int>(depth.size(0)));
  const auto rgb = s.color_u8.accessor<uint8_t, 3>();
  io::Mesh cloud;
  const double sx = static_cast<double>(s.color_u8.size(1)) / depth.size(1);
  const double sy = static_cast<double>(s.color_u8.size(0)) / depth.size(0);
  for (const auto& px : pixels) {
    cloud.positions.push_back({static_cast<float>(px.camera[0]), static_cast<float>(px.camera[1]),
                               static_cast<float>(px.camera[2])});
    const int64_t iu = std::min<int64_t>(s.color_u8.size(1) - 1, static_cast<int64_t>((px.u + 0.5) * sx));
    const int64_t iv = std::min<int64_t>(s.color_u8.size(0) - 1, static_cast<int64_t>((px.v + 0.5) * sy));
    cloud.colors.push_back({rgb[iv][iu][0], rgb[iv][iu][1], rgb[iv][iu][2]});
  }
  const std::vector<int64_t> small = resize_nearest(s.semantic2d.contiguous().data_ptr<int64_t>(),
                                                    static_cast<int>(s.semantic2d.size(1)),
                                                    static_cast<int>(s.semantic2d.size(0)),
                                                    static_cast<int>(depth.size(1)), static_cast<int>(depth.size(0)));
  const torch::Tensor semantic_small =
      torch::from_blob(const_cast<int64_t*>(small.data()), {depth.size(0), depth.size(1)}, torch::kInt64);
  const BackprojectionCheck check = check_backprojection(grid, depth, semantic_small, s.distance, s.semantic3d);
  j["backprojected_pixels"] = check.pixels;
  j["backprojection_hit_rate"] = check.hit_rate();
  j["backprojection_labelled_pixels"] = check.labelled;
  if (check.labelled > 0)
    j["backprojection_label_agreement"] = check.label_agreement();
  else
    j["backprojection_label_agreement"] = nullptr;

  j["grid"] = {{"dims", {grid.grid_dims()[0], grid.grid_dims()[1], grid.grid_dims()[2]}},
               {"voxel_size", grid.voxel_size()},
               {"min_corner", {grid.min_corner()[0], grid.min_corner()[1], grid.min_corner()[2]}},
               {"frustum_dims", {grid.frustum_dims()[0], grid.frustum_dims()[1], grid.frustum_dims()[2]}},
               {"pad", {grid.pad()[0], grid.pad()[1], grid.pad()[2]}},
               {"index_offset", {go.index_offset[0], go.index_offset[1], go.index_offset[2]}}};

  // The input image and camera, for the viewer's picture-in-picture and frustum.
  io::Image8 input(static_cast<int>(s.color_u8.size(1)), static_cast<int>(s.color_u8.size(0)), 3);
  std::memcpy(input.data.data(), s.color_u8.contiguous().data_ptr<uint8_t>(), input.data.size());
  io::write_png(out_dir + "/input.png", input);
  const nlohmann::json camera = {{"fx", s.intrinsics.fx},       {"fy", s.intrinsics.fy},
                                 {"cx", s.intrinsics.cx},       {"cy", s.intrinsics.cy},
                                 {"width", s.intrinsics.width}, {"height", s.intrinsics.height}};
  write_file_atomic(out_dir + "/camera.json", camera.dump(2) + "\n");
  io::write_ply(out_dir + "/gt_semantic.ply", by_class);
  io::write_ply(out_dir + "/gt_instance.ply", by_instance);
  io::write_ply(out_dir + "/depth_points.ply", cloud);
  j["files"] = {out_dir + "/gt_semantic.ply", out_dir + "/gt_instance.ply", out_dir + "/depth_points.ply",
                out_dir + "/input.png", out_dir + "/camera.json"};
  return j;
}

}  // namespace p3d::data
