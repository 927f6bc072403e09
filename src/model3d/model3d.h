// SPDX-License-Identifier: MIT
// The 3D stage (paper, "Sparse Generative Panoptic 3D Scene Reconstruction"; ARCHITECTURE.md "3D
// network"): from the lifted sparse volume F = (F_d, F_f, F_i) to occupancy, semantics, instances
// and a distance field, coarse to fine.
//
// Grid and levels. The model grid is the data grid downsampled by `grid_factor` (1: 256^3 at 3 cm;
// 2: 128^3 at 6 cm, FrustumGrid::downsampled). Coordinates are model-grid voxels; level l of L
// (l = 0 the coarsest) works at stride 2^(L-1-l): levels 64 / 128 / 256 of the paper are strides
// 4 / 2 / 1. All per-level arrays (options, outputs, targets, losses) run coarse to fine.
//
// Network (InstanceNorm everywhere, BasicBlock = 3^3 conv-IN-ReLU-3^3 conv-IN + shortcut, ReLU):
//   per-input encoders at stride 1 (one BasicBlock each for F_d, F_f, F_i), concatenated;
//   sparse encoder: per coarser stride a stride-2 BasicBlock + a BasicBlock (the skips);
//   coarsest level: the "dense" U-Net run on every voxel inside the frustum (see below), then
//     heads: occupancy (1x1 conv), semantic and instance (2 residual blocks + 3^3 conv);
//   every finer level: voxels of the previous level with sigmoid(occupancy) > prune_threshold,
//     their features concatenated with their semantic and instance logits (and, after the
//     coarsest level, joined with the encoder skip of that stride), grown by a generative
//     transposed convolution (growth_kernel 4 or 2, stride 2: every voxel the kernel reaches), voxels outside
//     the grid or the frustum removed (the paper forces their logits to free space);
//     middle levels: BasicBlock, occupancy (1x1 conv), prune, join the encoder skip, semantic and
//     instance heads (BasicBlock + 3^3 conv); finest level: occupancy head (BasicBlock + 3^3
//     conv, or a 1x1 conv with finest_occupancy_block = false), prune, then distance (clamped to [0, truncation]), semantic and instance heads.
//
// The coarsest level on the frustum only. A dense 3D U-Net over the whole cube would spend ~84 %
// of its work outside the frustum, where the paper forces every output to free space. Here each of
// its layers is a sparse convolution over all in-frustum voxels at that resolution (the frustum
// mask max-pooled for the U-Net's coarser levels): exactly a dense network with the same layers
// whose features are zeroed outside the frustum after every layer, with instance-norm statistics
// taken over the in-frustum voxels (zeros outside would otherwise dilute them).
//
// Ablations (config): use_features = false drops F_f, use_instances = false drops F_i and the
// instance heads (instances then come from panoptic/clustering), hierarchy = false computes no
// heads before the finest level and prunes nothing there (every generated in-frustum voxel passes).
#pragma once

#include <torch/nn/cloneable.h>
#include <torch/nn/module.h>
#include <torch/nn/pimpl.h>
#include <torch/types.h>

#include <map>
#include <string>
#include <vector>

#include "core/config.h"
#include "sparse/modules.h"
#include "core/loss_terms.h"
#include "sparse/sparse_tensor.h"

namespace p3d::model3d {

/// Weights of the 3D losses (config `model3d.loss_weights`), per level coarse to fine.
struct Loss3dWeights {
  std::vector<double> occupancy, semantic, instance;
  double distance = 5;
  double instance_no_object = 0.05;  ///< class weight of instance channel 0
};

/// "bfloat16" -> true, "float32" -> false; anything else is an InputError naming `source`.
bool parse_inference_precision(const std::string& name, const std::string& source);

struct Model3dOptions {
  int64_t grid_factor = 1;
  int64_t levels = 3;
  double truncation = 3.0;
  std::vector<double> occupancy_thresholds{8.0, 6.0, 3.0};
  double prune_threshold = 0.5;
  double lift_score_threshold = 0.5;
  double instance_match_iou = 0.5;
  int64_t num_classes = 13;
  int64_t max_instances = 15;  ///< N (data.max_instances); N + 1 instance channels
  int64_t theta_channels = 80;
  bool use_features = true, use_instances = true, hierarchy = true;
  /// An instance's class in the fusion: false = the majority thing label of the semantic head on
  /// its voxels (the reference code), true = the class of the 2D detection lifted to its channel
  /// (the paper's text: "the semantic label and instance id of the predicted instance mask").
  /// Optional key model3d.instance_class: "detection" (default: the method as the paper states
  /// it) or "majority".
  bool instance_class_from_detection = true;
  /// Inference: thing voxels keep their labels only where the predicted distance (model voxels)
  /// is below this; 0 = no such rule (the grid-factor rule of reconstruct::panoptic_from_output
  /// still applies). The distance head puts more voxels next to an object's surface below
  /// 1 / grid_factor than the ground truth has, so its segments come out thicker than the true
  /// ones. Optional key model3d.thing_label_distance (default 0).
  double thing_label_distance = 0;
  /// The finest level's occupancy head: a BasicBlock + 3^3 conv (the reference), or a 1x1 conv
  /// as at the coarser levels (it runs on every generated voxel, ~6x the kept ones).
  bool finest_occupancy_block = true;
  /// Kernel of the generative transposed convolutions between levels (stride 2): 4 (the
  /// reference) lets a voxel grow children one fine voxel beyond its own 2x2x2 block; 2 grows
  /// exactly its block (8 children), ~1/3 of the voxels the next level must run on.
  int64_t growth_kernel = 4;
  /// Inference (eval mode) with the sparse convolutions' products in bfloat16 where the CPU has
  /// AVX512_BF16 (sparse::Bf16InferenceGuard; float accumulation, ~3 significant digits per
  /// product), float32 elsewhere and always in training. Optional key
  /// model3d.inference_precision: "float32" (default) or "bfloat16"; a runtime choice, not part of
  /// the weights (`reconstruct --precision` overrides it).
  bool bf16_inference = false;
  int64_t input_encoder = 16;
  std::vector<int64_t> encoder{16, 32};        ///< strides 2 .. 2^(L-1)
  std::vector<int64_t> dense{64, 128, 128, 128};  ///< U-Net widths at the coarsest stride and below
  std::vector<int64_t> decoder{32, 16};        ///< generated levels, coarse to fine
  Loss3dWeights weights;
  std::vector<double> semantic_class_weights;  ///< num_classes values

  /// Reads `model3d` (every key required), data.max_instances and model2d.theta_channels.
  static Model3dOptions from_config(const Config& config);
  /// Takes `o`'s inference settings (prune_threshold, lift_score_threshold,
  /// instance_class_from_detection, thing_label_distance, bf16_inference: the model3d keys of
  /// `reconstruct --set`),
  /// none of which changes a weight.
  void set_inference_settings(const Model3dOptions& o);
  /// Channels of the lifted input: 2 + θ (use_features) + N + 1 (use_instances).
  int64_t input_channels() const;
  int64_t instance_channels() const { return max_instances + 1; }
  /// Stride of level l (0 = coarsest) in model-grid voxels.
  int64_t stride(int64_t level) const { return int64_t{1} << (levels - 1 - level); }
};

/// A residual block of sparse convolutions: conv(k3, stride)-IN-ReLU-conv(k3)-IN + shortcut, ReLU.
/// The shortcut is the identity, or, when the width or stride changes, a convolution (kernel 1;
/// kernel 2 at stride 2: the block of inputs the output voxel covers) + IN.
class SparseBasicBlockImpl : public torch::nn::Cloneable<SparseBasicBlockImpl> {
 public:
  SparseBasicBlockImpl(int64_t in_channels, int64_t out_channels, int64_t stride = 1);
  void reset() override;
  sparse::SparseTensor forward(const sparse::SparseTensor& x);

  int64_t in_channels, out_channels, stride;
  sparse::SparseConv3d conv1 = nullptr, conv2 = nullptr, shortcut = nullptr;
  sparse::SparseInstanceNorm norm1 = nullptr, norm2 = nullptr, shortcut_norm = nullptr;
};
TORCH_MODULE(SparseBasicBlock);

/// The coarsest level's U-Net on the frustum (see the top of this file): an entry conv (3^3) -
/// IN - ReLU, then per depth k (widths[k], stride 2^k of the input's) a downsampling conv (kernel
/// 4, stride 2: dense conv3d 4/2/1; depth >= 1) - IN - ReLU and two BasicBlocks; back up, per
/// depth a transposed conv (kernel 4, stride 2: ConvTranspose 4/2/1) onto that depth's voxels -
/// IN - ReLU, concatenated with the depth's features, a 3^3 merge conv - IN - ReLU. The input
/// holds every in-frustum voxel (missing features as zeros); each depth's voxels are the blocks
/// of the finer depth's (any voxel in the frustum), so the output has exactly the input's voxels.
class FrustumUNetImpl : public torch::nn::Cloneable<FrustumUNetImpl> {
 public:
  FrustumUNetImpl(int64_t in_channels, std::vector<int64_t> widths);
  void reset() override;
  sparse::SparseTensor forward(const sparse::SparseTensor& x);

  int64_t in_channels;
  std::vector<int64_t> widths;
  sparse::SparseConv3d entry = nullptr;
  sparse::SparseInstanceNorm entry_norm = nullptr;
  std::vector<sparse::SparseConv3d> down, merge;
  std::vector<sparse::SparseConvTranspose3d> up;
  std::vector<sparse::SparseInstanceNorm> down_norm, up_norm, merge_norm;
  std::vector<SparseBasicBlock> blocks;  ///< 2 per depth
};
TORCH_MODULE(FrustumUNet);

/// One hierarchy level's predictions; logits on the voxels the level holds (batch in coords).
struct LevelOutput {
  int64_t stride = 1;
  sparse::SparseTensor occupancy;  ///< [n, 1] logits, every voxel the level evaluated
  sparse::SparseTensor semantic;   ///< [m, num_classes] logits (undefined without heads)
  sparse::SparseTensor instance;   ///< [m, N + 1] logits (undefined without instances or heads)
  sparse::SparseTensor distance;   ///< finest level: [k, 1] distance in [0, truncation]
};

struct Output3d {
  std::vector<LevelOutput> levels;  ///< coarse to fine, as many as were computed
};

/// Per-level targets of one sample, all [X_l, Y_l, Z_l] at that level's resolution.
struct LevelTargets {
  torch::Tensor occupancy;  ///< bool
  torch::Tensor semantic;   ///< uint8 class 0..12
  torch::Tensor instance;   ///< uint8 channel 0..N
  torch::Tensor weight;     ///< float32 loss weight
  torch::Tensor frustum;    ///< bool
};
struct Targets3d {
  std::vector<LevelTargets> levels;  ///< coarse to fine
  torch::Tensor distance;            ///< finest level, float32 |distance| clipped to truncation
};

/// The sparse generative panoptic network. Submodules are registered by name (encoders
/// `input_distance`, `input_features`, `input_instances`, `encoder<j>_down` / `encoder<j>`, the
/// frustum U-Net `dense`, heads `level<l>_*`), so a model file names every tensor.
class Model3dImpl : public torch::nn::Cloneable<Model3dImpl> {
 public:
  explicit Model3dImpl(Model3dOptions options);
  void reset() override;

  /// `input`: the lifted volume (stride 1, input_channels()); `frustum`: per level (coarse to
  /// fine) [B, X_l, Y_l, Z_l] bool (frustum_pyramid). Computes levels 0 .. active_levels - 1
  /// (all when 0): the coarse-to-fine schedule trains the coarse levels first. `keep`
  /// (optional, per level [B, X_l, Y_l, Z_l] bool, e.g. the targets' occupancy) replaces
  /// sigmoid(occupancy) > prune_threshold as the rule of which voxels seed the next level, so the
  /// sparse structure can be that of the ground truth (benchmarks of realistic voxel counts).
  Output3d forward(const sparse::SparseTensor& input, const std::vector<torch::Tensor>& frustum,
                   int64_t active_levels = 0, const std::vector<torch::Tensor>& keep = {});

  /// Weighted losses of the computed levels against per-sample targets (targets[b] for batch
  /// item b). Keys `occupancy_<D>`, `semantic_<D>`, `instance_<D>` (D = that level's grid dim
  /// along x), `distance_<D>` at the finest level, and `total`. Per voxel: BCE on occupancy,
  /// class-weighted cross-entropy on semantics and instances, l1 on the distance, each times the
  /// voxel's weight; means over the voxels the head ran on (all inside the frustum). Without
  /// hierarchy only the finest level counts.
  std::map<std::string, torch::Tensor> losses(const Output3d& output, const std::vector<Targets3d>& targets) const;
  /// The same terms with what each mean divides by (voxels; summed class weights for the
  /// cross-entropies) and their weights: a batch split across processes sums to these losses.
  LossTerms loss_terms(const Output3d& output, const std::vector<Targets3d>& targets) const;

  Model3dOptions options;

 private:
  SparseBasicBlock input_distance_ = nullptr, input_features_ = nullptr, input_instances_ = nullptr;
  std::vector<SparseBasicBlock> encoder_down_, encoder_;
  FrustumUNet dense_ = nullptr;
  // Per level: heads and (finer levels) the generative upsampling.
  struct LevelModules {
    sparse::SparseGenerativeConvTranspose3d grow = nullptr;
    sparse::SparseInstanceNorm grow_norm = nullptr;
    SparseBasicBlock block = nullptr;                    // middle levels
    std::vector<SparseBasicBlock> occupancy_blocks, semantic_blocks, instance_blocks, distance_blocks;
    sparse::SparseConv3d occupancy = nullptr, semantic = nullptr, instance = nullptr, distance = nullptr;
  };
  std::vector<LevelModules> level_;
};
TORCH_MODULE(Model3d);

/// The frustum mask of every level, coarse to fine: `mask` [X, Y, Z] bool at the model grid,
/// max-pooled by each level's stride; each [1, X_l, Y_l, Z_l].
std::vector<torch::Tensor> frustum_pyramid(const torch::Tensor& mask, const Model3dOptions& options);

/// Stacks per-sample pyramids into batched ones ([B, X_l, Y_l, Z_l]).
std::vector<torch::Tensor> stack_pyramids(const std::vector<std::vector<torch::Tensor>>& pyramids);

}  // namespace p3d::model3d
