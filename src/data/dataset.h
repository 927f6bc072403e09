// SPDX-License-Identifier: MIT
#pragma once

#include <torch/types.h>

#include <array>
#include <memory>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "core/config.h"
#include "geometry/camera.h"
#include "geometry/frustum_grid.h"
#include "io/npy.h"

namespace p3d::data {

/// Which variant of the authors' preprocessed format a root holds (DESIGN.md, "the preprocessed
/// 3D-Front / Matterport format").
enum class DatasetKind { kFront3d, kMatterport };
DatasetKind parse_dataset_kind(const std::string& name);  // "front3d" | "matterport"
const char* dataset_kind_name(DatasetKind kind);
/// The kind a config's data is of: `data.dataset` ("front3d" or "matterport"), front3d when absent.
/// Throws InputError naming the config for another value.
DatasetKind dataset_kind_of(const Config& config);

/// Whether a dataset kind stores its per-image 3D volumes flipped along their first two spatial
/// axes relative to the frustum grid: grid voxel (x, y, z) stored at (D0-1-x, D1-1-y, z) for
/// geometry (`data`, and Matterport's `mask`) and weighting, and at (c, D0-1-x, D1-1-y, z) for
/// the (2, D0, D1, D2) segmentation. The one place this rule lives: the reader applies it and
/// the sample writers (synth/box_scene.h) follow it.
/// - 3D-Front: flipped (the authors' loader flips them back; with the flips 99 % of the
///   back-projected ground-truth depth pixels land on surface voxels).
/// - Matterport: not flipped. Measured on a real sample (docs/reference_notes.md): unflipped, 40 %
///   of its depth pixels land within one voxel of the surface and 2D and 3D labels agree for 91 %;
///   with the 3D-Front flips 0.8 % and 18 %.
/// The shared `<root>/frustum_mask.npz` of 3D-Front is stored in the grid convention (never flipped).
bool volumes_stored_flipped(DatasetKind kind);

/// Parts of a sample to load (bit mask), so that e.g. the 2D stage does not inflate 300 MB of
/// volumes per image.
enum Fields : uint32_t {
  kColor = 1u << 0,
  kDepth = 1u << 1,
  kInstances2d = 1u << 2,
  kGeometry = 1u << 3,
  kSegmentation3d = 1u << 4,
  kWeighting = 1u << 5,
  kHierarchy = 1u << 6,  // 128^3 / 64^3 versions of occupancy, labels and weights
  kCameraPose = 1u << 7,
  kAll2d = kColor | kDepth | kInstances2d,
  kAll = 0xffu,
};

struct DatasetOptions {
  DatasetKind kind = DatasetKind::kFront3d;
  int image_width = 320, image_height = 240;
  int depth_width = 160, depth_height = 120;
  double depth_png_scale = 4000.0;  // Matterport 16-bit depth PNG: units per metre
  int min_instance_pixels = 200;
  int max_instances = 15;
  geometry::FrustumGridOptions grid;  // intrinsics filled per sample
  double stored_truncation = 12.0;
  double truncation = 3.0;
  std::array<double, 3> occupancy_thresholds{3.0, 6.0, 8.0};  // levels full, /2, /4
  uint32_t fields = kAll;
  /// Assign 2D/3D instance ids as a random permutation of 1..max_instances (training, as the
  /// reference does) instead of 1..K in ascending order of the stored ids.
  bool shuffle_instance_ids = false;
  /// Keep every stored 3D instance id in Sample::instance3d (then int32) instead of only the 2D
  /// targets remapped to 1..K (uint8). Evaluation needs every ground-truth instance. Not
  /// combinable with kHierarchy (the instance pyramids are uint8 target ids).
  bool keep_all_instances3d = false;

  /// Reads data.* and grid.* of a config file, for data of `kind`.
  static DatasetOptions from_config(const Config& config, DatasetKind kind);
  /// The same for the kind the config names (dataset_kind_of).
  static DatasetOptions from_config(const Config& config) { return from_config(config, dataset_kind_of(config)); }
};

/// One 2D instance target (things only, >= min_instance_pixels, at most max_instances).
struct Instance2d {
  int32_t stored_id = 0;   // instance id in the segmap file
  int32_t id = 0;          // id used in the targets, equal in 2D and 3D (1..max_instances)
  int32_t semantic = 0;    // majority class of its pixels (a thing class 1..9)
  int64_t pixels = 0;
  std::array<float, 4> box{};  // x_min, y_min, x_max, y_max in pixels, inclusive
};

/// A loaded sample; tensors are CPU, undefined when their field was not requested.
/// Volumes are in the frustum-grid convention (volumes_stored_flipped undone), shape [Dx, Dy, Dz].
struct Sample {
  std::string name;                     // "scene/image"
  geometry::Intrinsics intrinsics;      // at image size
  geometry::Intrinsics depth_intrinsics;  // at depth size
  torch::Tensor color_u8;               // [H, W, 3] uint8 as stored
  torch::Tensor color;                  // [3, H, W] float32, ImageNet mean/std normalised
  torch::Tensor depth_full;             // [H, W] float32 metres, 0 = invalid
  torch::Tensor depth;                  // [h, w] float32 metres at depth size (nearest), 0 = invalid
  std::vector<Instance2d> instances2d;
  torch::Tensor instance_masks2d;       // [K, H, W] bool, in instances2d order
  torch::Tensor semantic2d;             // [H, W] int64 semantic class per pixel (segmap channel 0)
  torch::Tensor distance;               // [D^3] float32 as stored, clipped to +-stored_truncation
  torch::Tensor geometry;               // [D^3] float32 |distance| clipped to truncation
  torch::Tensor occupancy_256, occupancy_128, occupancy_64;  // bool
  /// [D^3] uint8; instance3d: uint8 ids remapped as 2D, or, with keep_all_instances3d, int32 stored ids.
  torch::Tensor semantic3d, instance3d;
  torch::Tensor semantic3d_128, semantic3d_64, instance3d_128, instance3d_64;
  torch::Tensor weighting3d, weighting3d_128, weighting3d_64;  // float32
  torch::Tensor frustum_mask;           // [D^3] bool
  torch::Tensor camera_to_world;        // [4, 4] float64 (campose), when present
};

/// Reader for a `<root>` laid out as the authors' preprocessed data: `<root>/<scene_id>/` folders
/// with per-image files, file lists of `scene_id/image_id` lines, `<root>/frustum_mask.npz`.
class Dataset {
 public:
  /// `list_file`: a file list path (absolute, or relative to the current directory or to root).
  Dataset(std::string root, const std::string& list_file, DatasetOptions options);
  /// A dataset over explicit "scene/image" names.
  Dataset(std::string root, std::vector<std::string> names, DatasetOptions options);

  size_t size() const { return names_.size(); }
  const std::string& name(size_t i) const { return names_.at(i); }
  const DatasetOptions& options() const { return options_; }
  const std::string& root() const { return root_; }

  /// Loads sample i; throws InputError naming the file at fault when one is missing or malformed.
  /// `rng` drives the instance id shuffle (if enabled); deterministic for a given seed.
  Sample load(size_t i, std::mt19937* rng = nullptr) const;
  /// Loads sample i, or logs a warning with the path at fault and returns nothing — for long
  /// training/evaluation loops that must not die on one bad sample.
  std::optional<Sample> try_load(size_t i, std::mt19937* rng = nullptr) const;

  /// The per-dataset frustum mask (root/frustum_mask.npz, or computed from the grid when absent).
  torch::Tensor frustum_mask(const geometry::FrustumGrid& grid) const;

 private:
  std::string root_;
  std::vector<std::string> names_;
  DatasetOptions options_;
  mutable torch::Tensor frustum_mask_cache_;
  // The inflated volumes' buffers, reused from sample to sample (shared by copies; thread-safe):
  // up to 2 loads at once (the training loop prefetches) of 3 volumes.
  std::shared_ptr<io::BufferPool> volume_buffers_ = std::make_shared<io::BufferPool>(6);
};

/// File paths of one sample for a dataset kind.
struct SamplePaths {
  std::string color, depth, segmap, geometry, segmentation, weighting, campose, intrinsics, room_mask;
};
SamplePaths sample_paths(DatasetKind kind, const std::string& root, const std::string& scene,
                         const std::string& image);

/// Reads a segmap file (key `data`, shape (height, width, C) with C >= 2: semantic, instance and,
/// on Matterport, a third map that is ignored; any integer dtype) into a row-major
/// height x width x 2 uint32 map of its first two channels. Throws InputError naming the file and
/// key for another shape, a non-integer dtype, or a value outside 0..2^32-1 (with its pixel).
std::vector<uint32_t> read_segmap(const std::string& path, int width, int height);

/// 2D instance targets from a segmap (row-major H x W x 2: semantic, instance). Instances are
/// visited in ascending stored id; id 0 (no instance) is skipped; an instance is kept when its
/// majority class (ties: the smaller class id) is a thing and it has >= min_pixels pixels; at most
/// max_instances are kept (the lowest ids). Kept instances get ids 1..K in that order, or, with
/// `rng`, the first K entries of a random permutation of 1..max_instances.
std::vector<Instance2d> instances_from_segmap(const uint32_t* segmap, int width, int height, int min_pixels,
                                              int max_instances, std::mt19937* rng = nullptr);

/// Nearest-neighbour resize of a row-major float map as PIL's NEAREST does (the reference
/// pipeline's choice): output pixel (x, y) takes input (floor((x + 0.5) * W / w), ...).
std::vector<float> resize_nearest(const float* src, int width, int height, int new_width, int new_height);
/// The same pixel choice for a label map (e.g. Sample::semantic2d at the depth size).
std::vector<int64_t> resize_nearest(const int64_t* src, int width, int height, int new_width, int new_height);

/// 3D max-pool of a [D0, D1, D2] uint8 label volume, equal to max_pool3d(kernel, stride, pad)
/// (padding never wins); how the 128^3 / 64^3 label targets are made ((4, 2, 1) and (8, 4, 2)).
torch::Tensor max_pool_labels(const torch::Tensor& labels, int64_t kernel, int64_t stride, int64_t pad);

/// The reference's trilinear downscale of a [D0, D1, D2] float volume by an integer factor
/// (align_corners = true, output size = input / factor): the 128^3 / 64^3 occupancy and weights.
torch::Tensor downscale_trilinear(const torch::Tensor& volume, int64_t factor);

/// Reads the list file: one "scene/image" per line; blank lines and '#' comments skipped.
std::vector<std::string> read_file_list(const std::string& path);

}  // namespace p3d::data
