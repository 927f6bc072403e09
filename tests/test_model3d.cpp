// SPDX-License-Identifier: MIT
// The 3D stage (src/model3d, src/reconstruct): targets by the block rule on hand-made volumes and
// pyramids equal to max-pooling, the frustum U-Net against a dense conv3d network whose features
// are zeroed outside the frustum, gradients reaching every parameter, training lowering every
// loss term, and untrained models producing well-formed predictions and meshes.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>
#include <set>

#include "core/config.h"
#include "core/module_state.h"
#include "data/dataset.h"
#include "eval/prediction.h"
#include "geometry/panoptic_mesh.h"
#include "lifting/lifting.h"
#include "model2d/model2d.h"
#include "model3d/model3d.h"
#include "model3d/targets.h"
#include "reconstruct/reconstruct.h"

using namespace p3d;
namespace F = torch::nn::functional;

namespace {

const std::string kSample = std::string(P3D_SAMPLES_DIR) + "/front3d-furniture";
const std::string kModel2d = std::string(P3D_SOURCE_DIR) + "/models/model2d_cpu.pt";

class Model3dTest : public ::testing::Test {
 protected:
  void SetUp() override { torch::manual_seed(0); }
};

/// The cpu config with a small 3D network on a 64^3 grid (12 cm), for fast tests.
Config tiny_config(int64_t grid_factor = 4) {
  nlohmann::json j = Config::load("cpu").json();
  auto& m = j["model3d"];
  m["grid_factor"] = grid_factor;
  m["widths"] = {{"input_encoder", 4}, {"encoder", {6, 8}}, {"dense", {8, 8}}, {"decoder", {8, 6}}};
  return Config::from_json(j, "tiny");
}

data::Sample load_sample(const Config& config, uint32_t fields, bool shuffle = false, uint32_t seed = 0) {
  data::DatasetOptions o = data::DatasetOptions::from_config(config, data::DatasetKind::kFront3d);
  o.fields = fields;
  o.shuffle_instance_ids = shuffle;
  const data::Dataset ds(kSample, "train_list_3d.txt", o);
  std::mt19937 rng(seed);
  return ds.load(0, &rng);
}

std::vector<int32_t> target_ids(const data::Sample& s) {
  std::vector<int32_t> ids;
  for (const auto& i : s.instances2d) ids.push_back(i.id);
  return ids;
}

/// The lifted input of a sample from its ground-truth depth and masks (the masks standing in for
/// a perfect detector), with random θ.
sparse::SparseTensor lifted_input(const data::Sample& s, const Config& config, const model3d::Model3dOptions& o,
                                  const torch::Tensor& frustum) {
  const geometry::FrustumGrid grid = reconstruct::model_grid(config, s.depth_intrinsics);
  const auto h = s.depth.size(0), w = s.depth.size(1);
  const auto channels = lifting::training_channels(s.instance_masks2d.to(torch::kFloat), s.instance_masks2d,
                                                   target_ids(s), o.instance_match_iou);
  const torch::Tensor maps = lifting::instance_maps(s.instance_masks2d.to(torch::kFloat), channels, o.max_instances, h, w);
  const torch::Tensor theta = torch::randn({o.theta_channels, h, w});
  return lifting::to_sparse({lifting::lift(grid, s.depth, theta, maps, 3, 1, frustum)});
}

void fill_parameter(model3d::Model3d& m, const std::string& name, float value) {
  torch::NoGradGuard g;
  bool found = false;
  for (auto& p : m->named_parameters())
    if (p.key() == name) {
      p.value().fill_(value);
      found = true;
    }
  ASSERT_TRUE(found) << name;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Targets

TEST_F(Model3dTest, TargetsFollowTheBlockRuleOnAHandMadeVolume) {
  // A 4^3 data volume, grid factor 2 -> 2^3 model grid, 2 levels (strides 2, 1).
  data::Sample s;
  s.distance = torch::full({4, 4, 4}, 8.0f);
  s.semantic3d = torch::zeros({4, 4, 4}, torch::kUInt8);
  s.instance3d = torch::zeros({4, 4, 4}, torch::kUInt8);
  s.weighting3d = torch::ones({4, 4, 4});
  s.frustum_mask = torch::zeros({4, 4, 4}, torch::kBool);
  // Block (0,0,0): |d| 0.5 twice; (0,1,1) comes before (1,0,1) in (dx, dy, dz) order and wins.
  s.distance[1][0][1] = -0.5f;
  s.semantic3d[1][0][1] = 3;
  s.instance3d[1][0][1] = 2;
  s.weighting3d[1][0][1] = 8;
  s.distance[0][1][1] = 0.5f;
  s.semantic3d[0][1][1] = 5;
  s.instance3d[0][1][1] = 4;
  s.weighting3d[0][1][1] = 4;
  // Block (1,0,0): nearest voxel |d| = 1.5, not a surface voxel: distance 0.75, labels 0.
  s.distance[3][0][0] = 1.5f;
  s.semantic3d[3][0][0] = 1;
  s.instance3d[3][0][0] = 1;
  s.weighting3d[3][0][0] = 2;
  s.frustum_mask[3][3][3] = true;
  model3d::Model3dOptions o;
  o.grid_factor = 2;
  o.levels = 2;
  o.occupancy_thresholds = {6.0, 3.0};
  o.truncation = 3.0;
  const model3d::Targets3d t = model3d::make_targets(s, o, {4});
  ASSERT_EQ(t.levels.size(), 2u);
  const auto& fine = t.levels[1];
  EXPECT_FLOAT_EQ(t.distance[0][0][0].item<float>(), 0.25f);
  EXPECT_FLOAT_EQ(t.distance[1][0][0].item<float>(), 0.75f);
  EXPECT_FLOAT_EQ(t.distance[0][1][0].item<float>(), 3.0f);  // 8 / 2 = 4, clipped to the truncation
  EXPECT_EQ(fine.semantic[0][0][0].item<int>(), 5);
  EXPECT_EQ(fine.instance[0][0][0].item<int>(), 4);
  EXPECT_FLOAT_EQ(fine.weight[0][0][0].item<float>(), 4.0f);
  EXPECT_EQ(fine.semantic[1][0][0].item<int>(), 0);
  EXPECT_EQ(fine.instance[1][0][0].item<int>(), 0);
  EXPECT_FLOAT_EQ(fine.weight[1][0][0].item<float>(), 2.0f);
  EXPECT_EQ(fine.occupancy.sum().item<int64_t>(), 2);  // 0.25 and 0.75 below 3
  EXPECT_TRUE(fine.occupancy[0][0][0].item<bool>() && fine.occupancy[1][0][0].item<bool>());
  EXPECT_EQ(fine.frustum.sum().item<int64_t>(), 1);
  EXPECT_TRUE(fine.frustum[1][1][1].item<bool>());
  // Instance 4 is not lifted: its voxels become channel 0.
  EXPECT_EQ(model3d::make_targets(s, o, {2}).levels[1].instance[0][0][0].item<int>(), 0);
  // Coarse level (1^3): trilinear with align_corners samples the corner (0.25 < 6), max-pool
  // (4, 2, 1) takes the largest label, the weight is the corner's, the frustum any.
  const auto& coarse = t.levels[0];
  ASSERT_EQ(coarse.occupancy.sizes(), (std::vector<int64_t>{1, 1, 1}));
  EXPECT_TRUE(coarse.occupancy.item<bool>());
  EXPECT_EQ(coarse.semantic.item<int>(), 5);
  EXPECT_FLOAT_EQ(coarse.weight.item<float>(), 4.0f);
  EXPECT_TRUE(coarse.frustum.item<bool>());
}

TEST_F(Model3dTest, TargetPyramidsOfTheSampleEqualMaxPooling) {
  const Config config = Config::load("cpu");
  const auto o = model3d::Model3dOptions::from_config(config);
  const data::Sample s = load_sample(config, data::kAll2d | data::kGeometry | data::kSegmentation3d | data::kWeighting);
  const auto t = model3d::make_targets(s, o, target_ids(s));
  ASSERT_EQ(t.levels.size(), 3u);
  EXPECT_EQ(t.levels[2].semantic.sizes(), (std::vector<int64_t>{128, 128, 128}));
  auto pool = [](const torch::Tensor& v, int64_t k, int64_t st, int64_t p) {
    return F::max_pool3d(v.to(torch::kFloat).unsqueeze(0).unsqueeze(0), F::MaxPool3dFuncOptions(k).stride(st).padding(p))
        .squeeze(0)
        .squeeze(0)
        .to(torch::kUInt8);
  };
  for (auto member : {&model3d::LevelTargets::semantic, &model3d::LevelTargets::instance}) {
    const torch::Tensor& fine = t.levels[2].*member;
    EXPECT_TRUE(torch::equal(t.levels[1].*member, pool(fine, 4, 2, 1)));
    EXPECT_TRUE(torch::equal(t.levels[0].*member, pool(fine, 8, 4, 2)));
  }
  const torch::Tensor f = t.levels[2].frustum.to(torch::kFloat).unsqueeze(0).unsqueeze(0);
  EXPECT_TRUE(torch::equal(t.levels[0].frustum, F::max_pool3d(f, F::MaxPool3dFuncOptions(4)).squeeze().to(torch::kBool)));
  // The sample's surface survives: labelled voxels of every 2D target object at the model grid.
  for (int32_t id : target_ids(s)) EXPECT_GT(t.levels[2].instance.eq(id).sum().item<int64_t>(), 0) << id;
  // Occupancy of the finest level is exactly |d| < 3 at the model grid.
  EXPECT_TRUE(torch::equal(t.levels[2].occupancy, t.distance.lt(3.0)));
}

TEST_F(Model3dTest, MatchedChannelsEqualTheShuffledThreeDTargetChannels) {
  const Config config = Config::load("cpu");
  const auto o = model3d::Model3dOptions::from_config(config);
  const data::Sample s = load_sample(config, data::kAll2d | data::kGeometry | data::kSegmentation3d | data::kWeighting,
                                     /*shuffle=*/true, /*seed=*/5);
  ASSERT_GE(s.instances2d.size(), 2u);
  // Predictions: the GT masks in reverse order plus an unmatched blob.
  std::vector<torch::Tensor> preds;
  for (auto k = static_cast<int64_t>(s.instances2d.size()) - 1; k >= 0; --k) preds.push_back(s.instance_masks2d[k].to(torch::kFloat));
  preds.push_back(torch::zeros_like(preds[0]));
  preds.back().narrow(0, 0, 3).narrow(1, 0, 3).fill_(1.0f);
  const auto channels = lifting::training_channels(torch::stack(preds), s.instance_masks2d, target_ids(s), 0.5);
  std::vector<int32_t> lifted;
  for (size_t k = 0; k < s.instances2d.size(); ++k) {
    EXPECT_EQ(channels[k], s.instances2d[s.instances2d.size() - 1 - k].id);
    lifted.push_back(static_cast<int32_t>(channels[k]));
  }
  EXPECT_EQ(channels.back(), -1);
  // Each channel's 3D target voxels are that object's stored 3D voxels.
  const auto t = model3d::make_targets(s, o, lifted);
  for (const auto& inst : s.instances2d) {
    const torch::Tensor mine = t.levels[2].instance.eq(inst.id);
    ASSERT_GT(mine.sum().item<int64_t>(), 0);
    EXPECT_TRUE(t.levels[2].semantic.masked_select(mine).eq(inst.semantic).all().item<bool>()) << inst.id;
  }
  // Dropping one object from the lifted set removes its channel from the targets.
  const auto fewer = model3d::make_targets(s, o, {lifted[0]});
  EXPECT_EQ(fewer.levels[2].instance.ne(0).sum().item<int64_t>(), t.levels[2].instance.eq(lifted[0]).sum().item<int64_t>());
}

// ---------------------------------------------------------------------------------------------
// The frustum U-Net against a dense network

namespace {

torch::Tensor dense_weight(const torch::Tensor& w, int64_t k) {  // [k^3, Ci, Co] -> [Co, Ci, k, k, k]
  return w.view({k, k, k, w.size(1), w.size(2)}).permute({4, 3, 0, 1, 2}).contiguous();
}
torch::Tensor dense_weight_transposed(const torch::Tensor& w, int64_t k) {  // -> [Ci, Co, k, k, k]
  return w.view({k, k, k, w.size(1), w.size(2)}).permute({3, 4, 0, 1, 2}).contiguous();
}
torch::Tensor dense_conv(const torch::Tensor& x, const sparse::SparseConv3d& c, const torch::Tensor& mask) {
  const int64_t k = c->options.kernel_size(), s = c->options.stride();
  const torch::Tensor y = torch::conv3d(x, dense_weight(c->weight, k), c->bias, s, (k - 1) / 2);
  return y * mask;
}
/// Instance norm with statistics over the voxels inside the mask, zero outside.
torch::Tensor dense_norm(const torch::Tensor& x, const sparse::SparseInstanceNorm& n, const torch::Tensor& mask) {
  const torch::Tensor count = mask.sum();
  const torch::Tensor mean = (x * mask).sum({2, 3, 4}, true) / count;
  const torch::Tensor var = ((x - mean).pow(2) * mask).sum({2, 3, 4}, true) / count;
  const torch::Tensor y = (x - mean) / torch::sqrt(var + n->options.eps());
  return (y * n->weight.view({1, -1, 1, 1, 1}) + n->bias.view({1, -1, 1, 1, 1})) * mask;
}
torch::Tensor dense_block(const torch::Tensor& x, const model3d::SparseBasicBlock& b, const torch::Tensor& mask) {
  torch::Tensor y = torch::relu(dense_norm(dense_conv(x, b->conv1, mask), b->norm1, mask));
  y = dense_norm(dense_conv(y, b->conv2, mask), b->norm2, mask);
  const torch::Tensor s = b->shortcut ? dense_norm(dense_conv(x, b->shortcut, mask), b->shortcut_norm, mask) : x;
  return torch::relu(y + s) * mask;
}

}  // namespace

TEST_F(Model3dTest, FrustumUNetEqualsADenseNetworkZeroedOutsideTheFrustum) {
  // An 8^3 grid with a wedge-shaped "frustum": |x - 3.5| and |y - 3.5| below z / 2 + 1.
  torch::Tensor mask = torch::zeros({8, 8, 8}, torch::kBool);
  for (int x = 0; x < 8; ++x)
    for (int y = 0; y < 8; ++y)
      for (int z = 0; z < 8; ++z) mask[x][y][z] = std::abs(x - 3.5) < z / 2.0 + 1 && std::abs(y - 3.5) < z / 2.0 + 1;
  ASSERT_GT(mask.sum().item<int64_t>(), 100);
  ASSERT_LT(mask.sum().item<int64_t>(), 450);
  model3d::FrustumUNet net(3, std::vector<int64_t>{4, 5, 6});
  net->to(torch::kDouble);
  {
    torch::NoGradGuard g;  // non-trivial affine parameters and biases
    for (auto& p : net->named_parameters())
      if (p.key().find("norm") != std::string::npos) p.value().uniform_(0.5, 1.5);
  }
  const torch::Tensor coords = torch::cat({torch::zeros({mask.sum().item<int64_t>(), 1}, torch::kLong), mask.nonzero()}, 1);
  const torch::Tensor feats = torch::randn({coords.size(0), 3}, torch::kDouble);
  const sparse::SparseTensor x = sparse::SparseTensor::from_coordinates(coords, feats);
  const sparse::SparseTensor y = net(x);

  // Dense reference.
  std::vector<torch::Tensor> masks{mask.to(torch::kDouble).view({1, 1, 8, 8, 8})};
  for (int k = 1; k < 3; ++k) masks.push_back(F::max_pool3d(masks.back(), F::MaxPool3dFuncOptions(2)));
  torch::Tensor h = sparse::to_dense(x, 1, {8, 8, 8});
  h = torch::relu(dense_norm(dense_conv(h, net->entry, masks[0]), net->entry_norm, masks[0]));
  std::vector<torch::Tensor> skips;
  for (int k = 0; k < 3; ++k) {
    if (k > 0) h = torch::relu(dense_norm(dense_conv(h, net->down[k - 1], masks[k]), net->down_norm[k - 1], masks[k]));
    h = dense_block(dense_block(h, net->blocks[2 * k], masks[k]), net->blocks[2 * k + 1], masks[k]);
    skips.push_back(h);
  }
  for (int k = 1; k >= 0; --k) {
    const torch::Tensor u = torch::conv_transpose3d(h, dense_weight_transposed(net->up[k]->weight, 4), {}, 2, 1) * masks[k];
    const torch::Tensor un = torch::relu(dense_norm(u, net->up_norm[k], masks[k]));
    h = torch::relu(dense_norm(dense_conv(torch::cat({un, skips[k]}, 1), net->merge[k], masks[k]), net->merge_norm[k], masks[k]));
  }
  // The same voxels, the same values.
  EXPECT_TRUE(torch::equal(y.coordinates().to(torch::kLong), coords)) << "output voxels differ from the frustum's";
  const torch::Tensor dense_at = h[0].permute({1, 2, 3, 0}).index({mask});
  const double err = (y.features() - dense_at).abs().max().item<double>();
  EXPECT_LT(err, 1e-4) << "max error " << err;
  EXPECT_GT(dense_at.abs().max().item<double>(), 0.1);
  // At inference (no gradient recorded) the norms take their fused path: the same network.
  torch::NoGradGuard no_grad;
  const sparse::SparseTensor y_inference = net(x);
  EXPECT_TRUE(torch::equal(y_inference.coordinates().to(torch::kLong), coords));
  const double err_inference = (y_inference.features() - dense_at).abs().max().item<double>();
  EXPECT_LT(err_inference, 1e-4) << "max error at inference " << err_inference;
}

// ---------------------------------------------------------------------------------------------
// The whole network

TEST_F(Model3dTest, EveryParameterReceivesAGradient) {
  const Config config = tiny_config();
  const auto o = model3d::Model3dOptions::from_config(config);
  const data::Sample s = load_sample(config, data::kAll2d | data::kGeometry | data::kSegmentation3d | data::kWeighting);
  const torch::Tensor frustum = model3d::model_frustum_mask(s.frustum_mask, o);
  model3d::Model3d model(o);
  // Keep every voxel at every level so that all heads run.
  for (int l = 0; l < 3; ++l) fill_parameter(model, "level" + std::to_string(l) + "_occupancy.bias", 6.0f);
  const auto input = lifted_input(s, config, o, frustum);
  const auto out = model(input, model3d::frustum_pyramid(frustum, o));
  ASSERT_EQ(out.levels.size(), 3u);
  EXPECT_EQ(out.levels[0].occupancy.size(), frustum.view({16, 4, 16, 4, 16, 4}).any(5).any(3).any(1).sum().item<int64_t>());
  const auto losses = model->losses(out, {model3d::make_targets(s, o, target_ids(s))});
  for (const char* key : {"occupancy_16", "semantic_16", "instance_16", "occupancy_32", "semantic_32", "instance_32",
                          "occupancy_64", "semantic_64", "instance_64", "distance_64", "total"}) {
    ASSERT_TRUE(losses.count(key)) << key;
    EXPECT_GT(losses.at(key).item<double>(), 0) << key;
  }
  losses.at("total").backward();
  for (const auto& p : model->named_parameters()) {
    ASSERT_TRUE(p.value().grad().defined()) << p.key();
    EXPECT_GT(p.value().grad().abs().sum().item<double>(), 0) << p.key();
  }
}

TEST_F(Model3dTest, AdamStepsOnOneSampleLowerEveryLossTerm) {
  const Config config = tiny_config();
  const auto o = model3d::Model3dOptions::from_config(config);
  const data::Sample s = load_sample(config, data::kAll2d | data::kGeometry | data::kSegmentation3d | data::kWeighting);
  const torch::Tensor frustum = model3d::model_frustum_mask(s.frustum_mask, o);
  const auto targets = model3d::make_targets(s, o, target_ids(s));
  const auto pyramid = model3d::frustum_pyramid(frustum, o);
  model3d::Model3d model(o);
  for (int l = 0; l < 3; ++l) fill_parameter(model, "level" + std::to_string(l) + "_occupancy.bias", 3.0f);
  const auto input = lifted_input(s, config, o, frustum);
  torch::optim::Adam adam(model->parameters(), torch::optim::AdamOptions(2e-3));
  std::map<std::string, double> first, last;
  for (int it = 0; it < 30; ++it) {
    adam.zero_grad();
    auto losses = model->losses(model(input, pyramid), {targets});
    losses.at("total").backward();
    adam.step();
    for (const auto& [k, v] : losses) (it == 0 ? first : last)[k] = v.item<double>();
  }
  for (const auto& [k, v] : first) EXPECT_LT(last[k], v) << k << ": " << v << " -> " << last[k];
}

TEST_F(Model3dTest, UntrainedModelGivesAWellFormedPredictionAndMesh) {
  const Config config = Config::load("cpu");
  const auto o = model3d::Model3dOptions::from_config(config);
  model2d::Model2d m2 = model2d::load_model2d(kModel2d);
  model3d::Model3d m3(o);
  const data::Sample s = load_sample(config, data::kAll2d | data::kGeometry | data::kSegmentation3d | data::kWeighting);
  reconstruct::Reconstructor rec(m2, m3, config);
  const auto r = rec.run(s.color, s.intrinsics, /*with_mesh=*/true, 3);
  EXPECT_GT(r.lifted_voxels, 1000);
  const eval::PanopticVolume& v = r.panoptic.volume;
  ASSERT_EQ(v.distance.sizes(), (std::vector<int64_t>{128, 128, 128}));
  EXPECT_GE(v.distance.min().item<float>(), 0.0f);
  EXPECT_LE(v.distance.max().item<float>(), 3.0f);
  // Labels only on surface voxels inside the frustum; instance ids only of lifted channels.
  const torch::Tensor labelled = v.semantic.ne(0);
  EXPECT_TRUE(v.distance.masked_select(labelled).lt(1.5).all().item<bool>());
  EXPECT_FALSE(labelled.logical_and(rec.frustum_mask(s.depth_intrinsics).logical_not()).any().item<bool>());
  std::set<int64_t> lifted(r.channels.begin(), r.channels.end());
  for (const auto& [id, cls] : r.panoptic.instance_classes) EXPECT_TRUE(lifted.count(id)) << id;
  // The file evaluate reads, at the model grid's shape.
  const std::string dir = ::testing::TempDir() + "/model3d_untrained";
  std::filesystem::create_directories(dir);
  eval::write_prediction(dir + "/prediction.npz", v);
  const eval::PanopticVolume back = eval::read_prediction(dir + "/prediction.npz", {128, 128, 128});
  EXPECT_TRUE(torch::equal(back.semantic, v.semantic.to(torch::kInt32)));
  // Mesh vertices carry labels of the volume.
  for (int32_t sem : r.mesh.semantic) EXPECT_TRUE(sem >= 0 && sem <= 12);
  if (!r.mesh.faces.empty()) {
    const auto paths = geometry::write_panoptic_meshes(dir + "/mesh", r.mesh);
    EXPECT_TRUE(std::filesystem::exists(paths[2]));
  }

  // Empty occupancy: the coarsest level and the finest keep nothing -> an empty prediction.
  fill_parameter(m3, "level0_occupancy.bias", -100.0f);
  fill_parameter(m3, "level2_occupancy.bias", -100.0f);
  const auto empty = rec.run(s.color, s.intrinsics, true, 3);
  EXPECT_EQ(empty.panoptic.volume.semantic.ne(0).sum().item<int64_t>(), 0);
  EXPECT_TRUE(empty.panoptic.instance_classes.empty());
  EXPECT_TRUE(empty.mesh.faces.empty());
  EXPECT_FLOAT_EQ(empty.panoptic.volume.distance.min().item<float>(), 3.0f);
}

// A model built for a file skips its random initialisation (the file's tensors replace it): no
// number is drawn from the generator while SkipParameterInit lives, and one built without it
// draws its weights.
TEST_F(Model3dTest, AModelBuiltForAFileSkipsItsRandomInitialisation) {
  const model3d::Model3dOptions o = model3d::Model3dOptions::from_config(tiny_config());
  torch::manual_seed(5);
  const double first = torch::rand({1}).item<double>();
  torch::manual_seed(5);
  {
    const SkipParameterInit from_file;
    model3d::Model3d skipped(o);
    EXPECT_TRUE(SkipParameterInit::active());
  }
  EXPECT_FALSE(SkipParameterInit::active());
  EXPECT_EQ(torch::rand({1}).item<double>(), first);
  torch::manual_seed(5);
  model3d::Model3d initialised(o);
  EXPECT_NE(torch::rand({1}).item<double>(), first);
}
