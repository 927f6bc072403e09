// SPDX-License-Identifier: MIT
// The whole method on a photo, for programs that embed it: the photo brought to the model's
// camera (cropped to its view, resized, intrinsics matched), reconstructed, and its objects listed.
// `panoptic3d reconstruct` is this plus the files it writes.
#pragma once

#include <torch/types.h>

#include <array>
#include <optional>
#include <string>
#include <vector>

#include "core/config.h"
#include "geometry/camera.h"
#include "geometry/frustum_grid.h"
#include "io/image.h"
#include "reconstruct/model_file.h"
#include "reconstruct/reconstruct.h"

namespace p3d::reconstruct {

/// A photo [H, W, 3] uint8 resized to width x height (bilinear with antialiasing).
torch::Tensor resize_photo(const torch::Tensor& rgb, int64_t width, int64_t height);

/// The part of a photo the model sees: a rectangle of the photo's pixels.
struct PhotoCrop {
  int x0 = 0, y0 = 0, width = 0, height = 0;
  bool cropped = false;  ///< false: the whole photo
};

/// The largest rectangle of a photo (camera `k`, at the photo's size) around its principal point
/// that has the model input's aspect (width x height) and, scaled to it, a field of view no wider
/// than `model_camera` (the camera the model was trained with, at width x height): a wider view
/// would leave the model grid's frustum. The whole photo when it already fits.
PhotoCrop crop_to_model_view(const geometry::Intrinsics& k, int width, int height,
                             const geometry::Intrinsics& model_camera);

/// Fewest pixels per side of the part of a photo the model sees: a smaller part, upsampled to the
/// model's input, holds nothing to reconstruct (and a 0-pixel side nothing at all).
constexpr int kMinPhotoSide = 8;

/// Throws InputError naming `name` when the part of the photo used (width x height pixels) is
/// smaller than kMinPhotoSide on a side; `what` names the part ("photo", "part in the model's view").
void check_photo_part(const std::string& name, int width, int height, const char* what);

/// A photo as the model takes it.
struct PreparedPhoto {
  torch::Tensor rgb;                ///< [height, width, 3] uint8 at the model's input size
  geometry::Intrinsics intrinsics;  ///< of `rgb`
  PhotoCrop crop;                   ///< the part of the photo used, in its pixels
  bool resized = false;             ///< the used part had another size than the model's input
};

/// Brings a photo to the model's input (config `data.image_width` x `data.image_height`): with
/// `intrinsics` (fx, fy, cx, cy at the photo's size; width/height are taken from the photo) or,
/// without, the model's camera (its vertical field of view, square pixels, centred principal
/// point); cropped to crop_to_model_view, resized, the intrinsics moved and scaled along. Throws
/// InputError naming `name` when the photo or its used part is too small. Logs a crop.
PreparedPhoto prepare_photo(const io::Image8& photo, const std::optional<geometry::Intrinsics>& intrinsics,
                            const Config& config, const std::string& name);

/// One reconstructed object: a kept instance of the fused prediction.
struct Object3d {
  int32_t id = 0;              ///< its instance id in the volume and the meshes
  int32_t semantic_class = 0;  ///< 1..9 (core/labels.h)
  std::string name;            ///< the class's name
  int64_t voxels = 0;          ///< surface voxels
  int64_t detection = -1;      ///< the 2D detection lifted to it (index into prediction2d), -1: none
  double score = 0;            ///< that detection's score
  int64_t detected_class = -1; ///< that detection's class
  bool has_box = false;
  std::array<double, 3> box_min{}, box_max{};  ///< camera space, metres, around its voxels
};

/// The kept instances of `r` in id order, boxed on `model_grid` (the grid of r's volume).
std::vector<Object3d> objects_of(const Reconstruction& r, const geometry::FrustumGrid& model_grid);

/// A loaded panoptic model run on photos.
///
///     auto engine = p3d::reconstruct::PhotoReconstructor::from_file("models/panoptic_cpu.pt");
///     auto result = engine.run(p3d::io::read_photo_rgb8("room.jpg"));  // the model's camera
///     p3d::geometry::write_panoptic_meshes("room_mesh", result.reconstruction.mesh);
///
/// examples/embed/reconstruct_photo.cpp takes the photo's own camera, as `panoptic3d reconstruct`
/// does: io::read_photo_rgb8(path, &exif), then geometry::Intrinsics::from_35mm_equivalent.
class PhotoReconstructor {
 public:
  /// `precision` "float32" / "bfloat16" overrides model3d.inference_precision; empty: the model's.
  /// `source` names the model in errors.
  explicit PhotoReconstructor(PanopticModel model, const std::string& precision = "",
                              const std::string& source = "model");
  /// load_panoptic_model(model_path) (InputError naming the file when it is none).
  static PhotoReconstructor from_file(const std::string& model_path, const std::string& precision = "");

  struct Result {
    PreparedPhoto photo;
    Reconstruction reconstruction;  ///< volume at `grid`, mesh in camera space (metres)
    geometry::FrustumGrid grid;     ///< the model grid of the photo's camera
    std::vector<Object3d> objects;
  };
  /// `name` names the photo in errors and log lines.
  Result run(const io::Image8& photo, const std::optional<geometry::Intrinsics>& intrinsics = std::nullopt,
             const std::string& name = "photo");

  const Config& config() const { return reconstructor_.config(); }
  Reconstructor& reconstructor() { return reconstructor_; }
  /// What the 3D stage's convolutions run in on this CPU: "float32" or "bfloat16".
  const std::string& precision() const { return precision_; }

 private:
  std::string precision_;  // first: applying it to the model precedes building reconstructor_
  Reconstructor reconstructor_;
};

}  // namespace p3d::reconstruct
