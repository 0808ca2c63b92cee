// 3x3 convolutions to one channel as oneDNN products of the nine taps
// (models/kernels/one_channel_conv.cpp) against conv2d in float64: forward and the three
// gradients, with the zero padding at every edge; and where they are left to conv_forward.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "models/cpu_features.h"
#include "models/kernels/one_channel_conv.h"
#include "models/kernels/onednn_gemm.h"

namespace defom::models {
namespace {

double rel(const torch::Tensor& a, const torch::Tensor& ref) {
  return ((a.to(torch::kFloat64) - ref).norm() / ref.norm()).item<double>();
}

TEST(OneChannelConv, MatchesConv2dForwardAndBackward) {
  if (!have_onednn_sgemm()) GTEST_SKIP() << "this build has no oneDNN sgemm";
  torch::manual_seed(10);
  torch::nn::Conv2d conv(torch::nn::Conv2dOptions(40, 1, 3).padding(1));
  for (const auto& size : {std::array<int64_t, 2>{9, 13}, std::array<int64_t, 2>{1, 5}}) {
    const auto x = torch::randn({2, 40, size[0], size[1]}).requires_grad_();
    ASSERT_TRUE(one_channel_conv3x3_applies(*conv, x));
    const auto y = one_channel_conv3x3_forward(*conv, x);
    const auto gy = torch::randn_like(y);
    const auto g = torch::autograd::grad({y}, {x, conv->weight, conv->bias}, {gy});

    const auto xd = x.detach().to(torch::kFloat64).requires_grad_();
    const auto wd = conv->weight.detach().to(torch::kFloat64).requires_grad_();
    const auto bd = conv->bias.detach().to(torch::kFloat64).requires_grad_();
    const auto yd = torch::conv2d(xd, wd, bd, 1, 1);
    const auto gd = torch::autograd::grad({yd}, {xd, wd, bd}, {gy.to(torch::kFloat64)});
    ASSERT_EQ(y.sizes(), yd.sizes());
    ASSERT_EQ(g[1].sizes(), conv->weight.sizes());
    ASSERT_EQ(g[2].sizes(), conv->bias.sizes());
    std::printf("%ldx%ld: relative errors y %.2g, dx %.2g, dw %.2g, db %.2g\n", size[0], size[1],
                rel(y, yd), rel(g[0], gd[0]), rel(g[1], gd[1]), rel(g[2], gd[2]));
    // float32 sums of 360 (y), 9 (dx) and 2 x 117 (dw) terms: measured on AVX-512 below.
    EXPECT_LT(rel(y, yd), 3e-7);
    EXPECT_LT(rel(g[0], gd[0]), 3e-7);
    EXPECT_LT(rel(g[1], gd[1]), 3e-7);
    EXPECT_LT(rel(g[2], gd[2]), 3e-7);
  }
}

TEST(OneChannelConv, LeftToConvForwardElsewhere) {
  torch::nn::Conv2d conv(torch::nn::Conv2dOptions(8, 1, 3).padding(1));
  const auto x = torch::randn({1, 8, 6, 7});
  EXPECT_EQ(one_channel_conv3x3_applies(*conv, x), have_onednn_sgemm());
  EXPECT_FALSE(one_channel_conv3x3_applies(*conv, x.contiguous(torch::MemoryFormat::ChannelsLast)));
  EXPECT_FALSE(one_channel_conv3x3_applies(*conv, x.to(torch::kBFloat16)));
  torch::nn::Conv2d two(torch::nn::Conv2dOptions(8, 2, 3).padding(1));
  EXPECT_FALSE(one_channel_conv3x3_applies(*two, x));
  torch::nn::Conv2d unpadded(torch::nn::Conv2dOptions(8, 1, 3));
  EXPECT_FALSE(one_channel_conv3x3_applies(*unpadded, x));
  torch::nn::Conv2d strided(torch::nn::Conv2dOptions(8, 1, 3).padding(1).stride(2));
  EXPECT_FALSE(one_channel_conv3x3_applies(*strided, x));
  {
    KernelsScope aten(KernelChoice::kAten);
    EXPECT_FALSE(one_channel_conv3x3_applies(*conv, x));
  }
  const auto xcl = x.contiguous(torch::MemoryFormat::ChannelsLast);
  EXPECT_TRUE(torch::allclose(one_channel_conv3x3_forward(*conv, xcl), conv->forward(xcl)));
}

}  // namespace
}  // namespace defom::models
