// SPDX-License-Identifier: MIT
// The sparse engine against dense LibTorch references (conv3d, conv_transpose3d, max_pool3d),
// finite-difference gradients in double, hand-made cases and edge cases.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <gtest/gtest.h>
#include <torch/csrc/autograd/autograd.h>

#include <algorithm>
#include <array>
#include <cctype>
#include <cstdlib>
#include <functional>
#include <set>

#include "sparse/ops.h"
#include "sparse/sparse_tensor.h"

namespace p3d::sparse {
namespace {

using ::testing::TestWithParam;

// Random voxels in a G^3 block per batch item, coordinates origin + index * stride.
SparseTensor random_sparse(int64_t batch, int64_t grid, double density, int64_t channels,
                           at::ScalarType dtype, int64_t origin = 0, int64_t stride = 1) {
  at::Tensor mask = at::rand({batch, grid, grid, grid}) < density;
  at::Tensor coords = mask.nonzero();
  coords.slice(1, 1).mul_(stride).add_(origin);
  at::Tensor f = at::randn({coords.size(0), channels}, at::TensorOptions().dtype(dtype));
  return SparseTensor::from_coordinates(coords, f, stride);
}

// Rows of dense [B, C, ...] at the sites of x: index (c - origin) / stride (+ shift).
at::Tensor dense_at_sites(const at::Tensor& dense, const SparseTensor& x, int64_t origin,
                          int64_t stride, int64_t shift = 0) {
  at::Tensor c = x.coordinates().to(at::kLong);
  at::Tensor b = c.select(1, 0);
  std::vector<at::Tensor> idx{b};
  for (int a = 1; a < 4; ++a) idx.push_back(at::div(c.select(1, a) - origin, stride, "floor") + shift);
  at::Tensor d = dense.permute({0, 2, 3, 4, 1});
  return d.index({idx[0], idx[1], idx[2], idx[3]});
}

double rel_error(const at::Tensor& a, const at::Tensor& ref) {
  if (ref.numel() == 0) return a.numel() == 0 ? 0.0 : 1.0;
  const double scale = std::max(ref.abs().max().item<double>(), 1e-30);
  return (a - ref).abs().max().item<double>() / scale;
}

double tolerance(at::ScalarType t) { return t == at::kDouble ? 1e-12 : 1e-4; }

at::TensorOptions opts(at::ScalarType t) { return at::TensorOptions().dtype(t); }

// Central-difference check of d(sum(f(v) * r))/dv against autograd for one leaf tensor v.
void expect_gradient_matches(at::Tensor v, const std::function<at::Tensor()>& f,
                             double tol = 1e-6) {
  at::Tensor out = f();
  at::Tensor r = at::randn(out.sizes(), out.options());
  at::Tensor loss = (out * r).sum();
  at::Tensor analytic = torch::autograd::grad({loss}, {v})[0];
  at::NoGradGuard guard;
  at::Tensor flat = v.view({-1});
  at::Tensor numeric = at::zeros_like(flat);
  const double eps = 1e-6;
  for (int64_t i = 0; i < flat.numel(); ++i) {
    const double old = flat[i].item<double>();
    flat[i] = old + eps;
    const double up = (f() * r).sum().item<double>();
    flat[i] = old - eps;
    const double down = (f() * r).sum().item<double>();
    flat[i] = old;
    numeric[i] = (up - down) / (2 * eps);
  }
  EXPECT_LT((analytic.view({-1}) - numeric).abs().max().item<double>(), tol)
      << "analytic " << analytic.view({-1}).slice(0, 0, 6) << " numeric " << numeric.slice(0, 0, 6);
}

class SparseCoords : public ::testing::Test {
 protected:
  void SetUp() override { at::manual_seed(0); }
};

TEST_F(SparseCoords, HashFindsEveryRowAndNothingElse) {
  at::Tensor c = at::randint(-300, 300, {5000, 4}, at::kInt);
  c.select(1, 0).random_(0, 3);
  Deduplicated d = deduplicate_coordinates(c, 1);
  const int32_t* p = d.set->coords.data_ptr<int32_t>();
  for (int64_t i = 0; i < d.set->size(); ++i)
    ASSERT_EQ(d.set->hash().find(p[4 * i], p[4 * i + 1], p[4 * i + 2], p[4 * i + 3]), i);
  EXPECT_EQ(d.set->hash().find(0, 1000, 0, 0), -1);
  EXPECT_EQ(d.set->hash().find(5, 0, 0, 0), -1);
  // inverse maps every original row to an identical unique row
  at::Tensor back = d.set->coords.index_select(0, d.inverse);
  EXPECT_TRUE(back.equal(c));
  // batches(): 1 + the largest batch index, from the sorted keys; negative coordinates included
  EXPECT_EQ(d.set->batches(), 3);
  EXPECT_EQ(make_coordinate_set(at::tensor({5, -7, 0, 3, 0, 0, 0, 0}, at::kInt).view({2, 4}), 1)->batches(), 6);
  EXPECT_EQ(make_coordinate_set(at::zeros({0, 4}, at::kInt), 1)->batches(), 0);
}

TEST_F(SparseCoords, QuantizationModesOnDuplicates) {
  at::Tensor c = at::tensor({0, 1, 2, 3, 0, 4, 4, 4, 0, 1, 2, 3, 1, 1, 2, 3, 0, 1, 2, 3}, at::kInt)
                     .view({5, 4});
  at::Tensor f = at::tensor({1.0, 2.0, 3.0, 4.0, 5.0}, at::kDouble).view({5, 1});
  SparseTensor first = quantize(c, f, Quantization::kFirst);
  ASSERT_EQ(first.size(), 3);
  EXPECT_TRUE(first.coordinates().equal(c.index_select(0, at::tensor({0, 1, 3}, at::kLong))));
  EXPECT_TRUE(first.features().view({-1}).equal(at::tensor({1.0, 2.0, 4.0}, at::kDouble)));
  SparseTensor mean = quantize(c, f, Quantization::kMean);
  EXPECT_TRUE(mean.features().view({-1}).allclose(at::tensor({3.0, 2.0, 4.0}, at::kDouble)));
  // random: one of rows 0, 2, 4 for the first voxel; both 1 and 5 appear over seeds;
  // the same seed gives the same choice
  std::set<double> seen;
  for (int seed = 0; seed < 40; ++seed) {
    at::manual_seed(seed);
    const double v = quantize(c, f, Quantization::kRandom).features()[0][0].item<double>();
    EXPECT_TRUE(v == 1.0 || v == 3.0 || v == 5.0) << v;
    seen.insert(v);
    at::manual_seed(seed);
    EXPECT_EQ(quantize(c, f, Quantization::kRandom).features()[0][0].item<double>(), v);
  }
  EXPECT_EQ(seen.size(), 3u);
  // mean is differentiable: each duplicate gets 1/3 of its voxel's gradient
  at::Tensor fg = f.clone().requires_grad_(true);
  quantize(c, fg, Quantization::kMean).features().sum().backward();
  EXPECT_TRUE(fg.grad().view({-1}).allclose(at::tensor({1.0 / 3, 1.0, 1.0 / 3, 1.0, 1.0 / 3}, at::kDouble)));
}

TEST_F(SparseCoords, VoxelizePointsFloors) {
  at::Tensor pts = at::tensor({0.01, -0.01, 0.059, 0.031, 0.0, -0.061}, at::kDouble).view({2, 3});
  at::Tensor c = voxelize_points(pts, at::tensor({0, 1}, at::kLong), 0.03);
  EXPECT_TRUE(c.equal(at::tensor({0, 0, -1, 1, 1, 1, 0, -3}, at::kInt).view({2, 4})));
}

TEST_F(SparseCoords, DenseRoundTripAndLookup) {
  SparseTensor x = random_sparse(2, 6, 0.3, 3, at::kFloat, -4, 2);
  at::Tensor d = to_dense(x, 2, {6, 6, 6}, {-4, -4, -4}, -7.0);
  EXPECT_EQ((d.select(1, 0) != -7.0).sum().item<int64_t>(), x.size());
  SparseTensor y = from_dense(d, d.select(1, 0) != -7.0, 2, {-4, -4, -4});
  EXPECT_TRUE(y.coordinates().equal(x.coordinates()));  // both in row-major (b, x, y, z) order
  EXPECT_TRUE(y.features().equal(x.features()));
  at::Tensor q = at::cat({x.coordinates().slice(0, 0, 5),
                          at::tensor({0, 1, 0, 0, 3, 0, 0, 0}, at::kInt).view({2, 4})});
  auto [f, found] = features_at(x, q, -1.0);
  EXPECT_TRUE(f.slice(0, 0, 5).equal(x.features().slice(0, 0, 5)));
  EXPECT_TRUE(found.slice(0, 0, 5).all().item<bool>());
  EXPECT_FALSE(found.slice(0, 5).any().item<bool>());  // odd coordinate, absent batch
  EXPECT_TRUE((f.slice(0, 5) == -1.0).all().item<bool>());
}

TEST_F(SparseCoords, RejectsBadCoordinates) {
  at::Tensor dup = at::tensor({0, 1, 2, 3, 0, 1, 2, 3}, at::kInt).view({2, 4});
  try {
    SparseTensor::from_coordinates(dup, at::zeros({2, 1}));
    ADD_FAILURE() << "duplicates accepted";
  } catch (const c10::Error& e) {
    EXPECT_NE(std::string(e.what()).find("not unique (2 rows, 1 distinct)"), std::string::npos);
  }
  at::Tensor odd = at::tensor({0, 1, 2, 4}, at::kInt).view({1, 4});
  EXPECT_THROW(SparseTensor::from_coordinates(odd, at::zeros({1, 1}), 2), c10::Error);
  at::Tensor far = at::tensor({0, 40000, 0, 0}, at::kLong).view({1, 4});
  EXPECT_THROW(SparseTensor::from_coordinates(far, at::zeros({1, 1})), c10::Error);
  EXPECT_THROW(SparseTensor::from_coordinates(odd, at::zeros({2, 1})), c10::Error);
}

// ---------------------------------------------------------------------------------------------

// A backend to test: BLAS, or the SIMD kernels on one target.
struct Backend {
  ConvBackend backend;
  std::string target;  // "" for BLAS
};

// BLAS and every SIMD target this build and CPU run (AVX-512, AVX2, SSE4 and the scalar
// fallback on an AVX-512 machine), so that each target's kernels meet the dense oracles here.
std::vector<Backend> backends() {
  std::vector<Backend> out{{ConvBackend::kBlas, ""}};
  for (const std::string& t : simd_targets()) out.push_back({ConvBackend::kSimd, t});
  return out;
}

// Makes kSimd run `target` while alive (nothing for "": BLAS).
class TargetScope {
 public:
  explicit TargetScope(const std::string& target) : active_(!target.empty()) {
    if (active_) set_simd_target(target);
  }
  ~TargetScope() {
    if (active_) set_simd_target("");
  }
  TargetScope(const TargetScope&) = delete;
  TargetScope& operator=(const TargetScope&) = delete;

 private:
  bool active_;
};

std::string algorithm_name(ConvAlgorithm a, const Backend& b) {
  std::string target = b.target;
  target.erase(std::remove(target.begin(), target.end(), '_'), target.end());
  if (!target.empty()) target[0] = static_cast<char>(std::toupper(target[0]));
  return std::string(a == ConvAlgorithm::kFused ? "Fused" : "PerOffset") +
         (b.backend == ConvBackend::kBlas ? "Blas" : "Simd" + target);
}

struct ConvCase {
  int64_t kernel;
  int64_t stride;
  at::ScalarType dtype;
  ConvAlgorithm algorithm;
  Backend backend;
};

std::string case_name(const ::testing::TestParamInfo<ConvCase>& info) {
  const ConvCase& c = info.param;
  return "k" + std::to_string(c.kernel) + "s" + std::to_string(c.stride) +
         (c.dtype == at::kDouble ? "Double" : "Float") + algorithm_name(c.algorithm, c.backend);
}

constexpr ConvAlgorithm kAlgorithms[] = {ConvAlgorithm::kFused, ConvAlgorithm::kPerOffset};

std::vector<ConvCase> conv_cases(std::vector<int64_t> kernels, std::vector<int64_t> strides) {
  std::vector<ConvCase> out;
  for (int64_t k : kernels)
    for (int64_t s : strides)
      for (auto t : {at::kFloat, at::kDouble})
        for (auto a : kAlgorithms)
          for (const Backend& b : backends()) out.push_back({k, s, t, a, b});
  return out;
}

// Seeded; the SIMD cases run on their target.
class ConvCaseTest : public TestWithParam<ConvCase> {
 protected:
  void SetUp() override { at::manual_seed(0); }

 private:
  TargetScope target_{GetParam().backend.target};
};

// The sites of y as dense indices floor((c - origin) / stride), in row-major order.
at::Tensor output_sites(const SparseTensor& y, int64_t origin, int64_t stride) {
  at::Tensor c = y.coordinates().to(at::kLong);
  at::Tensor idx = at::cat({c.slice(1, 0, 1), at::div(c.slice(1, 1) - origin, stride, "floor")}, 1);
  const int64_t m = int64_t{1} << 16;  // above every index and batch of the tests
  at::Tensor key = ((idx.select(1, 0) * m + idx.select(1, 1)) * m + idx.select(1, 2)) * m +
                   idx.select(1, 3);
  return idx.index_select(0, at::argsort(key));
}

// The active output sites of the dense reference of a conv3d or pooling with this stride
// (output grid index i covers the inputs [i S, (i + 1) S) per axis): where the max pool of
// x's occupancy on the dense grid [B, D^3] from `origin` is nonzero, in row-major order.
at::Tensor dense_active_sites(const SparseTensor& x, int64_t B, int64_t D, int64_t origin,
                              int64_t stride) {
  at::Tensor occupied = to_dense(x.with_features(at::ones({x.size(), 1}, at::kDouble)), B,
                                 {D, D, D}, {origin, origin, origin});
  if (stride > 1) occupied = at::max_pool3d(occupied, stride, stride);
  return (occupied.select(1, 0) > 0).nonzero();
}

class SparseConv : public ConvCaseTest {};

// conv3d on several overlapping batch items with negative coordinates, against dense conv3d
// with padding (k-1)/2 on the active output sites.
TEST_P(SparseConv, MatchesDenseConv3d) {
  const ConvCase p = GetParam();
  const int64_t G = 9, D = G + 4, origin = -4, B = 3;
  SparseTensor x = random_sparse(B, G, 0.3, 5, p.dtype, origin);
  at::Tensor w = at::randn({4, 5, p.kernel, p.kernel, p.kernel}, opts(p.dtype));
  at::Tensor bias = at::randn({4}, opts(p.dtype));
  SparseTensor y = conv3d(x, weight_from_dense(w), bias,
                          ConvOptions(p.kernel).stride(p.stride).algorithm(p.algorithm).backend(p.backend.backend));
  EXPECT_EQ(y.stride(), p.stride);
  at::Tensor dense = at::conv3d(to_dense(x, B, {D, D, D}, {origin, origin, origin}), w, bias,
                                p.stride, (p.kernel - 1) / 2);
  EXPECT_LT(rel_error(y.features(), dense_at_sites(dense, y, origin, p.stride)),
            tolerance(p.dtype));
  // output set: the dense reference's active sites (stride 1: the input sites themselves)
  EXPECT_TRUE(output_sites(y, origin, p.stride).equal(dense_active_sites(x, B, D, origin, p.stride)));
  // and the floored input coordinates, unique, in increasing (batch, x, y, z) order
  if (p.stride > 1) {
    at::Tensor floored = at::div(x.coordinates().slice(1, 1), p.stride, "floor") * p.stride;
    SparseTensor rebuilt = quantize(at::cat({x.coordinates().slice(1, 0, 1), floored}, 1),
                                    at::zeros({x.size(), 1}), Quantization::kFirst, p.stride);
    const at::Tensor c = rebuilt.coordinates().to(at::kLong);
    const at::Tensor key = ((c.select(1, 0) * 1024 + c.select(1, 1) + 512) * 1024 + c.select(1, 2) + 512) * 1024 + c.select(1, 3) + 512;
    EXPECT_TRUE(rebuilt.coordinates().index_select(0, std::get<1>(key.sort())).equal(y.coordinates()));
  }
}

// One output channel (the occupancy and distance heads run a kernel of their own): against dense
// conv3d for input widths below, at and above one vector (channel tails of every target), with
// the gradients of both inputs against the dense ones.
TEST_P(SparseConv, OneOutputChannelMatchesDenseConv3d) {
  const ConvCase p = GetParam();
  const int64_t G = 8, D = G + 4, origin = -4, B = 2;
  for (int64_t c_in : {3, 16, 21}) {
    SparseTensor x = random_sparse(B, G, 0.4, c_in, p.dtype, origin);
    const at::Tensor f = x.features().clone().requires_grad_(true);
    const at::Tensor w = at::randn({1, c_in, p.kernel, p.kernel, p.kernel}, opts(p.dtype)).requires_grad_(true);
    SparseTensor y = conv3d(x.with_features(f), weight_from_dense(w), {},
                            ConvOptions(p.kernel).stride(p.stride).algorithm(p.algorithm).backend(p.backend.backend));
    ASSERT_EQ(y.channels(), 1);
    const at::Tensor fd = x.features().clone().requires_grad_(true);
    const at::Tensor dense = at::conv3d(to_dense(x.with_features(fd), B, {D, D, D}, {origin, origin, origin}), w.detach(),
                                        {}, p.stride, (p.kernel - 1) / 2);
    const at::Tensor ref = dense_at_sites(dense, y, origin, p.stride);
    EXPECT_LT(rel_error(y.features(), ref), tolerance(p.dtype)) << "c_in " << c_in;
    const at::Tensor probe = at::randn_like(ref);
    (y.features() * probe).sum().backward();
    (ref * probe).sum().backward();
    EXPECT_LT(rel_error(f.grad(), fd.grad()), tolerance(p.dtype)) << "c_in " << c_in;
  }
}

INSTANTIATE_TEST_SUITE_P(KernelsStrides, SparseConv,
                         ::testing::ValuesIn(conv_cases({1, 2, 3, 5}, {1, 2})), case_name);

class SparseConvTranspose : public ConvCaseTest {};

// Transposed conv from a stride-2 set back onto the finer set it came from.
TEST_P(SparseConvTranspose, OntoParentMatchesDense) {
  const ConvCase p = GetParam();
  const int64_t G = 10, origin = -6, B = 2, k = p.kernel, pad = (k - 1) / 2;
  SparseTensor x = random_sparse(B, G, 0.3, 3, p.dtype, origin);
  SparseTensor coarse = max_pool3d(x, 2, 2);  // any stride-2 op: its set's parent is x's set
  at::Tensor w = at::randn({3, 4, k, k, k}, opts(p.dtype));
  SparseTensor y = conv_transpose3d(coarse, weight_from_dense_transposed(w), {},
                                    ConvOptions(k).stride(2).algorithm(p.algorithm).backend(p.backend.backend));
  EXPECT_EQ(y.coordinate_set()->id, x.coordinate_set()->id);
  const int64_t n = G / 2 + 1;
  at::Tensor dense = at::conv_transpose3d(
      to_dense(coarse, B, {n, n, n}, {origin, origin, origin}), w, {}, 2, 0);
  EXPECT_LT(rel_error(y.features(), dense_at_sites(dense, y, origin, 1, pad)), tolerance(p.dtype));
}

// Generative: the output set is the whole support of dense conv_transpose3d, values equal
// everywhere on the densified grid.
TEST_P(SparseConvTranspose, GenerativeEqualsDenseEverywhere) {
  const ConvCase p = GetParam();
  const int64_t n = 5, B = 2, k = p.kernel, pad = (k - 1) / 2;
  SparseTensor x = random_sparse(B, n, 0.15, 3, p.dtype, 0, 2);
  at::Tensor w = at::randn({3, 2, k, k, k}, opts(p.dtype));
  at::Tensor bias = at::randn({2}, opts(p.dtype));
  SparseTensor y = generative_conv_transpose3d(x, weight_from_dense_transposed(w), bias,
                                               ConvOptions(k).stride(2).algorithm(p.algorithm).backend(p.backend.backend));
  EXPECT_EQ(y.stride(), 1);
  at::Tensor dense =
      at::conv_transpose3d(to_dense(x, B, {n, n, n}), w, {}, 2, 0);  // full support
  const int64_t m = dense.size(2);
  at::Tensor support = (dense.abs().sum(1) > 0);
  EXPECT_EQ(support.sum().item<int64_t>(), y.size());
  at::Tensor ours = to_dense(y.with_features(y.features() - bias), B, {m, m, m}, {-pad, -pad, -pad});
  EXPECT_LT(rel_error(ours, dense), tolerance(p.dtype));
}

INSTANTIATE_TEST_SUITE_P(Kernels, SparseConvTranspose,
                         ::testing::ValuesIn(conv_cases({2, 3, 4}, {2})), case_name);

class SparseOps : public ::testing::Test {
 protected:
  void SetUp() override { at::manual_seed(0); }
};

// The strided and generated sets against a brute-force std::set of every candidate: unique and
// in increasing (batch, x, y, z) order, on a compact set (the bitmap path) and on voxels too far
// apart for a bitmap (the hashing path), negative coordinates included.
TEST_F(SparseOps, DownsampledAndExpandedSetsAreTheSortedUniqueCandidates) {
  auto rows = [](const at::Tensor& c) {
    std::vector<std::array<int32_t, 4>> out(static_cast<size_t>(c.size(0)));
    const int32_t* p = c.data_ptr<int32_t>();
    for (size_t i = 0; i < out.size(); ++i) out[i] = {p[4 * i], p[4 * i + 1], p[4 * i + 2], p[4 * i + 3]};
    return out;
  };
  auto floor_to = [](int32_t v, int32_t s) { return (v >= 0 ? v / s : -((-v + s - 1) / s)) * s; };
  SparseTensor compact = random_sparse(3, 9, 0.2, 1, at::kFloat, -8, 2);
  at::Tensor far_coords = at::tensor(std::vector<int32_t>{0, -30000, 4, 6, 0, 30000, -2, 8, 2, 0, 0, 0, 2, 2, 0, 0}, at::kInt).view({4, 4});
  SparseTensor far = SparseTensor::from_coordinates(far_coords, at::zeros({4, 1}), 2);
  for (const SparseTensor* x : {&compact, &far}) {
    const auto in = rows(x->coordinates().contiguous());
    std::set<std::array<int32_t, 4>> down, grown;
    for (const auto& c : in) {
      down.insert({c[0], floor_to(c[1], 4), floor_to(c[2], 4), floor_to(c[3], 4)});
      for (int dx = -1; dx <= 2; ++dx)
        for (int dy = -1; dy <= 2; ++dy)
          for (int dz = -1; dz <= 2; ++dz) grown.insert({c[0], c[1] + dx, c[2] + dy, c[3] + dz});
    }
    const auto d = rows(downsample_coordinates(*x->coordinate_set(), 2)->coords);
    const auto g = rows(expand_coordinates(*x->coordinate_set(), 4, 2)->coords);
    using Rows = std::vector<std::array<int32_t, 4>>;
    EXPECT_EQ(d, Rows(down.begin(), down.end()));
    EXPECT_EQ(g, Rows(grown.begin(), grown.end()));
  }
}

// Growing inside a region equals growing everywhere and pruning to the region: the same sites
// in the same order, the same values and the same gradients (bitmap and hashing paths).
TEST_F(SparseOps, GenerativeInRegionEqualsGenerativeThenPruned) {
  SparseTensor compact = random_sparse(2, 6, 0.25, 3, at::kDouble, 0, 2);
  at::Tensor far_coords = at::tensor(std::vector<int32_t>{0, -30000, 4, 6, 1, 30000, -2, 8, 1, 0, 0, 0}, at::kInt).view({3, 4});
  SparseTensor far = SparseTensor::from_coordinates(far_coords, at::randn({3, 3}, at::kDouble), 2);
  for (const SparseTensor* x : {&compact, &far}) {
    // Region cells at stride 1: a random half of a 14^3 box per batch item (the far voxels'
    // children mostly outside it).
    const at::Tensor region = at::rand({2, 14, 14, 14}) < 0.5;
    const at::Tensor w = at::randn({64, 3, 2}, at::kDouble);
    const at::Tensor w1 = w.clone().requires_grad_(true), w2 = w.clone().requires_grad_(true);
    const at::Tensor f1 = x->features().clone().requires_grad_(true), f2 = x->features().clone().requires_grad_(true);
    SparseTensor all = generative_conv_transpose3d(x->with_features(f1), w1, {}, ConvOptions(4).stride(2));
    const at::Tensor c = all.coordinates().to(at::kLong);
    const at::Tensor in_box = (c.slice(1, 1) >= 0).all(1) & (c.slice(1, 1) < 14).all(1);
    const at::Tensor cell = ((c.select(1, 0) * 14 + c.select(1, 1).clamp(0, 13)) * 14 + c.select(1, 2).clamp(0, 13)) * 14 +
                            c.select(1, 3).clamp(0, 13);
    SparseTensor pruned = prune(all, in_box & region.reshape({-1}).index_select(0, cell));
    SparseTensor inside = generative_conv_transpose3d(x->with_features(f2), w2, {}, ConvOptions(4).stride(2), region);
    ASSERT_TRUE(inside.coordinates().equal(pruned.coordinates()));
    EXPECT_TRUE(inside.features().allclose(pruned.features()));
    const at::Tensor probe = at::randn_like(pruned.features());
    (pruned.features() * probe).sum().backward();
    (inside.features() * probe).sum().backward();
    EXPECT_TRUE(w2.grad().allclose(w1.grad()));
    EXPECT_TRUE(f2.grad().allclose(f1.grad()));
  }
  EXPECT_THROW(generative_conv_transpose3d(compact, at::randn({64, 3, 2}, at::kDouble), {}, ConvOptions(4).stride(2),
                                           at::ones({2, 4, 4}, at::kBool)),
               c10::Error);  // not a [B, X, Y, Z] volume
}

TEST_F(SparseOps, GeneratedChildrenWithoutParent) {
  at::Tensor c = at::tensor({0, 2, 4, -2, 1, 0, 0, 0}, at::kInt).view({2, 4});
  SparseTensor x = SparseTensor::from_coordinates(c, at::randn({2, 3}, at::kDouble), 2);
  at::Tensor w = at::randn({3, 2, 2, 2, 2}, at::kDouble);
  SparseTensor y = conv_transpose3d(x, weight_from_dense_transposed(w), {}, ConvOptions(2).stride(2));
  ASSERT_EQ(y.size(), 16);
  // child (c + e) of voxel c gets x[c] . w[:, :, e]
  auto [f, found] = features_at(y, at::tensor({0, 3, 4, -1, 1, 1, 1, 1}, at::kInt).view({2, 4}));
  EXPECT_TRUE(found.all().item<bool>());
  EXPECT_TRUE(f[0].allclose(x.features()[0].matmul(w.select(2, 1).select(2, 0).select(2, 1))));
  EXPECT_TRUE(f[1].allclose(x.features()[1].matmul(w.select(2, 1).select(2, 1).select(2, 1))));
}

TEST_F(SparseOps, MaxAndAvgPoolMatchDense) {
  for (int64_t k : {2, 3})
    for (int64_t s : {1, 2}) {
      const int64_t G = 8, D = G + 4, B = 2, origin = -2, pad = (k - 1) / 2;
      SparseTensor x = random_sparse(B, G, 0.3, 4, at::kDouble, origin);
      SparseTensor mx = max_pool3d(x, k, s);
      at::Tensor dense_max = at::max_pool3d(to_dense(x, B, {D, D, D}, {origin, origin, origin},
                                                     -INFINITY),
                                            k, s, pad);
      EXPECT_LT(rel_error(mx.features(), dense_at_sites(dense_max, mx, origin, s)), 1e-12)
          << k << " " << s;
      const at::Tensor sites = dense_active_sites(x, B, D, origin, s);
      EXPECT_GT(sites.size(0), 0);
      EXPECT_TRUE(output_sites(mx, origin, s).equal(sites)) << k << " " << s;
      SparseTensor av = avg_pool3d(x, k, s);
      at::Tensor sum = at::avg_pool3d(to_dense(x, B, {D, D, D}, {origin, origin, origin}), k, s,
                                      pad, false, true);
      at::Tensor ones = to_dense(x.with_features(at::ones({x.size(), 1}, at::kDouble)), B,
                                 {D, D, D}, {origin, origin, origin});
      at::Tensor cnt = at::avg_pool3d(ones, k, s, pad, false, true);
      EXPECT_LT(rel_error(av.features(), dense_at_sites(sum / cnt, av, origin, s)), 1e-12);
      EXPECT_TRUE(output_sites(av, origin, s).equal(sites)) << k << " " << s;
    }
}

TEST_F(SparseOps, PruneKeepsMaskedRows) {
  SparseTensor x = random_sparse(2, 6, 0.4, 2, at::kFloat);
  at::Tensor mask = x.features().select(1, 0) > 0;
  SparseTensor y = prune(x, mask);
  EXPECT_EQ(y.size(), mask.sum().item<int64_t>());
  EXPECT_TRUE(y.coordinates().equal(x.coordinates().index({mask})));
  EXPECT_TRUE(y.features().equal(x.features().index({mask})));
  EXPECT_EQ(y.coordinate_set()->hash().find(0, 1000, 0, 0), -1);
  // a conv on the pruned tensor only sees the kept voxels
  at::Tensor w = at::randn({27, 2, 3});
  SparseTensor z = conv3d(y, w, {}, ConvOptions(3));
  at::Tensor dense = at::conv3d(to_dense(y, 2, {6, 6, 6}), w.permute({2, 1, 0}).reshape({3, 2, 3, 3, 3}), {}, 1, 1);
  EXPECT_LT(rel_error(z.features(), dense_at_sites(dense, z, 0, 1)), 1e-4);
}

TEST_F(SparseOps, UnionConcatenationHandCase) {
  SparseTensor a = SparseTensor::from_coordinates(at::tensor({0, 0, 0, 0, 1, 2, 2, 2}, at::kInt).view({2, 4}),
                                                  at::tensor({1.f, 10.f}).view({2, 1}));
  SparseTensor b = SparseTensor::from_coordinates(
      at::tensor({0, 1, 0, 0, 0, 0, 0, 0}, at::kInt).view({2, 4}),
      at::tensor({3.f, 30.f, 2.f, 20.f}).view({2, 2}), 1, a.manager());
  SparseTensor u = cat(a, b);
  ASSERT_EQ(u.size(), 3);
  EXPECT_TRUE(u.coordinates().equal(
      at::tensor({0, 0, 0, 0, 1, 2, 2, 2, 0, 1, 0, 0}, at::kInt).view({3, 4})));
  EXPECT_TRUE(u.features().equal(
      at::tensor({1.f, 2.f, 20.f, 10.f, 0.f, 0.f, 0.f, 3.f, 30.f}).view({3, 3})));
  SparseTensor s = add(a, b.with_features(b.features().slice(1, 0, 1)));
  EXPECT_TRUE(s.features().view({-1}).equal(at::tensor({3.f, 10.f, 3.f})));
  // same set: plain concatenation; gradients flow to both sides
  at::Tensor fa = at::randn({2, 1}).requires_grad_(true);
  at::Tensor fb = at::randn({2, 2}).requires_grad_(true);
  cat(a.with_features(fa), b.with_features(fb)).features().sum().backward();
  EXPECT_TRUE(fa.grad().equal(at::ones({2, 1})));
  EXPECT_TRUE(fb.grad().equal(at::ones({2, 2})));
}

TEST_F(SparseOps, InstanceNormPerBatchItem) {
  SparseTensor x = random_sparse(3, 6, 0.3, 4, at::kDouble);
  at::Tensor g = at::randn({4}, at::kDouble), b = at::randn({4}, at::kDouble);
  SparseTensor y = instance_norm(x, g, b, 1e-5);
  at::Tensor batch = x.coordinates().select(1, 0);
  for (int i = 0; i < 3; ++i) {
    at::Tensor rows = x.features().index({batch == i});
    at::Tensor ref = (rows - rows.mean(0)) / at::sqrt(rows.var(0, false) + 1e-5) * g + b;
    EXPECT_LT(rel_error(y.features().index({batch == i}), ref), 1e-12);
  }
  // one batch item: the same as batch norm in training mode
  SparseTensor one = random_sparse(1, 6, 0.3, 4, at::kDouble);
  SparseTensor bn = batch_norm(one, g, b, {}, {}, true);
  EXPECT_LT(rel_error(instance_norm(one, g, b).features(), bn.features()), 1e-12);
  EXPECT_TRUE(relu(x).features().equal(at::relu(x.features())));
  EXPECT_TRUE(leaky_relu(x, 0.2).features().equal(at::leaky_relu(x.features(), 0.2)));
}

// The inference path (no gradient, one batch item): statistics in one pass over fixed row blocks
// and one pass of norm + residual + ReLU, against the definition computed in double.
TEST_F(SparseOps, InstanceNormReluAtInferenceMatchesTheDefinition) {
  // ~5.6k rows: several statistics blocks and a partial last one; 7 channels: no whole vector.
  SparseTensor x = random_sparse(1, 20, 0.7, 7, at::kFloat);
  x = x.with_features(x.features() * 3 + 5);  // a mean far from zero
  const at::Tensor g = at::randn({7}), b = at::randn({7}), res = at::randn({x.size(), 7});
  auto reference = [&](const at::Tensor& f, bool with_res, bool relu) {
    const at::Tensor d = f.to(at::kDouble);
    at::Tensor y = (d - d.mean(0)) / at::sqrt(d.var(0, false) + 1e-5) * g.to(at::kDouble) + b.to(at::kDouble);
    if (with_res) y = y + res.to(at::kDouble);
    return relu ? at::relu(y) : y;
  };
  {
    at::NoGradGuard no_grad;
    EXPECT_LT(rel_error(instance_norm_relu(x, g, b, 1e-5, res).features().to(at::kDouble), reference(x.features(), true, true)), 1e-6);
    EXPECT_LT(rel_error(instance_norm_relu(x, g, b, 1e-5).features().to(at::kDouble), reference(x.features(), false, true)), 1e-6);
    EXPECT_LT(rel_error(instance_norm(x, g, b, 1e-5).features().to(at::kDouble), reference(x.features(), false, false)), 1e-6);
    // the same bytes for any number of threads
    const int threads = at::get_num_threads();
    at::set_num_threads(1);
    const at::Tensor one = instance_norm_relu(x, g, b, 1e-5, res).features();
    at::set_num_threads(2);
    const at::Tensor two = instance_norm_relu(x, g, b, 1e-5, res).features();
    at::set_num_threads(threads);
    EXPECT_TRUE(one.equal(two));
    EXPECT_THROW(instance_norm_relu(x, g, b, 1e-5, res.slice(0, 1)), c10::Error);
    // two batch items: per item, as the training path
    SparseTensor two_items = random_sparse(2, 12, 0.5, 7, at::kFloat);
    const at::Tensor batch = two_items.coordinates().select(1, 0);
    const at::Tensor y = instance_norm_relu(two_items, g, b, 1e-5).features();
    for (int i = 0; i < 2; ++i) {
      const at::Tensor rows = two_items.features().index({batch == i}).to(at::kDouble);
      const at::Tensor ref = at::relu((rows - rows.mean(0)) / at::sqrt(rows.var(0, false) + 1e-5) * g.to(at::kDouble) + b.to(at::kDouble));
      EXPECT_LT(rel_error(y.index({batch == i}).to(at::kDouble), ref), 1e-6);
    }
  }
  // with a gradient to record: the composition of ATen ops, the same values, gradients flow
  const at::Tensor f = x.features().clone().requires_grad_(true);
  const at::Tensor y = instance_norm_relu(x.with_features(f), g, b, 1e-5, res).features();
  EXPECT_TRUE(y.requires_grad());
  EXPECT_LT(rel_error(y.detach().to(at::kDouble), reference(x.features(), true, true)), 1e-6);
  y.sum().backward();
  EXPECT_TRUE(f.grad().defined());
}

TEST_F(SparseOps, KernelMapsAreCached) {
  SparseTensor x = random_sparse(1, 8, 0.3, 2, at::kFloat);
  at::Tensor w = at::randn({27, 2, 2});
  SparseTensor y = conv3d(x, w, {}, ConvOptions(3));
  conv3d(y, w, {}, ConvOptions(3));
  EXPECT_EQ(x.manager()->cached_kernel_maps(), 1);
  SparseTensor d1 = conv3d(x, w, {}, ConvOptions(3).stride(2));
  SparseTensor d2 = conv3d(y, w, {}, ConvOptions(3).stride(2));
  EXPECT_EQ(d1.coordinate_set()->id, d2.coordinate_set()->id);
  EXPECT_EQ(x.manager()->cached_kernel_maps(), 2);
  EXPECT_GT(x.manager()->kernel_map_bytes(), 0);
}

TEST_F(SparseOps, RejectsMismatchedWeights) {
  SparseTensor x = random_sparse(1, 4, 0.5, 2, at::kFloat);
  try {
    conv3d(x, at::randn({27, 3, 2}), {}, ConvOptions(3));
    ADD_FAILURE() << "accepted";
  } catch (const c10::Error& e) {
    EXPECT_NE(std::string(e.what()).find("weight must be [27, 2, C_out], got [27, 3, 2]"),
              std::string::npos);
  }
  EXPECT_THROW(conv3d(x, at::randn({27, 2, 2}, at::kDouble), {}, ConvOptions(3)), c10::Error);
  EXPECT_THROW(conv_transpose3d(x, at::randn({27, 2, 2}), {}, ConvOptions(3).stride(2)),
               c10::Error);  // stride 2 does not divide tensor stride 1
}

TEST_F(SparseOps, PoolingAndNormGradientsMatchFiniteDifferences) {
  SparseTensor x = random_sparse(2, 5, 0.4, 2, at::kDouble);
  at::Tensor f = x.features().clone().requires_grad_(true);
  expect_gradient_matches(f, [&] { return max_pool3d(x.with_features(f), 3, 2).features(); });
  expect_gradient_matches(f, [&] { return avg_pool3d(x.with_features(f), 3, 1).features(); });
  expect_gradient_matches(f, [&] { return instance_norm(x.with_features(f)).features(); }, 1e-5);
}

// ---------------------------------------------------------------------------------------------

class SparseEdge : public ::testing::Test {
 protected:
  void SetUp() override { at::manual_seed(0); }
};

TEST_F(SparseEdge, EmptyTensor) {
  SparseTensor x = SparseTensor::from_coordinates(at::zeros({0, 4}, at::kInt),
                                                  at::zeros({0, 3}).requires_grad_(true));
  at::Tensor w = at::randn({27, 3, 2}).requires_grad_(true);
  SparseTensor y = conv3d(x, w, at::zeros({2}), ConvOptions(3).stride(2));
  EXPECT_EQ(y.size(), 0);
  EXPECT_EQ(y.channels(), 2);
  SparseTensor g = generative_conv_transpose3d(y, at::randn({64, 2, 2}), {}, ConvOptions(4).stride(2));
  EXPECT_EQ(g.size(), 0);
  EXPECT_EQ(max_pool3d(x, 2, 2).size(), 0);
  EXPECT_EQ(instance_norm(x).size(), 0);
  EXPECT_EQ(cat(x, x).channels(), 6);
  EXPECT_EQ(to_dense(x, 1, {2, 2, 2}).abs().sum().item<float>(), 0.f);
  y.features().sum().backward();
  EXPECT_TRUE(w.grad().equal(at::zeros_like(w)));
}

TEST_F(SparseEdge, OneVoxelAtTheCoordinateLimits) {
  at::Tensor c = at::tensor(std::vector<int32_t>{0, kMaxCoord, kMinCoord, 0}, at::kInt).view({1, 4});
  SparseTensor x = SparseTensor::from_coordinates(c, at::randn({1, 3}, at::kDouble));
  at::Tensor w = at::randn({27, 3, 2}, at::kDouble), b = at::randn({2}, at::kDouble);
  SparseTensor y = conv3d(x, w, b, ConvOptions(3));
  EXPECT_TRUE(y.features().allclose(x.features().mm(w[13]) + b));
  SparseTensor z = conv3d(x, w, b, ConvOptions(3).stride(2));
  EXPECT_TRUE(z.coordinates().equal(at::tensor(std::vector<int32_t>{0, kMaxCoord - 1, kMinCoord, 0}, at::kInt).view({1, 4})));
  // the voxel at odd x + 32767 sits at offset +1 of its coarse voxel: kernel index (2, 1, 1)
  EXPECT_TRUE(z.features().allclose(x.features().mm(w[2 * 9 + 4]) + b));
  EXPECT_THROW(generative_conv_transpose3d(z, at::randn({64, 2, 1}, at::kDouble), {},
                                           ConvOptions(4).stride(2)),
               c10::Error);  // children would leave the coordinate range
}

TEST_F(SparseEdge, GridBorderMatchesZeroPadding) {
  // voxels on the faces and corners of an 8^3 grid: dense zero padding equals missing neighbours
  std::vector<int32_t> v;
  for (int x : {0, 7})
    for (int y : {0, 3, 7})
      for (int z : {0, 7}) v.insert(v.end(), {0, x, y, z});
  at::Tensor c = at::tensor(v, at::kInt).view({-1, 4});
  SparseTensor x = SparseTensor::from_coordinates(c, at::randn({c.size(0), 2}, at::kDouble));
  at::Tensor w = at::randn({3, 2, 5, 5, 5}, at::kDouble);
  SparseTensor y = conv3d(x, weight_from_dense(w), {}, ConvOptions(5));
  at::Tensor dense = at::conv3d(to_dense(x, 1, {8, 8, 8}), w, {}, 1, 2);
  EXPECT_LT(rel_error(y.features(), dense_at_sites(dense, y, 0, 1)), 1e-12);
}

// ---------------------------------------------------------------------------------------------

using AlgorithmCase = std::pair<ConvAlgorithm, Backend>;

class SparseGrad : public TestWithParam<AlgorithmCase> {
 protected:
  void SetUp() override { at::manual_seed(0); }

 private:
  TargetScope target_{GetParam().second.target};
};

TEST_P(SparseGrad, ConvolutionsMatchFiniteDifferences) {
  const ConvAlgorithm algo = GetParam().first;
  const ConvBackend backend = GetParam().second.backend;
  SparseTensor x = random_sparse(2, 4, 0.35, 2, at::kDouble);
  at::Tensor f = x.features().clone().requires_grad_(true);
  struct Layer {
    int64_t k, s;
    int kind;  // 0 conv, 1 transposed onto parent, 2 generative
  };
  for (Layer l : {Layer{3, 1, 0}, Layer{3, 2, 0}, Layer{2, 2, 1}, Layer{4, 2, 2}}) {
    SCOPED_TRACE(std::to_string(l.k) + "/" + std::to_string(l.s) + "/" + std::to_string(l.kind));
    const int64_t K = l.k * l.k * l.k;
    at::Tensor w = at::randn({K, 2, 3}, at::kDouble).requires_grad_(true);
    SparseTensor coarse = max_pool3d(x, 2, 2);
    at::Tensor fc = coarse.features().detach().clone().requires_grad_(true);
    auto run = [&](const at::Tensor& feat) {
      const ConvOptions o = ConvOptions(l.k).stride(l.s).algorithm(algo).backend(backend);
      if (l.kind == 0) return conv3d(x.with_features(feat), w, {}, o).features();
      if (l.kind == 1) return conv_transpose3d(coarse.with_features(feat), w, {}, o).features();
      return generative_conv_transpose3d(coarse.with_features(feat), w, {}, o).features();
    };
    at::Tensor& input = l.kind == 0 ? f : fc;
    expect_gradient_matches(input, [&] { return run(input); });
    expect_gradient_matches(w, [&] { return run(input); });
  }
}

std::vector<AlgorithmCase> algorithm_cases() {
  std::vector<AlgorithmCase> out;
  for (auto a : kAlgorithms)
    for (const Backend& b : backends()) out.push_back({a, b});
  return out;
}

INSTANTIATE_TEST_SUITE_P(Algorithms, SparseGrad, ::testing::ValuesIn(algorithm_cases()),
                         [](const ::testing::TestParamInfo<AlgorithmCase>& i) {
                           return algorithm_name(i.param.first, i.param.second);
                         });


// ---------------------------------------------------------------------------------------------
// The feature kernels over channel counts that exercise every tile shape (several column blocks,
// partial vectors, channel tails of the weight-gradient tiles), forward and both gradients,
// against dense conv3d and its autograd on the densified grid.

class SparseConvChannels : public ConvCaseTest {};

TEST_P(SparseConvChannels, ForwardAndGradientsMatchDense) {
  const ConvCase p = GetParam();
  const int64_t G = 7, D = G + 2, origin = -2, B = 2, k = p.kernel, pad = (k - 1) / 2;
  struct Channels {
    int64_t in, out;
  };
  for (Channels ch : {Channels{1, 1}, Channels{13, 17}, Channels{40, 33}, Channels{16, 70},
                      Channels{9, 130}, Channels{32, 32}}) {
    SCOPED_TRACE(std::to_string(ch.in) + " -> " + std::to_string(ch.out));
    SparseTensor x = random_sparse(B, G, 0.35, ch.in, p.dtype, origin);
    at::Tensor f = x.features().clone().requires_grad_(true);
    at::Tensor w = at::randn({ch.out, ch.in, k, k, k}, opts(p.dtype)).requires_grad_(true);
    at::Tensor bias = at::randn({ch.out}, opts(p.dtype)).requires_grad_(true);
    const ConvOptions o = ConvOptions(k).stride(p.stride).algorithm(p.algorithm).backend(p.backend.backend);
    SparseTensor y = conv3d(x.with_features(f), weight_from_dense(w), bias, o);
    at::Tensor dense = at::conv3d(to_dense(x.with_features(f), B, {D, D, D}, {origin, origin, origin}),
                                  w, bias, p.stride, pad);
    at::Tensor ref = dense_at_sites(dense, y, origin, p.stride);
    EXPECT_TRUE(output_sites(y, origin, p.stride).equal(dense_active_sites(x, B, D, origin, p.stride)));
    EXPECT_LT(rel_error(y.features(), ref), tolerance(p.dtype));
    at::Tensor r = at::randn(ref.sizes(), opts(p.dtype));
    const auto ours = torch::autograd::grad({(y.features() * r).sum()}, {f, w, bias});
    const auto theirs = torch::autograd::grad({(ref * r).sum()}, {f, w, bias});
    EXPECT_LT(rel_error(ours[0], theirs[0]), tolerance(p.dtype)) << "input gradient";
    EXPECT_LT(rel_error(ours[1], theirs[1]), tolerance(p.dtype)) << "weight gradient";
    EXPECT_LT(rel_error(ours[2], theirs[2]), tolerance(p.dtype)) << "bias gradient";
  }
}

INSTANTIATE_TEST_SUITE_P(Tiles, SparseConvChannels, ::testing::ValuesIn(conv_cases({3}, {1, 2})),
                         case_name);

// All backends, SIMD targets and formulations give the same values (up to summation order) on
// one map, and the same values again when run twice (the weight gradient's per-thread partial
// sums). The BLAS cases run on every machine, the SIMD ones on every target it has.
TEST_F(SparseOps, BackendsAgreeAndRepeat) {
  SparseTensor x = random_sparse(2, 10, 0.4, 24, at::kFloat);
  at::Tensor w = at::randn({27, 24, 40}) * 0.2;
  KernelMapPtr map = x.manager()->kernel_map(x.coordinate_set(), x.coordinate_set(), 3, false);
  auto run = [&](ConvAlgorithm a, const Backend& b) {
    TargetScope target(b.target);
    at::Tensor f = x.features().clone().requires_grad_(true);
    at::Tensor wg = w.clone().requires_grad_(true);
    at::Tensor y = conv_features(f, wg, map, a, b.backend);
    y.backward(at::ones_like(y));
    return std::vector<at::Tensor>{y.detach(), f.grad(), wg.grad()};
  };
  const auto ref = run(ConvAlgorithm::kPerOffset, Backend{ConvBackend::kBlas, ""});
  int runs = 0;
  for (auto a : kAlgorithms)
    for (const Backend& b : backends()) {
      SCOPED_TRACE(algorithm_name(a, b));
      const auto out = run(a, b);
      for (size_t i = 0; i < 3; ++i) EXPECT_LT(rel_error(out[i], ref[i]), 1e-5) << i;
      const auto again = run(a, b);
      for (size_t i = 0; i < 3; ++i) EXPECT_TRUE(again[i].equal(out[i])) << i;
      ++runs;
    }
  EXPECT_EQ(runs, 2 * static_cast<int>(simd_targets().size() + 1));
}

// A set's map onto itself with an odd kernel stores no reverse table (rev[k] = nbr[K-1-k]);
// other maps do. Both reverse rows invert the neighbour rows.
TEST_F(SparseOps, ReverseRowsInvertTheNeighbourRows) {
  SparseTensor x = random_sparse(2, 8, 0.3, 1, at::kFloat);
  auto check = [](const KernelMap& m) {
    for (int64_t k = 0; k < m.kernel_volume; ++k) {
      std::vector<int32_t> rev(static_cast<size_t>(m.n_in), -1);
      for (int64_t j = 0; j < m.n_out; ++j)
        if (m.neighbour_row(k)[j] >= 0) rev[m.neighbour_row(k)[j]] = static_cast<int32_t>(j);
      for (int64_t i = 0; i < m.n_in; ++i) ASSERT_EQ(m.reverse_row(k)[i], rev[i]) << k << " " << i;
    }
  };
  KernelMapPtr same = x.manager()->kernel_map(x.coordinate_set(), x.coordinate_set(), 3, false);
  EXPECT_TRUE(same->symmetric);
  EXPECT_FALSE(same->rev.defined());
  EXPECT_EQ(same->memory_bytes(), 27 * x.size() * 4);
  check(*same);
  CoordinateSetPtr coarse = x.manager()->downsample(x.coordinate_set(), 2);
  KernelMapPtr down = x.manager()->kernel_map(x.coordinate_set(), coarse, 3, false);
  EXPECT_FALSE(down->symmetric);
  EXPECT_TRUE(down->rev.defined());
  check(*down);
  KernelMapPtr up = x.manager()->kernel_map(coarse, x.coordinate_set(), 2, true);
  check(*up);
}

// ---------------------------------------------------------------------------------------------
// The SIMD targets: what the CPU runs is there (the suites above are parameterised over them, so
// a missing target would otherwise pass unnoticed), and set_simd_target switches the dispatch.

class SparseSimd : public ::testing::Test {
 protected:
  void SetUp() override { at::manual_seed(0); }
  void TearDown() override { set_simd_target(""); }
};

bool contains(const std::vector<std::string>& v, const std::string& s) {
  return std::find(v.begin(), v.end(), s) != v.end();
}

TEST_F(SparseSimd, TargetsAreWhatTheCpuRuns) {
  const std::vector<std::string> t = simd_targets();
  ASSERT_GE(t.size(), 1u);
  EXPECT_TRUE(t.back() == "scalar" || t.back() == "emu128") << t.back();
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
  __builtin_cpu_init();
  // Highway's AVX-512 target needs F, VL, DQ and BW; its AVX2 target also FMA, BMI2 and F16C.
  const bool avx512 = __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") &&
                      __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx512bw");
  const bool avx2 = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") &&
                    __builtin_cpu_supports("bmi2") && __builtin_cpu_supports("f16c");
  EXPECT_EQ(contains(t, "avx512"), avx512);
  EXPECT_EQ(contains(t, "avx2"), avx2);
  EXPECT_EQ(contains(t, "sse4"), static_cast<bool>(__builtin_cpu_supports("sse4.2")));
#elif defined(__aarch64__)
  EXPECT_TRUE(contains(t, "neon"));
#endif
  if (std::getenv("P3D_SIMD_TARGET") == nullptr) EXPECT_EQ(simd_target(), t.front());
}

TEST_F(SparseSimd, SetTargetSwitchesTheDispatch) {
  for (const std::string& name : simd_targets()) {
    set_simd_target(name);
    EXPECT_EQ(simd_target(), name);
  }
  std::string upper = simd_targets().front();
  std::transform(upper.begin(), upper.end(), upper.begin(), [](unsigned char c) { return std::toupper(c); });
  set_simd_target(upper);
  EXPECT_EQ(simd_target(), simd_targets().front());
  set_simd_target(simd_targets().back());
  set_simd_target("");
  EXPECT_EQ(simd_target(), simd_targets().front());
}

TEST_F(SparseSimd, UnknownTargetIsAnErrorAndChangesNothing) {
  const std::string fallback = simd_targets().back();
  set_simd_target(fallback);
  try {
    set_simd_target("avx9");
    ADD_FAILURE() << "accepted";
  } catch (const c10::Error& e) {
    const std::string what = e.what_without_backtrace();
    EXPECT_NE(what.find("set_simd_target 'avx9' is not a SIMD target"), std::string::npos) << what;
    EXPECT_NE(what.find(fallback), std::string::npos) << what;
  }
  EXPECT_EQ(simd_target(), fallback);
}

// The bfloat16 inference path: on a CPU with AVX512_BF16 it equals the float kernel applied to
// the bf16-rounded features and weights (the products are exact in float; only the summation
// order and VDPBF16PS's intermediate rounding differ), for odd and even input widths and output
// widths with partial vectors and several column blocks; while a gradient is recorded, or on
// the AVX2 target, or on a CPU without the instructions, the guard changes no bit.
TEST_F(SparseSimd, Bf16InferenceEqualsTheFloatKernelOnRoundedInputs) {
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
  __builtin_cpu_init();
  const bool cpu_bf16 = __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
                        __builtin_cpu_supports("avx512bf16");
#else
  const bool cpu_bf16 = false;
#endif
  EXPECT_EQ(bf16_inference_available(), cpu_bf16 && simd_targets().front().rfind("avx512", 0) == 0);
  if (contains(simd_targets(), "avx2")) {
    set_simd_target("avx2");
    EXPECT_FALSE(bf16_inference_available());
    set_simd_target("");
  }
  EXPECT_FALSE(bf16_inference_requested());
  {
    Bf16InferenceGuard on;
    EXPECT_TRUE(bf16_inference_requested());
    {
      Bf16InferenceGuard off(false);
      EXPECT_FALSE(bf16_inference_requested());
    }
    EXPECT_TRUE(bf16_inference_requested());
  }
  EXPECT_FALSE(bf16_inference_requested());

  const auto round_bf16 = [](const at::Tensor& t) { return t.to(at::kBFloat16).to(at::kFloat); };
  const ConvOptions options = ConvOptions(3).algorithm(ConvAlgorithm::kFused).backend(ConvBackend::kSimd);
  for (int64_t c_in : {5, 16, 64}) {
    for (int64_t c_out : {4, 16, 20, 64, 70}) {
      SCOPED_TRACE("c_in " + std::to_string(c_in) + " c_out " + std::to_string(c_out));
      SparseTensor x = random_sparse(2, 10, 0.35, c_in, at::kFloat, -5);
      const at::Tensor w = at::randn({27, c_in, c_out});
      at::NoGradGuard no_grad;
      const SparseTensor exact = conv3d(x, w, {}, options);
      const SparseTensor rounded = conv3d(x.with_features(round_bf16(x.features())), round_bf16(w), {}, options);
      SparseTensor reduced;
      {
        Bf16InferenceGuard bf16;
        reduced = conv3d(x, w, {}, options);
      }
      ASSERT_TRUE(reduced.coordinates().equal(exact.coordinates()));
      if (bf16_inference_available()) {
        EXPECT_LT(rel_error(reduced.features(), rounded.features()), 1e-5);
        // bf16 rounding itself: ~3 significant digits per product, well below 1e-2 of the scale.
        EXPECT_LT(rel_error(reduced.features(), exact.features()), 1e-2);
        EXPECT_GT(rel_error(reduced.features(), exact.features()), 0.0);
      } else {
        EXPECT_TRUE(reduced.features().equal(exact.features()));
      }
    }
  }
  // A recorded gradient keeps the float kernel, bit for bit, inside the guard.
  SparseTensor x = random_sparse(1, 10, 0.35, 16, at::kFloat, -5);
  const at::Tensor w = at::randn({27, 16, 32}).requires_grad_();
  const at::Tensor exact = conv3d(x, w, {}, options).features();
  Bf16InferenceGuard bf16;
  const at::Tensor trained = conv3d(x, w, {}, options).features();
  EXPECT_TRUE(trained.requires_grad());
  EXPECT_TRUE(trained.equal(exact));
}

// Kernel maps against direct hash lookups, on unsorted sets with several batch items and
// coordinates at both ends of the range (where packed keys must not carry between fields).
TEST_F(SparseOps, KernelMapsMatchHashLookups) {
  std::vector<at::Tensor> parts;
  for (int64_t corner : {kMinCoord, int64_t{-3}, kMaxCoord - 5}) {
    at::Tensor c = (at::rand({2, 6, 6, 6}) < 0.4).nonzero();
    c.slice(1, 1).add_(corner);
    parts.push_back(c);
  }
  at::Tensor coords = at::cat(parts, 0);
  coords = coords.index_select(0, at::randperm(coords.size(0)));  // not in scan order
  SparseTensor x = SparseTensor::from_coordinates(coords, at::zeros({coords.size(0), 1}));
  const CoordinateSet& in = *x.coordinate_set();
  auto expect_map = [&](const CoordinateSet& from, const CoordinateSet& to, int64_t k, int64_t step, int sign) {
    KernelMapPtr m = build_kernel_map(from, to, k, step, sign);
    const auto offsets = kernel_offsets(k);
    const int32_t* oc = to.coords.data_ptr<int32_t>();
    int64_t found = 0;
    for (size_t o = 0; o < offsets.size(); ++o)
      for (int64_t j = 0; j < to.size(); ++j) {
        const int32_t* c = oc + 4 * j;
        const int32_t want = from.hash().find(c[0], c[1] + sign * offsets[o][0] * step,
                                            c[2] + sign * offsets[o][1] * step, c[3] + sign * offsets[o][2] * step);
        ASSERT_EQ(m->neighbour_row(static_cast<int64_t>(o))[j], want) << "offset " << o << " row " << j;
        found += want >= 0;
      }
    EXPECT_EQ(m->pairs(), found);
    EXPECT_GT(found, 0);
  };
  expect_map(in, in, 3, 1, 1);
  expect_map(in, in, 2, 1, 1);
  expect_map(in, in, 5, 1, -1);
  CoordinateSetPtr coarse = downsample_coordinates(in, 2);
  expect_map(in, *coarse, 3, 1, 1);
  expect_map(*coarse, in, 4, 1, -1);
}

}  // namespace
}  // namespace p3d::sparse
