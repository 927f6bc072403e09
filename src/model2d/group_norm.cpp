// SPDX-License-Identifier: MIT
#include "model2d/group_norm.h"

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <torch/csrc/autograd/custom_function.h>

#include <algorithm>
#include <cmath>
#include <vector>

namespace p3d::model2d {

namespace {

/// Elements per block of the per-channel sums: blocks of this fixed size are summed in parallel
/// and then in order, so that the statistics do not depend on the number of threads.
constexpr int64_t kBlockElements = 16384;

struct Blocks {
  int64_t pixels_per_block, per_sample;
  Blocks(int64_t P, int64_t C)
      : pixels_per_block(std::max<int64_t>(1, kBlockElements / C)), per_sample((P + pixels_per_block - 1) / pixels_per_block) {}
};

/// Per sample n and channel c over the P pixels of a channels-last [N, P, C] array:
/// s1[n, c] = sum_p a and s2[n, c] = sum_p a * b, in double.
template <typename T>
void channel_sums(const T* a, const T* b, int64_t N, int64_t P, int64_t C, std::vector<double>& s1,
                  std::vector<double>& s2) {
  const Blocks blk(P, C);
  const int64_t tasks = N * blk.per_sample;
  std::vector<double> part1(static_cast<size_t>(tasks * C), 0.0), part2(static_cast<size_t>(tasks * C), 0.0);
  at::parallel_for(0, tasks, 1, [&](int64_t begin, int64_t end) {
    for (int64_t t = begin; t < end; ++t) {
      const int64_t n = t / blk.per_sample, p0 = (t % blk.per_sample) * blk.pixels_per_block;
      const int64_t p1 = std::min(P, p0 + blk.pixels_per_block);
      double* q1 = part1.data() + t * C;
      double* q2 = part2.data() + t * C;
      const T* pa = a + (n * P + p0) * C;
      const T* pb = b + (n * P + p0) * C;
      for (int64_t p = p0; p < p1; ++p, pa += C, pb += C)
        for (int64_t c = 0; c < C; ++c) {
          const double va = static_cast<double>(pa[c]);
          q1[c] += va;
          q2[c] += va * static_cast<double>(pb[c]);
        }
    }
  });
  s1.assign(static_cast<size_t>(N * C), 0.0);
  s2.assign(static_cast<size_t>(N * C), 0.0);
  for (int64_t t = 0; t < tasks; ++t) {
    const int64_t n = t / blk.per_sample;
    for (int64_t c = 0; c < C; ++c) {
      s1[n * C + c] += part1[t * C + c];
      s2[n * C + c] += part2[t * C + c];
    }
  }
}

/// out[n, p, c] = u[n, c] * a[n, p, c] + v[n, c] * b[n, p, c] + w[n, c] (b, v may be null).
template <typename T>
void affine_pass(const T* a, const T* b, T* out, const std::vector<T>& u, const std::vector<T>* v,
                 const std::vector<T>& w, int64_t N, int64_t P, int64_t C) {
  const Blocks blk(P, C);
  at::parallel_for(0, N * blk.per_sample, 1, [&](int64_t begin, int64_t end) {
    for (int64_t t = begin; t < end; ++t) {
      const int64_t n = t / blk.per_sample, p0 = (t % blk.per_sample) * blk.pixels_per_block;
      const int64_t p1 = std::min(P, p0 + blk.pixels_per_block);
      const T* un = u.data() + n * C;
      const T* wn = w.data() + n * C;
      const int64_t off = (n * P + p0) * C, count = (p1 - p0) * C;
      if (v) {
        const T* vn = v->data() + n * C;
        for (int64_t i = 0; i < count; i += C)
          for (int64_t c = 0; c < C; ++c) out[off + i + c] = un[c] * a[off + i + c] + vn[c] * b[off + i + c] + wn[c];
      } else {
        for (int64_t i = 0; i < count; i += C)
          for (int64_t c = 0; c < C; ++c) out[off + i + c] = un[c] * a[off + i + c] + wn[c];
      }
    }
  });
}

struct Shape {
  int64_t N, C, P, G, D;
  Shape(const torch::Tensor& x, int64_t groups)
      : N(x.size(0)), C(x.size(1)), P(x.size(2) * x.size(3)), G(groups), D(x.size(1) / groups) {}
};

class GroupNormFunction : public torch::autograd::Function<GroupNormFunction> {
 public:
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& input,
                               const torch::Tensor& weight, const torch::Tensor& bias, int64_t groups, double eps) {
    const torch::Tensor x = input.contiguous(at::MemoryFormat::ChannelsLast);
    const Shape s(x, groups);
    torch::Tensor y = torch::empty_like(x, at::MemoryFormat::ChannelsLast);
    torch::Tensor mean = torch::empty({s.N, s.G}, torch::kDouble), rstd = torch::empty({s.N, s.G}, torch::kDouble);
    AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "group_norm_forward", [&] {
      const scalar_t* xp = x.data_ptr<scalar_t>();
      std::vector<double> sum, sum_sq;
      channel_sums(xp, xp, s.N, s.P, s.C, sum, sum_sq);
      const torch::Tensor wc = weight.contiguous(), bc = bias.contiguous();
      const scalar_t* gamma = wc.data_ptr<scalar_t>();
      const scalar_t* beta = bc.data_ptr<scalar_t>();
      double* mp = mean.data_ptr<double>();
      double* rp = rstd.data_ptr<double>();
      std::vector<scalar_t> scale(static_cast<size_t>(s.N * s.C)), shift(static_cast<size_t>(s.N * s.C));
      const double M = static_cast<double>(s.D * s.P);
      for (int64_t n = 0; n < s.N; ++n)
        for (int64_t g = 0; g < s.G; ++g) {
          double s1 = 0, s2 = 0;
          for (int64_t c = g * s.D; c < (g + 1) * s.D; ++c) {
            s1 += sum[n * s.C + c];
            s2 += sum_sq[n * s.C + c];
          }
          const double mu = s1 / M, var = std::max(s2 / M - mu * mu, 0.0), r = 1.0 / std::sqrt(var + eps);
          mp[n * s.G + g] = mu;
          rp[n * s.G + g] = r;
          for (int64_t c = g * s.D; c < (g + 1) * s.D; ++c) {
            const double a = r * static_cast<double>(gamma[c]);
            scale[n * s.C + c] = static_cast<scalar_t>(a);
            shift[n * s.C + c] = static_cast<scalar_t>(static_cast<double>(beta[c]) - mu * a);
          }
        }
      affine_pass<scalar_t>(xp, nullptr, y.data_ptr<scalar_t>(), scale, nullptr, shift, s.N, s.P, s.C);
    });
    ctx->save_for_backward({x, weight, mean, rstd});
    ctx->saved_data["groups"] = groups;
    return y;
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const torch::Tensor &x = saved[0], &weight = saved[1], &mean = saved[2], &rstd = saved[3];
    const Shape s(x, ctx->saved_data["groups"].toInt());
    const torch::Tensor dy = grads[0].contiguous(at::MemoryFormat::ChannelsLast);
    torch::Tensor dx = torch::empty_like(x, at::MemoryFormat::ChannelsLast);
    torch::Tensor dgamma = torch::empty({s.C}, weight.options()), dbeta = torch::empty({s.C}, weight.options());
    AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "group_norm_backward", [&] {
      const scalar_t* xp = x.data_ptr<scalar_t>();
      const scalar_t* gp = dy.data_ptr<scalar_t>();
      std::vector<double> sum_dy, sum_dy_x;
      channel_sums(gp, xp, s.N, s.P, s.C, sum_dy, sum_dy_x);
      const torch::Tensor wc = weight.contiguous();
      const scalar_t* gamma = wc.data_ptr<scalar_t>();
      const double* mp = mean.data_ptr<double>();
      const double* rp = rstd.data_ptr<double>();
      std::vector<double> dg(static_cast<size_t>(s.C), 0.0), db(static_cast<size_t>(s.C), 0.0);
      // dx = r * gamma_c * dy - q * x + (q * mean - r * A / M) with A = sum gamma_c dy,
      // B = sum gamma_c dy x over the group and q = r^3 (B - mean A) / M.
      std::vector<scalar_t> u(static_cast<size_t>(s.N * s.C)), v(u.size()), w(u.size());
      const double M = static_cast<double>(s.D * s.P);
      for (int64_t n = 0; n < s.N; ++n)
        for (int64_t g = 0; g < s.G; ++g) {
          const double mu = mp[n * s.G + g], r = rp[n * s.G + g];
          double A = 0, B = 0;
          for (int64_t c = g * s.D; c < (g + 1) * s.D; ++c) {
            const double gc = static_cast<double>(gamma[c]), s1 = sum_dy[n * s.C + c], s2 = sum_dy_x[n * s.C + c];
            A += gc * s1;
            B += gc * s2;
            db[c] += s1;
            dg[c] += (s2 - mu * s1) * r;
          }
          const double q = r * r * r * (B - mu * A) / M;
          for (int64_t c = g * s.D; c < (g + 1) * s.D; ++c) {
            u[n * s.C + c] = static_cast<scalar_t>(r * static_cast<double>(gamma[c]));
            v[n * s.C + c] = static_cast<scalar_t>(-q);
            w[n * s.C + c] = static_cast<scalar_t>(q * mu - r * A / M);
          }
        }
      affine_pass<scalar_t>(gp, xp, dx.data_ptr<scalar_t>(), u, &v, w, s.N, s.P, s.C);
      scalar_t* dgp = dgamma.data_ptr<scalar_t>();
      scalar_t* dbp = dbeta.data_ptr<scalar_t>();
      for (int64_t c = 0; c < s.C; ++c) {
        dgp[c] = static_cast<scalar_t>(dg[c]);
        dbp[c] = static_cast<scalar_t>(db[c]);
      }
    });
    return {dx, dgamma, dbeta, torch::Tensor(), torch::Tensor()};
  }
};

}  // namespace

torch::Tensor group_norm(const torch::Tensor& x, int64_t groups, const torch::Tensor& weight, const torch::Tensor& bias,
                         double eps) {
  TORCH_CHECK(x.dim() == 4, "group_norm: expected [N, C, H, W], got ", x.sizes());
  TORCH_CHECK(groups > 0 && x.size(1) % groups == 0, "group_norm: ", x.size(1), " channels do not split into ", groups,
              " groups");
  TORCH_CHECK(weight.defined() && bias.defined() && weight.numel() == x.size(1) && bias.numel() == x.size(1),
              "group_norm: weight and bias need ", x.size(1), " entries");
  TORCH_CHECK(weight.scalar_type() == x.scalar_type() && bias.scalar_type() == x.scalar_type(),
              "group_norm: weight, bias and input must share a dtype, got ", weight.scalar_type(), ", ",
              bias.scalar_type(), ", ", x.scalar_type());
  TORCH_CHECK(x.device().is_cpu(), "group_norm: CPU tensors only, got ", x.device());
  return GroupNormFunction::apply(x, weight, bias, groups, eps);
}

GroupNormImpl::GroupNormImpl(torch::nn::GroupNormOptions options_) : options(std::move(options_)) { reset(); }

void GroupNormImpl::reset() {
  TORCH_CHECK(options.affine(), "GroupNorm: only the affine form is implemented");
  weight = register_parameter("weight", torch::ones({options.num_channels()}));
  bias = register_parameter("bias", torch::zeros({options.num_channels()}));
}

torch::Tensor GroupNormImpl::forward(const torch::Tensor& x) {
  TORCH_CHECK(x.dim() == 4 && x.size(1) == options.num_channels(), "GroupNorm: expected [N, ", options.num_channels(),
              ", H, W], got ", x.sizes());
  // Under bfloat16 autocast the convolutions before it hand over bfloat16: normalised in the
  // weights' float32 (its statistics need more than bfloat16's 8 bits); the next convolution
  // casts back.
  if (x.scalar_type() == torch::kBFloat16 && weight.scalar_type() == torch::kFloat)
    return group_norm(x.to(torch::kFloat), options.num_groups(), weight, bias, options.eps());
  return group_norm(x, options.num_groups(), weight, bias, options.eps());
}

}  // namespace p3d::model2d
