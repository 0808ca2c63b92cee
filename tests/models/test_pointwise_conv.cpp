// 1x1 convolutions as oneDNN products (models/kernels/pointwise_conv.cpp) against conv2d in
// float64: forward and the three gradients; and where they are left to the module.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "models/cpu_features.h"
#include "models/kernels/onednn_gemm.h"
#include "models/kernels/pointwise_conv.h"

namespace defom::models {
namespace {

double rel(const torch::Tensor& a, const torch::Tensor& ref) {
  return ((a.to(torch::kFloat64) - ref).norm() / ref.norm()).item<double>();
}

TEST(PointwiseConv, MatchesConv2dForwardAndBackward) {
  if (!have_onednn_sgemm()) GTEST_SKIP() << "this build has no oneDNN sgemm";
  torch::manual_seed(9);
  torch::nn::Conv2d conv(torch::nn::Conv2dOptions(48, 36, 1));
  const auto x = torch::randn({3, 48, 7, 11}).requires_grad_();
  ASSERT_TRUE(pointwise_conv_applies(*conv, x));
  const auto y = pointwise_conv_forward(*conv, x);
  const auto gy = torch::randn_like(y);
  const auto g = torch::autograd::grad({y}, {x, conv->weight, conv->bias}, {gy});

  const auto xd = x.detach().to(torch::kFloat64).requires_grad_();
  const auto wd = conv->weight.detach().to(torch::kFloat64).requires_grad_();
  const auto bd = conv->bias.detach().to(torch::kFloat64).requires_grad_();
  const auto yd = torch::conv2d(xd, wd, bd);
  const auto gd = torch::autograd::grad({yd}, {xd, wd, bd}, {gy.to(torch::kFloat64)});
  ASSERT_EQ(y.sizes(), yd.sizes());
  ASSERT_EQ(g[1].sizes(), conv->weight.sizes());
  std::printf("relative errors: y %.2g, dx %.2g, dw %.2g, db %.2g\n", rel(y, yd), rel(g[0], gd[0]),
              rel(g[1], gd[1]), rel(g[2], gd[2]));
  // float32 sums of 48 (y), 36 (dx), 231 (dw) and 231 (db) terms: measured on AVX-512 below.
  EXPECT_LT(rel(y, yd), 3e-7);
  EXPECT_LT(rel(g[0], gd[0]), 3e-7);
  EXPECT_LT(rel(g[1], gd[1]), 3e-7);
  EXPECT_LT(rel(g[2], gd[2]), 3e-7);
}

TEST(PointwiseConv, LeftToTheModuleElsewhere) {
  torch::nn::Conv2d conv(torch::nn::Conv2dOptions(8, 4, 1));
  const auto x = torch::randn({1, 8, 5, 5});
  EXPECT_EQ(pointwise_conv_applies(*conv, x), have_onednn_sgemm());
  EXPECT_FALSE(pointwise_conv_applies(*conv, x.contiguous(torch::MemoryFormat::ChannelsLast)));
  EXPECT_FALSE(pointwise_conv_applies(*conv, x.to(torch::kBFloat16)));
  torch::nn::Conv2d strided(torch::nn::Conv2dOptions(8, 4, 1).stride(2));
  EXPECT_FALSE(pointwise_conv_applies(*strided, x));
  torch::nn::Conv2d padded(torch::nn::Conv2dOptions(8, 4, 1).padding(1));
  EXPECT_FALSE(pointwise_conv_applies(*padded, x));
  torch::nn::Conv2d k3(torch::nn::Conv2dOptions(8, 4, 3).padding(1));
  EXPECT_FALSE(pointwise_conv_applies(*k3, x));
  {
    KernelsScope aten(KernelChoice::kAten);
    EXPECT_FALSE(pointwise_conv_applies(*conv, x));
  }
  // Where it does not apply, the module's own forward: the same values.
  const auto xcl = x.contiguous(torch::MemoryFormat::ChannelsLast);
  EXPECT_TRUE(torch::allclose(pointwise_conv_forward(*conv, xcl), conv->forward(xcl)));
}

}  // namespace
}  // namespace defom::models
