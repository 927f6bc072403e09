// SPDX-License-Identifier: MIT
#include "data/dataset.h"

#include <torch/nn/functional/pooling.h>
#include <torch/nn/functional/upsampling.h>
#include <ATen/Parallel.h>

#include <atomic>
#include <cstring>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <numeric>

#include "core/error.h"
#include "core/labels.h"
#include "core/log.h"
#include "data/tensor_convert.h"
#include "io/exr.h"
#include "io/image.h"
#include "io/npy.h"
#include "io/npz.h"

namespace p3d::data {
namespace fs = std::filesystem;
namespace F = torch::nn::functional;

DatasetKind parse_dataset_kind(const std::string& name) {
  if (name == "front3d") return DatasetKind::kFront3d;
  if (name == "matterport") return DatasetKind::kMatterport;
  throw InputError(str_cat("unknown dataset kind '", name, "' (expected front3d or matterport)"));
}

const char* dataset_kind_name(DatasetKind kind) {
  return kind == DatasetKind::kFront3d ? "front3d" : "matterport";
}

DatasetKind dataset_kind_of(const Config& config) {
  if (!config.has("data.dataset")) return DatasetKind::kFront3d;
  const std::string name = config.get_string("data.dataset");
  P3D_CHECK_INPUT(name == "front3d" || name == "matterport", config.source(), ": data.dataset '", name,
                  "' is no dataset kind (expected front3d or matterport)");
  return parse_dataset_kind(name);
}

bool volumes_stored_flipped(DatasetKind kind) { return kind == DatasetKind::kFront3d; }

DatasetOptions DatasetOptions::from_config(const Config& config, DatasetKind kind) {
  DatasetOptions o;
  o.kind = kind;
  const auto image = config.get_int_list("data.image_size", 2);
  const auto depth = config.get_int_list("data.depth_size", 2);
  o.image_width = static_cast<int>(image[0]);
  o.image_height = static_cast<int>(image[1]);
  o.depth_width = static_cast<int>(depth[0]);
  o.depth_height = static_cast<int>(depth[1]);
  o.depth_png_scale = config.get_double("data.depth_png_scale");
  o.min_instance_pixels = static_cast<int>(config.get_int("data.min_instance_pixels"));
  o.max_instances = static_cast<int>(config.get_int("data.max_instances"));
  const auto dims = config.get_int_list("grid.dims", 3);
  const auto offset = config.get_int_list("grid.index_offset", 3);
  for (int a = 0; a < 3; ++a) {
    o.grid.grid_dims[a] = dims[a];
    o.grid.index_offset[a] = offset[a];
  }
  o.grid.voxel_size = config.get_double("grid.voxel_size");
  o.grid.depth_min = config.get_double("grid.depth_min");
  o.grid.depth_max = config.get_double("grid.depth_max");
  o.grid.intrinsics = geometry::Intrinsics::front3d().rescaled(o.depth_width, o.depth_height);
  o.stored_truncation = config.get_double("grid.stored_truncation");
  o.truncation = config.get_double("grid.truncation");
  const auto thr = config.get_double_list("grid.occupancy_thresholds", 3);
  o.occupancy_thresholds = {thr[0], thr[1], thr[2]};
  P3D_CHECK_INPUT(o.image_width > 1 && o.image_height > 1 && o.depth_width > 1 && o.depth_height > 1,
                  config.source(), ": image and depth sizes must be > 1");
  P3D_CHECK_INPUT(o.max_instances >= 1 && o.max_instances <= 255, config.source(),
                  ": data.max_instances must be in 1..255, got ", o.max_instances);
  return o;
}

std::vector<std::string> read_file_list(const std::string& path) {
  std::ifstream in(path);
  P3D_CHECK_INPUT(in.good(), path, ": cannot open file list");
  std::vector<std::string> names;
  std::string line;
  int line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    while (!line.empty() && (line.back() == '\r' || line.back() == ' ' || line.back() == '\t')) line.pop_back();
    const size_t start = line.find_first_not_of(" \t");
    if (start == std::string::npos || line[start] == '#') continue;
    line = line.substr(start);
    const size_t slash = line.find('/');
    P3D_CHECK_INPUT(slash != std::string::npos && slash > 0 && slash + 1 < line.size() &&
                        line.find('/', slash + 1) == std::string::npos,
                    path, ":", line_no, ": expected 'scene_id/image_id', got '", line, "'");
    names.push_back(line);
  }
  return names;
}

SamplePaths sample_paths(DatasetKind kind, const std::string& root, const std::string& scene,
                         const std::string& image) {
  const std::string dir = root + "/" + scene + "/";
  SamplePaths p;
  if (kind == DatasetKind::kFront3d) {
    p.color = dir + "rgb_" + image + ".png";
    p.depth = dir + "depth_" + image + ".exr";
    p.segmap = dir + "segmap_" + image + ".mapped.npz";
    p.geometry = dir + "geometry_" + image + ".npz";
    p.segmentation = dir + "segmentation_" + image + ".mapped.npz";
    p.weighting = dir + "weighting_" + image + ".npz";
    p.campose = dir + "campose_" + image + ".npz";
    return p;
  }
  // Matterport image ids are "<uuid>_<angle>_<rotation>": files are named
  // <uuid>_i<a>_<r>.jpg, <uuid>_segmap<a>_<r>.mapped.npz, ..., <uuid>_intrinsics_<a>.npy.
  const size_t last = image.rfind('_');
  const size_t mid = last == std::string::npos || last == 0 ? std::string::npos : image.rfind('_', last - 1);
  P3D_CHECK_INPUT(mid != std::string::npos && mid > 0, scene, "/", image,
                  ": Matterport image id must look like <uuid>_<angle>_<rotation>");
  const std::string uuid = image.substr(0, mid);
  const std::string angle = image.substr(mid + 1, last - mid - 1);
  const std::string rot = image.substr(last + 1);
  const std::string suffix = angle + "_" + rot;
  p.color = dir + uuid + "_i" + suffix + ".jpg";
  if (!fs::exists(p.color) && fs::exists(dir + uuid + "_i" + suffix + ".png")) p.color = dir + uuid + "_i" + suffix + ".png";
  // Depth: next to the sample, or in the sibling folder matterport_depth_gen/<scene>/.
  p.depth = dir + uuid + "_d" + suffix + ".png";
  if (!fs::exists(p.depth)) {
    const std::string sibling = (fs::path(root).parent_path() / "matterport_depth_gen" / scene).string() + "/" +
                                uuid + "_d" + suffix + ".png";
    if (fs::exists(sibling)) p.depth = sibling;
  }
  p.room_mask = dir + uuid + "_rm" + suffix + ".png";
  if (!fs::exists(p.room_mask))
    p.room_mask = (fs::path(root).parent_path() / "matterport_room_mask" / scene).string() + "/" + uuid + "_rm" +
                  suffix + ".png";
  p.segmap = dir + uuid + "_segmap" + suffix + ".mapped.npz";
  p.geometry = dir + uuid + "_geometry" + suffix + ".npz";
  p.segmentation = dir + uuid + "_segmentation" + suffix + ".mapped.npz";
  p.weighting = dir + uuid + "_weighting" + suffix + ".npz";
  p.campose = dir + uuid + "_campose" + suffix + ".npz";
  p.intrinsics = dir + uuid + "_intrinsics_" + angle + ".npy";
  return p;
}

std::vector<uint32_t> read_segmap(const std::string& path, int width, int height) {
  const io::NdArray a = io::read_npz_array(path, "data");
  const std::string what = path + ": key 'data'";
  P3D_CHECK_INPUT(a.dim() == 3 && a.shape[0] == height && a.shape[1] == width && a.shape[2] >= 2, what,
                  ": expected shape (", height, ", ", width, ", C) with C >= 2 channels (semantic, instance, ...), got ",
                  a.shape_string());
  const bool integer = a.dtype == io::DType::kUInt8 || a.dtype == io::DType::kInt16 || a.dtype == io::DType::kInt32 ||
                       a.dtype == io::DType::kUInt32 || a.dtype == io::DType::kInt64;
  P3D_CHECK_INPUT(integer, what, ": expected an integer dtype, got ", io::dtype_name(a.dtype));
  const int64_t channels = a.shape[2];
  const int64_t pixels = static_cast<int64_t>(width) * height;
  std::vector<uint32_t> out(static_cast<size_t>(pixels) * 2);
  int64_t bad = -1;
  int64_t bad_value = 0;
  auto copy = [&](const auto* src) {
    for (int64_t p = 0; p < pixels && bad < 0; ++p)
      for (int64_t c = 0; c < 2; ++c) {
        const int64_t v = static_cast<int64_t>(src[p * channels + c]);
        if (v < 0 || v > int64_t{UINT32_MAX}) {
          bad = p * 2 + c;
          bad_value = v;
          break;
        }
        out[static_cast<size_t>(p * 2 + c)] = static_cast<uint32_t>(v);
      }
  };
  switch (a.dtype) {
    case io::DType::kUInt8: copy(a.ptr<uint8_t>()); break;
    case io::DType::kInt16: copy(a.ptr<int16_t>()); break;
    case io::DType::kInt32: copy(a.ptr<int32_t>()); break;
    case io::DType::kUInt32: copy(a.ptr<uint32_t>()); break;
    default: copy(a.ptr<int64_t>()); break;
  }
  P3D_CHECK_INPUT(bad < 0, what, ": ", bad % 2 ? "instance id " : "semantic label ", bad_value,
                  " outside 0..2^32-1 at pixel (x=", (bad / 2) % width, ", y=", (bad / 2) / width, ")");
  return out;
}

std::vector<Instance2d> instances_from_segmap(const uint32_t* segmap, int width, int height, int min_pixels,
                                              int max_instances, std::mt19937* rng) {
  // Per stored instance id: pixel count per class, and bounding box.
  struct Acc {
    std::map<uint32_t, int64_t> class_pixels;
    int64_t pixels = 0;
    int x0 = 1 << 30, y0 = 1 << 30, x1 = -1, y1 = -1;
  };
  std::map<uint32_t, Acc> acc;
  for (int y = 0; y < height; ++y) {
    for (int x = 0; x < width; ++x) {
      const size_t i = (static_cast<size_t>(y) * width + x) * 2;
      const uint32_t id = segmap[i + 1];
      if (id == 0) continue;
      Acc& a = acc[id];
      a.class_pixels[segmap[i]]++;
      a.pixels++;
      a.x0 = std::min(a.x0, x);
      a.y0 = std::min(a.y0, y);
      a.x1 = std::max(a.x1, x);
      a.y1 = std::max(a.y1, y);
    }
  }
  std::vector<Instance2d> out;
  for (const auto& [id, a] : acc) {  // std::map: ascending stored id
    if (static_cast<int>(out.size()) >= max_instances) break;
    uint32_t label = 0;
    int64_t best = -1;
    for (const auto& [c, n] : a.class_pixels) {  // ascending class: ties keep the smaller id
      if (n > best) {
        best = n;
        label = c;
      }
    }
    if (!is_thing_class(static_cast<int32_t>(label)) || a.pixels < min_pixels) continue;
    Instance2d inst;
    inst.stored_id = static_cast<int32_t>(id);
    inst.semantic = static_cast<int32_t>(label);
    inst.pixels = a.pixels;
    inst.box = {static_cast<float>(a.x0), static_cast<float>(a.y0), static_cast<float>(a.x1),
                static_cast<float>(a.y1)};
    out.push_back(inst);
  }
  std::vector<int32_t> ids(static_cast<size_t>(max_instances));
  std::iota(ids.begin(), ids.end(), 1);
  if (rng) std::shuffle(ids.begin(), ids.end(), *rng);
  for (size_t k = 0; k < out.size(); ++k) out[k].id = ids[k];
  return out;
}

namespace {

template <class T>
std::vector<T> resize_nearest_impl(const T* src, int width, int height, int new_width, int new_height) {
  std::vector<T> out(static_cast<size_t>(new_width) * new_height);
  for (int y = 0; y < new_height; ++y) {
    const int sy = std::min(height - 1, static_cast<int>(std::floor((y + 0.5) * height / new_height)));
    for (int x = 0; x < new_width; ++x) {
      const int sx = std::min(width - 1, static_cast<int>(std::floor((x + 0.5) * width / new_width)));
      out[static_cast<size_t>(y) * new_width + x] = src[static_cast<size_t>(sy) * width + sx];
    }
  }
  return out;
}

}  // namespace

std::vector<float> resize_nearest(const float* src, int width, int height, int new_width, int new_height) {
  return resize_nearest_impl(src, width, height, new_width, new_height);
}

std::vector<int64_t> resize_nearest(const int64_t* src, int width, int height, int new_width, int new_height) {
  return resize_nearest_impl(src, width, height, new_width, new_height);
}

Dataset::Dataset(std::string root, const std::string& list_file, DatasetOptions options)
    : root_(std::move(root)), options_(std::move(options)) {
  P3D_CHECK_INPUT(fs::is_directory(root_), root_, ": data root is not a directory");
  std::string list = list_file;
  if (!fs::exists(list) && fs::exists(root_ + "/" + list_file)) list = root_ + "/" + list_file;
  names_ = read_file_list(list);
}

Dataset::Dataset(std::string root, std::vector<std::string> names, DatasetOptions options)
    : root_(std::move(root)), names_(std::move(names)), options_(std::move(options)) {
  P3D_CHECK_INPUT(fs::is_directory(root_), root_, ": data root is not a directory");
}

torch::Tensor Dataset::frustum_mask(const geometry::FrustumGrid& grid) const {
  if (frustum_mask_cache_.defined()) return frustum_mask_cache_;
  const auto& d = grid.grid_dims();
  const std::string path = root_ + "/frustum_mask.npz";
  if (fs::exists(path)) {
    io::NdArray mask = io::read_npz_array(path, "mask");
    io::check_shape(mask, {d[0], d[1], d[2]}, path + ": key 'mask'");
    // Stored in the grid convention already (the reference does not flip it).
    frustum_mask_cache_ = ndarray_to_tensor(std::move(mask)).to(torch::kBool);
  } else {
    std::vector<uint8_t> m = grid.compute_frustum_mask();
    frustum_mask_cache_ = torch::from_blob(m.data(), {d[0], d[1], d[2]}, torch::kUInt8).to(torch::kBool);
  }
  return frustum_mask_cache_;
}

namespace {

// A volume (key `key` of the npz at `path`, of shape `shape`) read into one of the dataset's
// pooled buffers, handed back to the pool when it goes out of scope (also when the sample proves
// bad and load throws).
class PooledVolume {
 public:
  /// `element_bytes`: of the dtype the volume is usually stored in (any is read), to pick a
  /// buffer of the right size.
  PooledVolume(io::BufferPool& pool, const std::string& path, const std::vector<int64_t>& shape,
               size_t element_bytes, const char* key = "data")
      : pool_(pool), array_(io::read_npz_array(path, key, pool.take(numel_of(shape) * element_bytes))) {
    io::check_shape(array_, shape, str_cat(path, ": key '", key, "'"));
  }
  ~PooledVolume() { pool_.give(std::move(array_.data)); }
  PooledVolume(const PooledVolume&) = delete;
  PooledVolume& operator=(const PooledVolume&) = delete;
  const io::NdArray& operator*() const { return array_; }

 private:
  static size_t numel_of(const std::vector<int64_t>& shape) {
    size_t n = 1;
    for (const int64_t d : shape) n *= static_cast<size_t>(std::max<int64_t>(d, 0));
    return n;
  }
  io::BufferPool& pool_;
  io::NdArray array_;
};

// Calls f(grid_row, stored_row, n) for every z row of a [D0, D1, D2] volume stored in the
// orientation of `kind` (volumes_stored_flipped): flipped, grid voxel (x, y, z) is stored at
// (D0-1-x, D1-1-y, z); else at (x, y, z). Either way a row's n = D2 voxels are contiguous in both,
// so each f is a plain loop the compiler vectorises. One parallel pass replaces flip + convert +
// clamp passes over 16.7M voxels (and their 64-256 MB temporaries).
template <class Fn>
void for_each_stored_row(DatasetKind kind, const std::array<int64_t, 3>& d, const Fn& f) {
  const bool flipped = volumes_stored_flipped(kind);
  at::parallel_for(0, d[0], 1, [&](int64_t x0, int64_t x1) {
    for (int64_t x = x0; x < x1; ++x)
      for (int64_t y = 0; y < d[1]; ++y) {
        const int64_t grid_row = (x * d[1] + y) * d[2];
        const int64_t stored_row = flipped ? ((d[0] - 1 - x) * d[1] + (d[1] - 1 - y)) * d[2] : grid_row;
        f(grid_row, stored_row, d[2]);
      }
  });
}

// Calls fn(const T* data) with the array's element type (float16 converted to float32 first).
template <class Fn>
void dispatch_dtype(const io::NdArray& a, const std::string& what, const Fn& fn) {
  switch (a.dtype) {
    case io::DType::kFloat32: fn(a.ptr<float>()); break;
    case io::DType::kFloat64: fn(a.ptr<double>()); break;
    case io::DType::kInt16: fn(a.ptr<int16_t>()); break;
    case io::DType::kInt32: fn(a.ptr<int32_t>()); break;
    case io::DType::kUInt32: fn(a.ptr<uint32_t>()); break;
    case io::DType::kInt64: fn(a.ptr<int64_t>()); break;
    case io::DType::kUInt8: fn(a.ptr<uint8_t>()); break;
    case io::DType::kBool: fn(reinterpret_cast<const uint8_t*>(a.data.data())); break;
    case io::DType::kFloat16: {
      const io::NdArray f = a.cast(io::DType::kFloat32);
      fn(f.ptr<float>());
      break;
    }
    default: throw InputError(str_cat(what, ": unsupported dtype ", io::dtype_name(a.dtype)));
  }
}

}  // namespace

torch::Tensor downscale_trilinear(const torch::Tensor& volume, int64_t factor) {
  if (factor == 1) return volume;
  const auto s = volume.sizes();
  // The reference resizes with align_corners = true at a fixed scale factor.
  return F::interpolate(volume.unsqueeze(0).unsqueeze(0),
                        F::InterpolateFuncOptions()
                            .size(std::vector<int64_t>{s[0] / factor, s[1] / factor, s[2] / factor})
                            .mode(torch::kTrilinear)
                            .align_corners(true))
      .squeeze(0)
      .squeeze(0);
}

// 3D max-pool of a uint8 label volume, as torch's max_pool3d(kernel, stride, pad) with padding
// that never wins. Max is separable, so three 1D passes (z, y, x) cost O(N k) instead of O(N k^3):
// ~20x faster than max_pool3d on float for the 256^3 label volumes.
torch::Tensor max_pool_labels(const torch::Tensor& labels, int64_t kernel, int64_t stride, int64_t pad) {
  TORCH_CHECK(labels.dim() == 3 && labels.scalar_type() == torch::kUInt8, "max_pool_labels: expected a 3D uint8 volume, got ",
              labels.sizes(), " ", labels.scalar_type());
  auto pool_axis = [&](const torch::Tensor& in, int axis) {
    const auto sizes = in.sizes().vec();
    const int64_t n_in = sizes[axis];
    const int64_t n_out = (n_in + 2 * pad - kernel) / stride + 1;
    std::vector<int64_t> out_sizes = sizes;
    out_sizes[axis] = n_out;
    torch::Tensor out = empty_volume(out_sizes, torch::kUInt8);
    const torch::Tensor src = in.contiguous();
    const uint8_t* ip = src.data_ptr<uint8_t>();
    uint8_t* op = out.data_ptr<uint8_t>();
    // Treat the volume as [outer, n, inner] along `axis`.
    int64_t outer = 1, inner = 1;
    for (int a = 0; a < axis; ++a) outer *= sizes[a];
    for (int a = axis + 1; a < 3; ++a) inner *= sizes[a];
    at::parallel_for(0, outer, 1, [&](int64_t o0, int64_t o1) {
      for (int64_t o = o0; o < o1; ++o)
        for (int64_t j = 0; j < n_out; ++j) {
          const int64_t lo = std::max<int64_t>(0, j * stride - pad);
          const int64_t hi = std::min<int64_t>(n_in, j * stride - pad + kernel);
          uint8_t* dst = op + (o * n_out + j) * inner;
          std::memset(dst, 0, static_cast<size_t>(inner));
          for (int64_t i = lo; i < hi; ++i) {
            const uint8_t* row = ip + (o * n_in + i) * inner;
            for (int64_t k = 0; k < inner; ++k) dst[k] = std::max(dst[k], row[k]);
          }
        }
    });
    return out;
  };
  return pool_axis(pool_axis(pool_axis(labels, 2), 1), 0);
}

Sample Dataset::load(size_t i, std::mt19937* rng) const {
  const std::string& name = names_.at(i);
  const size_t slash = name.find('/');
  P3D_CHECK_INPUT(slash != std::string::npos, name, ": sample name must be 'scene_id/image_id'");
  const std::string scene = name.substr(0, slash);
  const std::string image = name.substr(slash + 1);
  const SamplePaths paths = sample_paths(options_.kind, root_, scene, image);
  const uint32_t fields = options_.fields;
  const int w = options_.image_width, h = options_.image_height;

  Sample s;
  s.name = name;
  if (options_.kind == DatasetKind::kMatterport) {
    io::NdArray k = io::read_npy(paths.intrinsics).cast(io::DType::kFloat64);
    io::check_shape(k, {4, 4}, paths.intrinsics);
    geometry::Mat4 m;
    std::copy(k.ptr<double>(), k.ptr<double>() + 16, m.begin());
    // Matterport intrinsics are stored for 320x240.
    s.intrinsics = geometry::Intrinsics::from_matrix(m, 320, 240, paths.intrinsics);
  } else {
    s.intrinsics = geometry::Intrinsics::front3d();
  }
  if (s.intrinsics.width != w || s.intrinsics.height != h) s.intrinsics = s.intrinsics.rescaled(w, h);
  s.depth_intrinsics = s.intrinsics.rescaled(options_.depth_width, options_.depth_height);

  if (fields & kColor) {
    io::Image8 rgb = io::read_image_rgb8(paths.color);
    P3D_CHECK_INPUT(rgb.width == w && rgb.height == h, paths.color, ": expected a ", w, "x", h, " image, got ",
                    rgb.width, "x", rgb.height);
    s.color_u8 = torch::from_blob(rgb.data.data(), {h, w, 3}, torch::kUInt8).clone();
    s.color = normalize_rgb(s.color_u8);
  }

  if (fields & kDepth) {
    std::vector<float> depth;
    int dw = 0, dh = 0;
    if (options_.kind == DatasetKind::kFront3d) {
      io::ImageF d = io::read_exr_depth(paths.depth);
      dw = d.width;
      dh = d.height;
      depth = std::move(d.data);
    } else {
      io::Image16 d = io::read_png_u16(paths.depth);
      dw = d.width;
      dh = d.height;
      depth.resize(d.data.size());
      for (size_t p = 0; p < depth.size(); ++p) depth[p] = static_cast<float>(d.data[p] / options_.depth_png_scale);
    }
    P3D_CHECK_INPUT(dw == w && dh == h, paths.depth, ": expected a ", w, "x", h, " depth map, got ", dw, "x", dh);
    for (size_t p = 0; p < depth.size(); ++p) {
      const float v = depth[p];
      P3D_CHECK_INPUT(!std::isnan(v), paths.depth, ": NaN depth at pixel (x=", p % w, ", y=", p / w, ")");
      P3D_CHECK_INPUT(v >= 0, paths.depth, ": negative depth ", v, " at pixel (x=", p % w, ", y=", p / w, ")");
      if (std::isinf(v)) depth[p] = 0;  // no surface hit: invalid, like 0
    }
    if (options_.kind == DatasetKind::kMatterport && fs::exists(paths.room_mask)) {
      // Depth of other regions than the camera's is absent from the 3D targets (paper, "Data").
      io::Image16 room = io::read_png_u16(paths.room_mask);
      P3D_CHECK_INPUT(room.width == w && room.height == h, paths.room_mask, ": expected ", w, "x", h, ", got ",
                      room.width, "x", room.height);
      for (size_t p = 0; p < depth.size(); ++p)
        if (room.data[p] == 0) depth[p] = 0;
    }
    s.depth_full = torch::from_blob(depth.data(), {h, w}, torch::kFloat32).clone();
    std::vector<float> small = resize_nearest(depth.data(), w, h, options_.depth_width, options_.depth_height);
    s.depth = torch::from_blob(small.data(), {options_.depth_height, options_.depth_width}, torch::kFloat32).clone();
  }

  const bool need_segmap = (fields & kInstances2d) || (fields & kSegmentation3d);
  if (need_segmap) {
    std::vector<uint32_t> seg = read_segmap(paths.segmap, w, h);
    s.instances2d = instances_from_segmap(seg.data(), w, h, options_.min_instance_pixels, options_.max_instances,
                                          options_.shuffle_instance_ids ? rng : nullptr);
    s.semantic2d = torch::empty({h, w}, torch::kInt64);
    int64_t* sem2d = s.semantic2d.data_ptr<int64_t>();
    for (size_t p = 0; p < static_cast<size_t>(w) * h; ++p) sem2d[p] = seg[p * 2];
    const auto ids = torch::from_blob(seg.data(), {h, w, 2}, torch::kInt32).select(2, 1).to(torch::kInt64);
    s.instance_masks2d = torch::zeros({static_cast<int64_t>(s.instances2d.size()), h, w}, torch::kBool);
    for (size_t k = 0; k < s.instances2d.size(); ++k)
      s.instance_masks2d[static_cast<int64_t>(k)] = ids.eq(static_cast<int64_t>(s.instances2d[k].stored_id));
  }

  const auto& gd = options_.grid.grid_dims;
  const std::vector<int64_t> vol{gd[0], gd[1], gd[2]};
  geometry::FrustumGridOptions grid_options = options_.grid;
  grid_options.intrinsics = s.depth_intrinsics;
  const geometry::FrustumGrid grid(grid_options);

  const std::array<int64_t, 3> dims{gd[0], gd[1], gd[2]};
  if (fields & kGeometry) {
    // Stored in the orientation of the dataset kind (volumes_stored_flipped).
    const PooledVolume stored(*volume_buffers_, paths.geometry, vol, sizeof(float));
    const float t = static_cast<float>(options_.stored_truncation);
    const float trunc = static_cast<float>(options_.truncation);
    const float occ = static_cast<float>(options_.occupancy_thresholds[0]);
    s.distance = empty_volume(vol, torch::kFloat32);
    s.geometry = empty_volume(vol, torch::kFloat32);
    s.occupancy_256 = empty_volume(vol, torch::kBool);
    float* dist = s.distance.data_ptr<float>();
    float* geo = s.geometry.data_ptr<float>();
    bool* occ256 = s.occupancy_256.data_ptr<bool>();
    std::atomic<int64_t> nan_at{-1};
    dispatch_dtype(*stored, paths.geometry, [&](const auto* src) {
      for_each_stored_row(options_.kind, dims, [&](int64_t g, int64_t st, int64_t n) {
        const auto* __restrict in = src + st;
        float* __restrict d = dist + g;
        float* __restrict m = geo + g;
        bool* __restrict o = occ256 + g;
        bool nan = false;
        for (int64_t i = 0; i < n; ++i) {
          const float v = static_cast<float>(in[i]);
          nan |= v != v;
          const float c = std::min(t, std::max(-t, v));  // NaN -> -t (reported below)
          const float a = std::abs(c);
          d[i] = c;
          m[i] = std::min(a, trunc);
          o[i] = a < occ;
        }
        if (nan) nan_at = g;
      });
    });
    P3D_CHECK_INPUT(nan_at < 0, paths.geometry, ": key 'data' contains NaN");
    if (fields & kHierarchy) {
      const torch::Tensor tdf = s.distance.abs();
      s.occupancy_128 = downscale_trilinear(tdf, 2).lt(options_.occupancy_thresholds[1]);
      s.occupancy_64 = downscale_trilinear(tdf, 4).lt(options_.occupancy_thresholds[2]);
    }
    if (options_.kind == DatasetKind::kMatterport) {
      // Matterport volumes carry their own validity mask (true = outside the frustum / unknown).
      const PooledVolume m(*volume_buffers_, paths.geometry, vol, sizeof(bool), "mask");
      s.frustum_mask = empty_volume(vol, torch::kBool);
      bool* fm = s.frustum_mask.data_ptr<bool>();
      dispatch_dtype(*m, paths.geometry, [&](const auto* src) {
        for_each_stored_row(options_.kind, dims, [&](int64_t g, int64_t st, int64_t n) {
          for (int64_t i = 0; i < n; ++i) fm[g + i] = src[st + i] == 0;
        });
      });
    }
  }
  if (!s.frustum_mask.defined() && (fields & (kGeometry | kSegmentation3d | kWeighting)))
    s.frustum_mask = frustum_mask(grid);

  if (fields & kSegmentation3d) {
    const PooledVolume seg(*volume_buffers_, paths.segmentation, {2, gd[0], gd[1], gd[2]}, sizeof(int32_t));
    // Stored instance id -> target id (0 for instances that are not 2D targets).
    std::vector<std::pair<int64_t, uint8_t>> id_map;
    for (const Instance2d& inst : s.instances2d)
      id_map.emplace_back(static_cast<int64_t>(static_cast<uint32_t>(inst.stored_id)), static_cast<uint8_t>(inst.id));
    const bool keep_all = options_.keep_all_instances3d;
    TORCH_CHECK(!(keep_all && (fields & kHierarchy)),
                "Dataset: keep_all_instances3d cannot be combined with kHierarchy");
    s.semantic3d = empty_volume(vol, torch::kUInt8);
    s.instance3d = empty_volume(vol, keep_all ? torch::kInt32 : torch::kUInt8);
    uint8_t* sem = s.semantic3d.data_ptr<uint8_t>();
    uint8_t* ins = keep_all ? nullptr : s.instance3d.data_ptr<uint8_t>();
    int32_t* ins_all = keep_all ? s.instance3d.data_ptr<int32_t>() : nullptr;
    const int64_t n = gd[0] * gd[1] * gd[2];
    std::atomic<int64_t> bad_label{-1};
    std::atomic<int64_t> bad_id{-1};
    dispatch_dtype(*seg, paths.segmentation, [&](const auto* src) {
      for_each_stored_row(options_.kind, dims, [&](int64_t g, int64_t st, int64_t count) {
        const auto* __restrict labels = src + st;
        const auto* __restrict ids = src + n + st;
        uint8_t* __restrict sem_row = sem + g;
        bool bad = false;
        for (int64_t i = 0; i < count; ++i) {
          const int64_t label = static_cast<int64_t>(labels[i]);
          bad |= label < 0 || label > 255;
          sem_row[i] = static_cast<uint8_t>(label);
        }
        if (bad)
          for (int64_t i = 0; i < count; ++i)
            if (static_cast<int64_t>(labels[i]) < 0 || static_cast<int64_t>(labels[i]) > 255) bad_label = g + i;
        if (keep_all) {
          int32_t* __restrict out = ins_all + g;
          bool bad_row = false;
          for (int64_t i = 0; i < count; ++i) {
            const int64_t id = static_cast<int64_t>(ids[i]);
            bad_row |= id < 0 || id > INT32_MAX;
            out[i] = static_cast<int32_t>(id);
          }
          if (bad_row)
            for (int64_t i = 0; i < count; ++i)
              if (static_cast<int64_t>(ids[i]) < 0 || static_cast<int64_t>(ids[i]) > INT32_MAX) bad_id = g + i;
          return;
        }
        uint8_t* __restrict out = ins + g;
        for (int64_t i = 0; i < count; ++i) {
          const int64_t id = static_cast<int64_t>(ids[i]);
          uint8_t target = 0;
          if (id != 0)
            for (const auto& [stored_id, mapped] : id_map)
              if (stored_id == id) target = mapped;
          out[i] = target;
        }
      });
    });
    P3D_CHECK_INPUT(bad_label < 0, paths.segmentation, ": semantic label outside 0..255 at voxel ", bad_label.load());
    P3D_CHECK_INPUT(bad_id < 0, paths.segmentation, ": instance id outside 0..2^31-1 at voxel ", bad_id.load());
    if (fields & kHierarchy) {
      s.semantic3d_128 = max_pool_labels(s.semantic3d, 4, 2, 1);
      s.semantic3d_64 = max_pool_labels(s.semantic3d, 8, 4, 2);
      s.instance3d_128 = max_pool_labels(s.instance3d, 4, 2, 1);
      s.instance3d_64 = max_pool_labels(s.instance3d, 8, 4, 2);
    }
  }

  if (fields & kWeighting) {
    const PooledVolume w(*volume_buffers_, paths.weighting, vol, sizeof(int16_t));
    s.weighting3d = empty_volume(vol, torch::kFloat32);
    float* dst = s.weighting3d.data_ptr<float>();
    dispatch_dtype(*w, paths.weighting, [&](const auto* src) {
      for_each_stored_row(options_.kind, dims, [&](int64_t g, int64_t st, int64_t n) {
        for (int64_t i = 0; i < n; ++i) dst[g + i] = static_cast<float>(src[st + i]);
      });
    });
    if (fields & kHierarchy) {
      s.weighting3d_128 = downscale_trilinear(s.weighting3d, 2);
      s.weighting3d_64 = downscale_trilinear(s.weighting3d, 4);
    }
  }

  if ((fields & kCameraPose) && fs::exists(paths.campose)) {
    io::NdArray pose = io::read_npz_array(paths.campose, "camera2world").cast(io::DType::kFloat64);
    io::check_shape(pose, {4, 4}, paths.campose + ": key 'camera2world'");
    s.camera_to_world = ndarray_to_tensor(std::move(pose));
  }
  return s;
}

std::optional<Sample> Dataset::try_load(size_t i, std::mt19937* rng) const {
  try {
    return load(i, rng);
  } catch (const InputError& e) {
    log_warning(str_cat("skipping sample ", names_.at(i), ": ", e.what()));
    return std::nullopt;
  }
}

}  // namespace p3d::data
