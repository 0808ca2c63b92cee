// The F(4x4, 3x3) Winograd convolution (models/kernels/winograd_conv.cpp) against conv2d in
// float64: forward and the three gradients, on sizes that are and are not multiples of the tile.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "models/kernels/winograd_conv.h"

namespace defom::models {
namespace {

double rel(const torch::Tensor& a, const torch::Tensor& ref) {
  return ((a.to(torch::kFloat64) - ref).norm() / ref.norm()).item<double>();
}

struct Shape {
  int64_t N, C, Co, H, W;
};

class WinogradConv : public ::testing::TestWithParam<Shape> {};

TEST_P(WinogradConv, MatchesConv2dForwardAndBackward) {
  const auto s = GetParam();
  torch::manual_seed(7);
  const auto x = torch::randn({s.N, s.C, s.H, s.W}).requires_grad_();
  const auto w = (torch::randn({s.Co, s.C, 3, 3}) / std::sqrt(9.0 * s.C)).requires_grad_();
  const auto b = torch::randn({s.Co}).requires_grad_();
  ASSERT_TRUE(winograd_supports(x, w));
  const auto y = conv3x3_winograd(x, w, b);
  const auto gy = torch::randn_like(y);
  const auto g = torch::autograd::grad({y}, {x, w, b}, {gy});

  const auto xd = x.detach().to(torch::kFloat64).requires_grad_();
  const auto wd = w.detach().to(torch::kFloat64).requires_grad_();
  const auto bd = b.detach().to(torch::kFloat64).requires_grad_();
  const auto yd = torch::conv2d(xd, wd, bd, 1, 1);
  const auto gd = torch::autograd::grad({yd}, {xd, wd, bd}, {gy.to(torch::kFloat64)});

  // Measured on these shapes: forward, input and weight gradients 3e-7 to 1.5e-6 relative, bias
  // gradient 9e-8 (float32's direct convolution: ~1e-6; F(4x4, 3x3)'s transform constants reach
  // 8 and 1/24, and its error grows with the channels: 3e-6 at 384). One coefficient off by
  // 1e-3 gives 2.6e-3.
  ASSERT_EQ(y.sizes(), yd.sizes());
  std::printf("relative errors: y %.2g, dx %.2g, dw %.2g, db %.2g\n", rel(y, yd), rel(g[0], gd[0]),
              rel(g[1], gd[1]), rel(g[2], gd[2]));
  EXPECT_LT(rel(y, yd), 5e-6);
  EXPECT_LT(rel(g[0], gd[0]), 5e-6);
  EXPECT_LT(rel(g[1], gd[1]), 5e-6);
  EXPECT_LT(rel(g[2], gd[2]), 5e-6);
}

INSTANTIATE_TEST_SUITE_P(Shapes, WinogradConv,
                         ::testing::Values(Shape{2, 32, 48, 16, 24},   // whole tiles
                                           Shape{1, 40, 32, 13, 18},   // partial tiles
                                           Shape{3, 33, 35, 5, 7},     // partial, odd channels
                                           Shape{1, 64, 64, 1, 30}));  // one row

TEST(WinogradConv, OnlyWhereEnabledSupportedAndFaster) {
  const auto x = torch::randn({2, 96, 16, 64});  // 2 x 4 x 16 = 128 tiles
  const auto w = torch::randn({96, 96, 3, 3});
  EXPECT_TRUE(winograd_supports(x, w));
  EXPECT_TRUE(winograd_is_faster(x, w));
  EXPECT_FALSE(winograd_supports(x.to(torch::kFloat64), w.to(torch::kFloat64)));
  EXPECT_FALSE(winograd_supports(x.contiguous(at::MemoryFormat::ChannelsLast), w));
  EXPECT_FALSE(winograd_supports(x, torch::randn({96, 96, 1, 1})));
  EXPECT_FALSE(winograd_supports(x, torch::randn({96, 64, 3, 3})));
  EXPECT_THROW(conv3x3_winograd(x, torch::randn({96, 96, 1, 1}), {}), c10::Error);
  EXPECT_FALSE(winograd_is_faster(torch::randn({2, 64, 16, 64}), torch::randn({96, 64, 3, 3})));
  EXPECT_FALSE(winograd_is_faster(x, torch::randn({64, 96, 3, 3})));
  EXPECT_FALSE(winograd_is_faster(torch::randn({2, 96, 16, 60}), w));  // 120 tiles
  // conv3x3 without the switch is conv2d to the bit.
  ASSERT_FALSE(winograd_enabled());
  EXPECT_TRUE(torch::equal(conv3x3(x, w, {}), torch::conv2d(x, w, {}, 1, 1)));
  torch::Tensor yw;
  {
    WinogradScope on(true);
    EXPECT_TRUE(winograd_enabled());
    {
      WinogradScope off(false);
      EXPECT_FALSE(winograd_enabled());
    }
    EXPECT_TRUE(winograd_enabled());
    yw = conv3x3(x, w, {});
    const auto small = torch::randn({1, 96, 8, 8});  // 4 tiles: direct unless everywhere
    EXPECT_TRUE(torch::equal(conv3x3(small, w, {}), torch::conv2d(small, w, {}, 1, 1)));
    // A channels-last input is taken in NCHW.
    const auto xcl = x.contiguous(at::MemoryFormat::ChannelsLast);
    EXPECT_TRUE(torch::equal(conv3x3(xcl, w, {}), yw));
    WinogradEverywhereScope everywhere;
    EXPECT_FALSE(torch::equal(conv3x3(small, w, {}), torch::conv2d(small, w, {}, 1, 1)));
  }
  EXPECT_FALSE(winograd_enabled());
  EXPECT_FALSE(torch::equal(yw, torch::conv2d(x, w, {}, 1, 1)));
  EXPECT_LT(rel(yw, torch::conv2d(x.to(torch::kFloat64), w.to(torch::kFloat64), {}, 1, 1)), 1e-5);
}

// The kernel keeps a workspace per thread: one made under InferenceMode (a validation pass) must
// serve a later training step.
TEST(WinogradConv, InferenceModeThenTraining) {
  const auto x = torch::randn({1, 32, 12, 12});
  const auto w = torch::randn({40, 32, 3, 3}).requires_grad_();
  {
    torch::InferenceMode im;
    conv3x3_winograd(torch::randn({2, 32, 32, 32}), w.detach(), {});  // grows the workspace
  }
  const auto y = conv3x3_winograd(x, w, {});
  const auto gw = torch::autograd::grad({y.sum()}, {w})[0];
  const auto wd = w.detach().to(torch::kFloat64).requires_grad_();
  const auto gd =
      torch::autograd::grad({torch::conv2d(x.to(torch::kFloat64), wd, {}, 1, 1).sum()}, {wd})[0];
  EXPECT_LT(rel(gw, gd), 1e-5);
}

}  // namespace
}  // namespace defom::models
