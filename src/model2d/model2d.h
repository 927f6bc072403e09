// SPDX-License-Identifier: MIT
#pragma once

#include <torch/serialize/archive.h>
#include <torch/types.h>

#include <array>
#include <map>
#include <string>
#include <vector>

#include "core/config.h"
#include "model2d/backbone2d.h"
#include "model2d/mask_rcnn.h"

namespace p3d::model2d {

/// Weights of the 2D losses (config `model2d.loss_weights`).
struct Loss2dWeights {
  double depth = 1, depth_gradient = 1, depth_normal = 1;
  double rpn_objectness = 1, rpn_box = 1, roi_class = 1, roi_box = 1, mask = 1;
};

struct Model2dOptions {
  int64_t input_width = 320, input_height = 240;  // the model's input; images are resized to it
  int64_t depth_width = 160, depth_height = 120;  // depth and θ resolution
  int64_t theta_channels = 80;                    // must equal the decoder's concat(D, MFF) width
  double depth_alpha = 0.5;                       // α of ln(|d - g| + α)
  /// The depth term on the relative error |d - g| / g instead of |d - g| (config
  /// `model2d.depth_relative_error`, optional, default false): the absolute form weighs a 0.5 m
  /// error at 0.8 m like one at 5 m, and the shipped model predicts near pixels (< 1 m) ~57 % too
  /// far (evaluate-2d's depth_by_distance).
  bool depth_relative_error = false;
  ResNet18Options resnet;
  int64_t decoder_bottleneck = 256;
  std::vector<int64_t> decoder_up_channels{128, 64, 32, 16};
  int64_t mff_channels = 16;
  int64_t up_kernel = 5;
  int64_t refine_kernel = 5;
  int64_t refine_channels = 80;
  bool mff_at_block_resolution = false;
  MaskRcnnOptions detection;
  /// Encoder layers (1: stride 4, 2: stride 8) whose features the mask head adds to C4's
  /// (MaskRcnnOptions::mask_fine; config `model2d.detection.mask_fine_layers`, optional, none by
  /// default and in model files written before it).
  std::vector<int64_t> mask_fine_layers;
  Loss2dWeights weights;

  /// Reads the `model2d` section of a config (every key required, so a config states its model).
  static Model2dOptions from_config(const Config& config);
};

/// Depth losses on [B, h, w] predicted / GT depth (metres), over pixels with GT > 0. Each is
/// shifted by -ln α so that it is 0 at the perfect prediction (same gradient as the paper's).
/// log-ℓ1: mean ln(|d - g| + α) - ln α.
torch::Tensor depth_log_l1_loss(const torch::Tensor& pred, const torch::Tensor& gt, double alpha);
/// The same on the relative error: mean ln(|d - g| / g + α) - ln α.
torch::Tensor depth_log_l1_relative_loss(const torch::Tensor& pred, const torch::Tensor& gt, double alpha);
/// Sobel gradients of [B, h, w] maps (unnormalised 3x3 kernels, replicate padding): (∂x, ∂y).
std::pair<torch::Tensor, torch::Tensor> sobel(const torch::Tensor& depth);
/// The log-ℓ1 of the Sobel x and y gradients (summed), on pixels whose 3x3 neighbourhood is valid.
torch::Tensor depth_gradient_loss(const torch::Tensor& pred, const torch::Tensor& gt, double alpha);
/// mean (1 - cos) between normals (-∂x, -∂y, 1) of pred and GT, same pixels as the gradient loss.
torch::Tensor depth_normal_loss(const torch::Tensor& pred, const torch::Tensor& gt);

/// A training batch at the data reader's resolution (images are resized to the model input).
struct Batch2d {
  torch::Tensor images;  // [B, 3, H, W] float32 normalised
  torch::Tensor depth;   // [B, h, w] float32 metres, 0 = invalid (nearest-resampled to the model's depth size)
  /// Per image: boxes in image pixels (continuous x1, y1, x2, y2), labels, masks [K, H, W].
  std::vector<InstanceTargets> instances;
};

/// theta and c4 are in channels-last memory (the layout the whole network runs in); call
/// .contiguous() before reading raw NCHW data.
struct Model2dOutput {
  torch::Tensor depth;  // [B, h, w] metres
  torch::Tensor theta;  // [B, theta_channels, h, w]
  torch::Tensor c4;     // [B, C4, H/16, W/16] detector features
  std::vector<torch::Tensor> mask_fine;  // the encoder layers of mask_fine_layers, in its order
};

/// One image's inference result.
struct Prediction2d {
  torch::Tensor depth;   // [h, w] metres
  torch::Tensor theta;   // [theta_channels, h, w]
  Detections detections;  // boxes in image (reader) pixels
  torch::Tensor masks;   // [D, H, W] float32 mask probabilities pasted at image resolution
};

/// The 2D stage: ResNet-18 encoder, Hu et al. depth decoder (θ), Mask R-CNN C4 heads.
/// Submodules: `encoder` (torchvision names below it), `depth`, `detection`.
class Model2dImpl : public torch::nn::Cloneable<Model2dImpl> {
 public:
  explicit Model2dImpl(Model2dOptions options);
  void reset() override;

  /// images [B, 3, H, W] (any size; bilinearly resized to the model input when different).
  /// `bfloat16_autocast` (training, train2d.bfloat16_autocast): the encoder and the depth decoder
  /// run under LibTorch's CPU autocast (convolutions in bfloat16 on float32 weights) and their
  /// outputs come back as float32; loss_terms() does the same for the RoI heads
  /// (MaskRcnnImpl::losses). The RPN, box coding, sampling and losses stay float32.
  Model2dOutput forward(const torch::Tensor& images, bool bfloat16_autocast = false);
  /// Weighted losses of a batch; keys: depth, depth_gradient, depth_normal, rpn_objectness,
  /// rpn_box, roi_class, roi_box, mask and total (the weighted sum).
  std::map<std::string, torch::Tensor> losses(const Batch2d& batch, bool bfloat16_autocast = false);
  /// The same terms with what each mean divides by (valid depth pixels, sampled anchors, sampled
  /// RoIs, positive RoIs' mask pixels) and their weights: a batch split across processes sums
  /// to these losses.
  LossTerms loss_terms(const Batch2d& batch, bool bfloat16_autocast = false);
  /// The three depth terms (depth, depth_gradient, depth_normal; model2d.loss_weights) of a
  /// predicted depth [B, h, w] against ground truth [B, h', w'] (metres, 0 = invalid; resampled
  /// nearest to h x w when of another size).
  LossTerms depth_loss_terms(const torch::Tensor& depth, const torch::Tensor& gt_depth) const;
  /// Inference, one Prediction2d per image; masks pasted at the images' resolution. No grad,
  /// unless `keep_graph` (joint training): then depth and theta keep their autograd graph to the
  /// encoder and the depth decoder; detections and masks are computed without grad either way.
  std::vector<Prediction2d> predict(const torch::Tensor& images, bool keep_graph = false);
  /// Names of the modules that start at zero (the mask head's fine-feature convolutions):
  /// `train --init` from a model file without them keeps them so.
  std::vector<std::string> zero_started_modules() const;

  Model2dOptions options;
  ResNet18 encoder = nullptr;
  DepthDecoder depth = nullptr;
  MaskRcnn detection = nullptr;

 private:
  torch::Tensor to_input(const torch::Tensor& images) const;
};
TORCH_MODULE(Model2d);

/// Saves the model's parameters and buffers with the config it was built from (JSON text), so
/// that a checkpoint is self-describing. Written atomically. `weights` is the stored dtype of the
/// floating-point tensors: kFloat (exact), or kHalf for shipped models (half the size; loading
/// converts back to float32).
void save_model2d(Model2d& model, const nlohmann::json& config, const std::string& path,
                  torch::Dtype weights = torch::kFloat);
/// Loads a file written by save_model2d (or a training checkpoint): builds the model from the
/// stored config and copies every stored tensor into the model's own (converting float16 to
/// the model's dtype). Throws InputError naming the path when unreadable, and the tensor when
/// one is missing or of another shape.
Model2d load_model2d(const std::string& path, nlohmann::json* config = nullptr);
/// The same from an opened archive (e.g. a file's bytes received from another process).
Model2d read_model2d(torch::serialize::InputArchive& archive, const std::string& path, nlohmann::json* config = nullptr);

/// The pieces of load_model2d, for readers of files that hold more than the model (training
/// checkpoints also hold the optimizer). Each throws InputError naming `path`.
/// Opens a LibTorch archive.
torch::serialize::InputArchive open_model_archive(const std::string& path);
/// The config the stored weights were trained with (the `config_json` entry).
nlohmann::json read_model_config(torch::serialize::InputArchive& archive, const std::string& path);
/// Copies every stored tensor into the model's own (float16 converted to the model's dtype).
/// Modules named in `may_be_absent` (full dotted names) may be missing from the file: they keep
/// their weights, and their names are returned.
std::vector<std::string> read_model_state(Model2d& model, torch::serialize::InputArchive& archive,
                                          const std::string& path, const std::vector<std::string>& may_be_absent = {});
/// Writes the model's parameters and buffers with floating-point tensors stored as `weights`.
void write_model_state(const Model2d& model, torch::serialize::OutputArchive& archive,
                       torch::Dtype weights = torch::kFloat);

}  // namespace p3d::model2d
