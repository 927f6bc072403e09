// SPDX-License-Identifier: MIT
// The whole method on one image: 2D stage -> lifting -> 3D stage -> panoptic fusion -> mesh, and
// the conversion of the 3D stage's sparse output to the evaluable panoptic volume.
#pragma once

#include <torch/types.h>

#include <map>
#include <string>
#include <vector>

#include "core/config.h"
#include "eval/panoptic_quality.h"
#include "geometry/camera.h"
#include "geometry/frustum_grid.h"
#include "io/mesh.h"
#include "lifting/lifting.h"
#include "model2d/model2d.h"
#include "model3d/model3d.h"

namespace p3d::reconstruct {

/// The data grid (the stored volumes' grid, config `grid`) for a camera whose intrinsics are
/// given at the lifting resolution, and the model grid (data grid / model3d.grid_factor).
geometry::FrustumGrid data_grid(const Config& config, const geometry::Intrinsics& depth_intrinsics);
geometry::FrustumGrid model_grid(const Config& config, const geometry::Intrinsics& depth_intrinsics);

/// Lifts one image's 2D prediction as the 3D stage of `options` expects it: the instance maps of
/// the detections' `channels` (lifting::instance_maps, when use_instances), θ (when use_features),
/// a band of ±truncation voxels, duplicates chosen by `seed`, voxels outside `frustum` dropped.
lifting::LiftedVolume lift_prediction(const model2d::Prediction2d& prediction, const std::vector<int64_t>& channels,
                                      const model3d::Model3dOptions& options, const geometry::FrustumGrid& grid,
                                      const torch::Tensor& frustum, uint64_t seed);

/// What turns the lifted 2D prediction into the 3D prediction.
enum class Method {
  kModel3d,         ///< the 3D stage (the method)
  kBackprojection,  ///< no 3D stage: backprojection_prediction
};

/// The fused prediction at the model grid, all [X, Y, Z].
struct PanopticPrediction {
  eval::PanopticVolume volume;  ///< distance float32 (truncation where no voxel), semantic, instance int32
  std::map<int32_t, int32_t> instance_classes;  ///< kept instance id -> class
  std::map<int32_t, int64_t> instance_voxels;   ///< kept instance id -> surface voxels
};

/// The finest level densified (distance clamped to [0, truncation], default truncation;
/// semantic / instance argmax, default 0) and fused (panoptic/fusion: stuff precedence, instances
/// whose channel is in `lifted_channels`, nearest-label fill, nothing outside `frustum`). On a
/// model grid coarser than the data's (grid_factor f > 1) only voxels of distance < 1 / f keep
/// their labels: the rule the ground truth is brought to that grid by (eval::downsample_volume).
/// Without instance propagation (use_instances = false) instances come from
/// panoptic/clustering of the thing labels. An output that never reached the finest level gives
/// an empty prediction (free space everywhere). `frustum`: [X, Y, Z] bool of the model grid.
/// With options.instance_class_from_detection, `detection_labels` ([D] int64, the detections
/// whose channels `lifted_channels` holds) give each lifted instance its class.
PanopticPrediction panoptic_from_output(const model3d::Output3d& output, const model3d::Model3dOptions& options,
                                        const torch::Tensor& frustum, const std::vector<int64_t>& lifted_channels,
                                        const torch::Tensor& detection_labels = {});

/// The paper's "w/o 3D" baseline: the 2D stage's depth back-projected into the model grid
/// (lifting's voxels at band 0, voxels outside `frustum` dropped) as a surface (distance 0; every
/// other voxel at the truncation), each voxel labelled by the lifted detection whose mask
/// (probability >= 0.5) covers its pixel (the detection's class, instance id = its channel) and
/// unlabelled elsewhere: the 2D stage predicts no stuff, so only things are evaluable.
PanopticPrediction backprojection_prediction(const model2d::Prediction2d& prediction, const std::vector<int64_t>& channels,
                                             const model3d::Model3dOptions& options, const geometry::FrustumGrid& grid,
                                             const torch::Tensor& frustum);

/// 2D instances given in place of the 2D stage's detections (the oracle experiment: ground-truth
/// masks lifted, an upper bound of what better detections can give): classes [K] int64 and masks
/// [K, H, W] (bool or probability) at the image's resolution, boxes [K, 4] in image pixels;
/// scores are 1, so the first max_instances get channels 1..K in order.
struct GivenInstances {
  torch::Tensor boxes, labels, masks;
  bool defined() const { return masks.defined(); }
};

/// One image's reconstruction.
struct Reconstruction {
  model2d::Prediction2d prediction2d;
  std::vector<int64_t> channels;  ///< instance channel of each 2D detection (-1: not lifted)
  int64_t lifted_voxels = 0;  ///< voxels of the lifted band (0 with Method::kBackprojection: none lifted)
  PanopticPrediction panoptic;
  io::Mesh mesh;                          ///< camera space, metres, labelled vertices
  std::map<std::string, double> seconds;  ///< per stage: 2d, lifting, 3d, fusion, mesh
};

/// Runs the models on images. The frustum masks of the last few cameras are kept.
class Reconstructor {
 public:
  Reconstructor(model2d::Model2d model2d, model3d::Model3d model3d, Config config);
  /// `image` [3, H, W] ImageNet-normalised (data::normalize_rgb), `intrinsics` at H x W.
  /// `with_mesh` = false skips marching cubes (evaluation needs only the volume). `depth`, when
  /// defined ([h, w] metres at the 2D stage's depth size, 0 = none), replaces the predicted depth
  /// for the lifting (the paper's ground-truth-depth experiment); `method` kBackprojection
  /// replaces the 3D stage by backprojection_prediction (the paper's "w/o 3D"); `instances`,
  /// when defined, replace the detections and their masks.
  Reconstruction run(const torch::Tensor& image, const geometry::Intrinsics& intrinsics, bool with_mesh = true,
                     uint64_t seed = 0, const torch::Tensor& depth = {}, Method method = Method::kModel3d,
                     const GivenInstances& instances = {});
  /// The model grid and its frustum mask ([X, Y, Z] bool, any voxel of each block of the data
  /// grid's mask) for a camera given at the lifting resolution.
  const torch::Tensor& frustum_mask(const geometry::Intrinsics& depth_intrinsics);
  const Config& config() const { return config_; }

 private:
  model2d::Model2d model2d_;
  model3d::Model3d model3d_;
  Config config_;
  std::vector<std::pair<geometry::Intrinsics, torch::Tensor>> masks_;
};

}  // namespace p3d::reconstruct
