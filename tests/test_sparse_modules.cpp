// SPDX-License-Identifier: MIT
// The sparse modules against the functional ops called with their parameters, their
// initialisation, and checkpoint round trips.
#include <ATen/ATen.h>
#include <gtest/gtest.h>
#include <torch/nn/module.h>
#include <torch/serialize/archive.h>

#include <cmath>
#include <sstream>

#include "sparse/modules.h"

namespace p3d::sparse {
namespace {

class SparseModules : public ::testing::Test {
 protected:
  void SetUp() override { at::manual_seed(0); }
};

// Random voxels in a G^3 block per batch item, coordinates origin + index * stride.
SparseTensor random_sparse(int64_t batch, int64_t grid, double density, int64_t channels,
                           int64_t stride = 1) {
  at::Tensor coords = (at::rand({batch, grid, grid, grid}) < density).nonzero();
  coords.slice(1, 1).mul_(stride);
  return SparseTensor::from_coordinates(coords, at::randn({coords.size(0), channels}), stride);
}

bool same(const SparseTensor& a, const SparseTensor& b) {
  return a.coordinate_set()->id == b.coordinate_set()->id && a.features().equal(b.features());
}

TEST_F(SparseModules, ConvolutionsEqualTheFunctionalOps) {
  SparseTensor x = random_sparse(2, 8, 0.3, 5);
  for (int64_t stride : {1, 2}) {
    SCOPED_TRACE(stride);
    SparseConv3d conv(SparseConv3dOptions(5, 7, 3).stride(stride));
    EXPECT_TRUE(same(conv(x), conv3d(x, conv->weight, conv->bias, ConvOptions(3).stride(stride))));
  }
  SparseConv3d no_bias(SparseConv3dOptions(5, 4, 1).bias(false));
  EXPECT_FALSE(no_bias->bias.defined());
  EXPECT_EQ(no_bias->named_parameters().size(), 1u);
  EXPECT_TRUE(same(no_bias(x), conv3d(x, no_bias->weight, {}, ConvOptions(1))));

  SparseTensor coarse = max_pool3d(x, 2, 2);
  SparseConvTranspose3d up(SparseConvTranspose3dOptions(5, 3, 2).stride(2));
  SparseTensor y = up(coarse);
  EXPECT_EQ(y.coordinate_set()->id, x.coordinate_set()->id);  // back onto the finer set
  EXPECT_TRUE(same(y, conv_transpose3d(coarse, up->weight, up->bias, ConvOptions(2).stride(2))));
  SparseTensor onto = up(coarse, x.coordinate_set());
  EXPECT_TRUE(same(onto, conv_transpose3d(coarse, up->weight, up->bias, ConvOptions(2).stride(2),
                                          x.coordinate_set())));

  SparseGenerativeConvTranspose3d grow(SparseGenerativeConvTranspose3dOptions(5, 3, 4).stride(2));
  SparseTensor g = grow(coarse);
  EXPECT_GT(g.size(), x.size());
  EXPECT_TRUE(same(g, generative_conv_transpose3d(coarse, grow->weight, grow->bias,
                                                  ConvOptions(4).stride(2))));
}

TEST_F(SparseModules, ConvolutionGradientsReachTheParameters) {
  SparseTensor x = random_sparse(1, 6, 0.4, 3);
  SparseConv3d conv(SparseConv3dOptions(3, 2, 3));
  at::Tensor f = x.features().clone().requires_grad_(true);
  at::Tensor w = conv->weight.detach().clone().requires_grad_(true);
  at::Tensor b = conv->bias.detach().clone().requires_grad_(true);
  at::Tensor r = at::randn({x.size(), 2});
  (conv(x.with_features(f)).features() * r).sum().backward();
  at::Tensor fg = f.grad().clone();
  f.mutable_grad().reset();
  (conv3d(x.with_features(f), w, b, ConvOptions(3)).features() * r).sum().backward();
  EXPECT_TRUE(conv->weight.grad().allclose(w.grad(), 0, 0));
  EXPECT_TRUE(conv->bias.grad().allclose(b.grad(), 0, 0));
  EXPECT_TRUE(fg.allclose(f.grad(), 0, 0));
}

// Kaiming-normal: std sqrt(2 / fan_in), fan_in = C_in k^3 (transposed: / stride^3); zero bias.
TEST_F(SparseModules, KaimingInitialisation) {
  SparseConv3d conv(SparseConv3dOptions(48, 64, 3));
  EXPECT_EQ(conv->weight.sizes(), (at::IntArrayRef{27, 48, 64}));
  EXPECT_NEAR(conv->weight.std().item<double>(), std::sqrt(2.0 / (48 * 27)), 0.01 * std::sqrt(2.0 / (48 * 27)));
  EXPECT_NEAR(conv->weight.mean().item<double>(), 0.0, 1e-3);
  EXPECT_TRUE(conv->bias.eq(0).all().item<bool>());
  SparseGenerativeConvTranspose3d grow(SparseGenerativeConvTranspose3dOptions(77, 16, 4).stride(2));
  const double expected = std::sqrt(2.0 / (77 * 64 / 8));
  EXPECT_NEAR(grow->weight.std().item<double>(), expected, 0.02 * expected);
  // reset_parameters() draws new weights of the same law
  at::Tensor before = conv->weight.clone();
  conv->reset_parameters();
  EXPECT_FALSE(conv->weight.equal(before));
  EXPECT_NEAR(conv->weight.std().item<double>(), std::sqrt(2.0 / (48 * 27)), 0.01 * std::sqrt(2.0 / (48 * 27)));
}

TEST_F(SparseModules, BatchNormTrainsRunningStatisticsLikeTheFunctionalOp) {
  SparseTensor x = random_sparse(2, 6, 0.5, 4);
  x = x.with_features(x.features() * 3 + 1);
  SparseBatchNorm bn(SparseBatchNormOptions(4).momentum(0.2));
  {
    at::NoGradGuard guard;
    bn->weight.uniform_(0.5, 2.0);
    bn->bias.normal_();
  }
  at::Tensor mean = at::zeros({4}), var = at::ones({4});
  SparseTensor ref = batch_norm(x, bn->weight, bn->bias, mean, var, true, 0.2, 1e-5);
  EXPECT_TRUE(same(bn(x), ref));
  EXPECT_TRUE(bn->running_mean.equal(mean));
  EXPECT_TRUE(bn->running_var.equal(var));
  EXPECT_EQ(bn->num_batches_tracked.item<int64_t>(), 1);
  EXPECT_GT(bn->running_mean.abs().min().item<double>(), 0.0);  // the statistics moved
  bn->eval();
  EXPECT_TRUE(same(bn(x), batch_norm(x, bn->weight, bn->bias, mean, var, false, 0.2, 1e-5)));
  EXPECT_EQ(bn->num_batches_tracked.item<int64_t>(), 1);
  EXPECT_THROW(bn(random_sparse(1, 4, 0.5, 3)), c10::Error);
}

TEST_F(SparseModules, InstanceNormEqualsTheFunctionalOp) {
  SparseTensor x = random_sparse(3, 6, 0.4, 5);
  SparseInstanceNorm plain(SparseInstanceNormOptions(5));
  EXPECT_TRUE(plain->named_parameters().is_empty());
  EXPECT_TRUE(same(plain(x), instance_norm(x, {}, {}, 1e-5)));
  SparseInstanceNorm affine(SparseInstanceNormOptions(5).affine(true).eps(1e-3));
  {
    at::NoGradGuard guard;
    affine->weight.normal_();
    affine->bias.normal_();
  }
  EXPECT_TRUE(same(affine(x), instance_norm(x, affine->weight, affine->bias, 1e-3)));
}

// A network-like container of every module: save to an archive, load into a differently
// initialised copy, and everything (parameters, running statistics, outputs) must match.
struct Stack : torch::nn::Module {
  explicit Stack(int64_t seed) {
    at::manual_seed(seed);
    conv = register_module("conv", SparseConv3d(SparseConv3dOptions(3, 8, 3)));
    bn = register_module("bn", SparseBatchNorm(8));
    down = register_module("down", SparseConv3d(SparseConv3dOptions(8, 8, 2).stride(2).bias(false)));
    up = register_module("up", SparseConvTranspose3d(SparseConvTranspose3dOptions(8, 4, 2).stride(2)));
    grow = register_module("grow", SparseGenerativeConvTranspose3d(SparseGenerativeConvTranspose3dOptions(8, 2, 4).stride(2)));
    // (not "in": archive entries are named like Python attributes, and keywords do not load)
    norm = register_module("norm", SparseInstanceNorm(SparseInstanceNormOptions(4).affine(true)));
    at::NoGradGuard guard;
    norm->weight.normal_();
  }
  std::pair<SparseTensor, SparseTensor> forward(const SparseTensor& x) {
    SparseTensor h = relu(bn(conv(x)));
    SparseTensor d = down(h);
    return {norm(up(d)), grow(d)};
  }
  SparseConv3d conv = nullptr, down = nullptr;
  SparseBatchNorm bn = nullptr;
  SparseConvTranspose3d up = nullptr;
  SparseGenerativeConvTranspose3d grow = nullptr;
  SparseInstanceNorm norm = nullptr;
};

TEST_F(SparseModules, CheckpointRoundTrip) {
  Stack a(1);
  SparseTensor x = random_sparse(2, 8, 0.3, 3);
  a.forward(x);  // one training step of the batch norm statistics
  std::stringstream buffer;
  {
    torch::serialize::OutputArchive archive;
    a.save(archive);
    archive.save_to(buffer);
  }
  Stack b(2);
  EXPECT_FALSE(b.conv->weight.equal(a.conv->weight));
  torch::serialize::InputArchive archive;
  archive.load_from(buffer);
  b.load(archive);
  const auto pa = a.named_parameters(), pb = b.named_parameters();
  ASSERT_EQ(pa.size(), pb.size());
  for (const auto& item : pa) EXPECT_TRUE(pb[item.key()].equal(item.value())) << item.key();
  const auto ba = a.named_buffers(), bb = b.named_buffers();
  ASSERT_EQ(ba.size(), 3u);
  for (const auto& item : ba) EXPECT_TRUE(bb[item.key()].equal(item.value())) << item.key();
  EXPECT_TRUE(pb.contains("up.bias") && !pb.contains("down.bias") && pb.contains("norm.weight"));
  a.eval();
  b.eval();
  auto [ua, ga] = a.forward(x);
  auto [ub, gb] = b.forward(x);
  EXPECT_TRUE(ua.features().equal(ub.features()));
  EXPECT_TRUE(ga.features().equal(gb.features()));
}

TEST_F(SparseModules, CloneIsDeep) {
  SparseConv3d conv(SparseConv3dOptions(3, 4, 3).stride(2));
  auto copy = std::dynamic_pointer_cast<SparseConv3dImpl>(conv->clone());
  ASSERT_NE(copy, nullptr);
  EXPECT_TRUE(copy->weight.equal(conv->weight));
  EXPECT_NE(copy->weight.data_ptr(), conv->weight.data_ptr());
  EXPECT_EQ(copy->options.stride(), 2);
  EXPECT_EQ(copy->named_parameters().size(), 2u);
  std::ostringstream s;
  s << *conv;
  EXPECT_EQ(s.str(), "p3d::sparse::SparseConv3d(3, 4, kernel_size=3, stride=2)");
}

TEST_F(SparseModules, RejectsBadOptionsAndInputs) {
  EXPECT_THROW(SparseConv3d(SparseConv3dOptions(0, 4, 3)), c10::Error);
  EXPECT_THROW(SparseConv3d(SparseConv3dOptions(3, 4, 9)), c10::Error);
  SparseConv3d conv(SparseConv3dOptions(3, 4, 3));
  try {
    conv(random_sparse(1, 4, 0.5, 5));
    FAIL() << "no error for 5 channels into a 3-channel convolution";
  } catch (const c10::Error& e) {
    EXPECT_NE(std::string(e.what()).find("SparseConv3d has 3 input channels, the tensor has 5"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace p3d::sparse
