// The shared resampling operations (models/ops.h): fp32 as ATen computes it, bf16 computed in fp32
// and rounded once.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "models/ops.h"

namespace defom::models {
namespace {

double rel(const torch::Tensor& a, const torch::Tensor& ref) {
  return ((a.to(torch::kFloat64) - ref).norm() / ref.norm()).item<double>();
}

TEST(Ops, Fp32IsAtensOwn) {
  torch::manual_seed(1);
  const auto x = torch::randn({2, 8, 13, 21});
  EXPECT_TRUE(torch::equal(resize_bilinear_ac(x, 26, 40),
                           at::upsample_bilinear2d(x, {26, 40}, /*align_corners=*/true)));
  EXPECT_TRUE(torch::equal(pool2x(x), torch::avg_pool2d(x, 3, 2, 1)));
}

// A bf16 input gives a bf16 output, and its gradient is as close to float64's as bf16 can hold:
// rounding gy and the result to bf16 leaves ~2.3e-3 relative (2^-8 half-ulps, uniform: measured
// 2.34e-3 and 2.35e-3 here); the bound is that plus 13 %, a rounding floor, not a kernel's, so the
// same on every CPU. LibTorch's own bf16 kernels accumulate in bf16: the interpolation's gradient
// 1.03e-2 (its output 9.2e-3), the pool's gradient 3.15e-3 (both fail it).
TEST(Ops, Bf16IsComputedInFp32) {
  constexpr double kTwoRoundings = 2.6e-3;
  torch::manual_seed(2);
  struct Case {
    const char* name;
    std::function<torch::Tensor(const torch::Tensor&)> op;
    std::vector<int64_t> in, out;
  };
  const std::vector<Case> cases = {
      {"resize_bilinear_ac",
       [](const torch::Tensor& t) { return resize_bilinear_ac(t, 64, 128); },
       {2, 128, 32, 64},
       {2, 128, 64, 128}},
      {"pool2x",
       [](const torch::Tensor& t) { return pool2x(t); },
       {2, 128, 64, 128},
       {2, 128, 32, 64}},
  };
  for (const auto& c : cases) {
    const auto x = torch::randn(c.in).to(torch::kBFloat16).requires_grad_();
    const auto gy = torch::randn(c.out);
    const auto y = c.op(x);
    EXPECT_EQ(y.scalar_type(), torch::kBFloat16) << c.name;
    y.backward(gy.to(torch::kBFloat16));
    ASSERT_TRUE(x.grad().defined()) << c.name;
    EXPECT_EQ(x.grad().scalar_type(), torch::kBFloat16) << c.name;

    const auto xd = x.detach().to(torch::kFloat64).requires_grad_();
    const auto yd = c.op(xd);
    yd.backward(gy.to(torch::kFloat64));
    const double ey = rel(y, yd.detach()), eg = rel(x.grad(), xd.grad());
    std::printf("%s bf16: output %.3g, input gradient %.3g from float64\n", c.name, ey, eg);
    EXPECT_LT(ey, kTwoRoundings) << c.name;
    EXPECT_LT(eg, kTwoRoundings) << c.name;
  }
}

}  // namespace
}  // namespace defom::models
