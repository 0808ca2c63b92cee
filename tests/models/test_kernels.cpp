// The hand-written kernels against the ATen computations they replace: the correlation lookups
// (grid_sample in the reference) with their gradients, the fused channels-last norm + ReLU, the
// attention softmax, the convex upsampling, the pool and the GRU's gates. Each test forces the
// variant it checks (models/cpu_features.h), says which one ran, and skips where this CPU cannot
// run it.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>
#include <cstring>
#include <iostream>

#include "models/corr.h"
#include "models/dinov2.h"
#include "models/extractor.h"
#include "models/kernels/attention_softmax.h"
#include "models/kernels/avg_pool.h"
#include "models/kernels/convex_upsample.h"
#include "models/kernels/gru_gates.h"
#include "models/kernels/norm_act.h"
#include "models/kernels/row_window_lookup.h"
#include "models/kernels/tanh.h"
#include "models/sync_batchnorm.h"
#include "models/update.h"

using defom::models::CorrBlock1D;
using defom::models::kernel_path_name;
using defom::models::KernelChoice;
using defom::models::KernelPath;
using defom::models::KernelsScope;

namespace {

// The reference's CorrBlock1D lookup: grid_sample(align_corners=True) over (B*H*W1, 1, 1, W2).
torch::Tensor reference_lookup(const std::vector<torch::Tensor>& pyramid, const torch::Tensor& disp,
                               int radius, const std::vector<double>& scales, bool scale_mode) {
  const int64_t B = disp.size(0), H = disp.size(2), W1 = disp.size(3);
  auto coords = torch::arange(W1, disp.options()).view({1, 1, W1}).expand({B, H, W1});
  coords = coords.reshape({B * H * W1, 1, 1, 1});
  auto d = disp.reshape({B * H * W1, 1, 1, 1});
  auto dx = torch::linspace(-radius, radius, 2 * radius + 1, d.options()).view({-1, 1});
  auto sample = [&](const torch::Tensor& level, const torch::Tensor& x) {
    const int64_t W = level.size(3);
    auto xg = 2 * x / static_cast<double>(W - 1) - 1;
    auto grid = torch::cat({xg, torch::zeros_like(xg)}, -1);
    return at::grid_sampler(level, grid, 0, 0, true).view({B, H, W1, -1});
  };
  std::vector<torch::Tensor> out;
  if (scale_mode) {
    for (double s : scales) out.push_back(sample(pyramid[0], dx + coords - s * d));
  } else {
    for (size_t i = 0; i < pyramid.size(); ++i)
      out.push_back(sample(pyramid[i], dx + (coords - d) / std::pow(2.0, i)));
  }
  return torch::cat(out, -1).permute({0, 3, 1, 2});
}

std::vector<torch::Tensor> reference_pyramid(const torch::Tensor& f1, const torch::Tensor& f2,
                                             int levels) {
  auto corr = CorrBlock1D::correlation(f1, f2);
  const int64_t B = corr.size(0), H = corr.size(1), W1 = corr.size(2), W2 = corr.size(3);
  corr = corr.reshape({B * H * W1, 1, 1, W2});
  std::vector<torch::Tensor> p{corr};
  for (int i = 1; i < levels; ++i) p.push_back(torch::avg_pool2d(p.back(), {1, 2}, {1, 2}));
  return p;
}

class LookupKernel : public ::testing::TestWithParam<bool> {};

// Forward values and the gradients to both feature maps and to the disparity, including
// windows that leave the row on either side.
TEST_P(LookupKernel, MatchesGridSampleForwardAndBackward) {
  const bool scale_mode = GetParam();
  torch::manual_seed(3);
  const int levels = 3, radius = 4, scale_radius = 2;
  const std::vector<double> scales = {0.125, 0.5, 1.0, 2.0};
  auto f1 = torch::randn({2, 16, 5, 24}, torch::requires_grad());
  auto f2 = torch::randn({2, 16, 5, 24}, torch::requires_grad());
  // Disparities from -6 to 30 px: some windows fall off both ends of a 24-px row.
  auto disp = (torch::rand({2, 1, 5, 24}) * 36 - 6).requires_grad_();

  CorrBlock1D corr(f1, f2, levels, radius, scales, scale_radius);
  auto mine = scale_mode ? corr.scale_lookup(disp) : corr.pyramid_lookup(disp);
  auto ref = reference_lookup(reference_pyramid(f1, f2, levels), disp,
                              scale_mode ? scale_radius : radius, scales, scale_mode);
  ASSERT_EQ(mine.sizes(), ref.sizes());
  EXPECT_TRUE(mine.is_contiguous(torch::MemoryFormat::ChannelsLast));
  EXPECT_LT((mine - ref).abs().max().item<double>(), 1e-5);

  auto w = torch::randn_like(ref);
  auto g_mine = torch::autograd::grad({(mine * w).sum()}, {f1, f2, disp});
  auto g_ref = torch::autograd::grad({(ref * w).sum()}, {f1, f2, disp});
  for (int i = 0; i < 3; ++i) {
    const double scale = g_ref[i].abs().max().item<double>();
    EXPECT_LT((g_mine[i] - g_ref[i]).abs().max().item<double>(), 1e-4 * scale + 1e-6)
        << "gradient " << i;
  }
}

// Windows far outside the row, or at a non-finite disparity (a diverged estimate), read zeros
// instead of indexing with an undefined integer conversion.
TEST(LookupKernel, FarAndNonFiniteCentersReadZeros) {
  torch::manual_seed(4);
  auto f1 = torch::randn({1, 8, 2, 16}), f2 = torch::randn({1, 8, 2, 16});
  CorrBlock1D corr(f1, f2, 2, 3, {0.5, 1.0}, 1);
  auto disp = torch::rand({1, 1, 2, 16}) * 10;
  const float bad[] = {std::nanf(""), INFINITY, -INFINITY, 1e30f, -1e30f, 1e9f};
  for (int i = 0; i < 6; ++i) disp[0][0][i / 3][i % 3 * 5] = bad[i];
  for (bool scale : {false, true}) {
    auto out = scale ? corr.scale_lookup(disp) : corr.pyramid_lookup(disp);
    for (int i = 0; i < 6; ++i) {
      auto px = out.select(0, 0).select(1, i / 3).select(1, i % 3 * 5);
      EXPECT_EQ(px.abs().max().item<float>(), 0.f) << (scale ? "scale " : "pyramid ") << bad[i];
    }
    // The other pixels are untouched by their neighbours' bad values.
    EXPECT_TRUE(torch::isfinite(out).all().item<bool>());
  }
}

INSTANTIATE_TEST_SUITE_P(Lookups, LookupKernel, ::testing::Values(false, true),
                         [](const auto& info) { return info.param ? "Scale" : "Pyramid"; });

// The kernel against its own ATen fallback (models/kernels/row_window_lookup.h), one window and
// several per row, centres inside, across both ends and far outside the row; and the fallback
// is what another dtype gets.
TEST(RowWindowLookup, KernelMatchesItsATenFallbackForwardAndBackward) {
  KernelsScope kernels(KernelChoice::kAuto);
  torch::manual_seed(5);
  const int64_t N = 300, W = 37, radius = 3;
  for (int64_t S : {1, 4}) {
    SCOPED_TRACE(S);
    auto level = torch::randn({N, W});
    auto center = torch::rand({N, S}) * (W + 16) - 8;  // [-8, W + 8)
    center.index_put_({0, 0}, -20.0f);                 // wholly left of the row
    center.index_put_({1, 0}, W + 20.0f);              // wholly right of it
    auto l1 = level.clone().requires_grad_(), c1 = center.clone().requires_grad_();
    auto l2 = level.clone().requires_grad_(), c2 = center.clone().requires_grad_();
    const auto path = defom::models::row_window_lookup_path(l1, c1);
    std::cout << "row_window_lookup: " << kernel_path_name(path) << "\n";
    ASSERT_EQ(path, KernelPath::kGeneric);
    auto mine = defom::models::row_window_lookup(l1, c1, radius);
    auto want = defom::models::row_window_lookup_aten(l2, c2, radius);
    ASSERT_EQ(mine.sizes(), want.sizes());
    EXPECT_LE((mine - want).abs().max().item<float>(), 1e-5f);
    const int64_t K = 2 * radius + 1;
    EXPECT_EQ(mine[0].slice(0, 0, K).abs().max().item<float>(), 0.f);
    EXPECT_EQ(mine[1].slice(0, 0, K).abs().max().item<float>(), 0.f);
    auto g = torch::randn_like(mine);
    (mine * g).sum().backward();
    (want * g).sum().backward();
    // grid_sample's normalised coordinates round-trip through [-1, 1]: ~2 eps * W px of tap
    // position, so ~1e-5 of the level's gradient (measured 3.7e-6 and 1.7e-6 of it).
    const float gl = (l1.grad() - l2.grad()).abs().max().item<float>();
    const float gc = (c1.grad() - c2.grad()).abs().max().item<float>();
    const float sl = l2.grad().abs().max().item<float>(), sc = c2.grad().abs().max().item<float>();
    EXPECT_LE(gl, 1e-5f * sl) << gl << " of " << sl;
    EXPECT_LE(gc, 1e-6f * sc) << gc << " of " << sc;
  }
  auto ld = torch::randn({4, 9}, torch::kFloat64), cd = torch::rand({4, 1}, torch::kFloat64) * 9;
  EXPECT_EQ(defom::models::row_window_lookup_path(ld, cd), KernelPath::kAten);
  EXPECT_TRUE(torch::equal(defom::models::row_window_lookup(ld, cd, 2),
                           defom::models::row_window_lookup_aten(ld, cd, 2)));
  // Forced to ATen, float32 takes the fallback too.
  KernelsScope aten(KernelChoice::kAten);
  auto lf = torch::randn({4, 9}), cf = torch::rand({4, 1}) * 9;
  EXPECT_EQ(defom::models::row_window_lookup_path(lf, cf), KernelPath::kAten);
  EXPECT_TRUE(torch::equal(defom::models::row_window_lookup(lf, cf, 2),
                           defom::models::row_window_lookup_aten(lf, cf, 2)));
}

struct NormCase {
  std::string norm;
  bool relu;
  torch::ScalarType dtype;
  bool channels_last = true;  // else NCHW (the Winograd model's layout)
};

class NormActKernel : public ::testing::TestWithParam<NormCase> {};

TEST_P(NormActKernel, FastPathMatchesATen) {
  const auto c = GetParam();
  KernelsScope kernels(KernelChoice::kAuto);
  torch::manual_seed(5);
  auto norm = defom::models::make_norm(c.norm, 24);
  if (auto* bn = norm.ptr()->as<defom::models::SyncBatchNorm2d>()) {
    torch::NoGradGuard ng;
    bn->running_mean.uniform_(-1, 1);
    bn->running_var.uniform_(0.5, 2);
    bn->weight.uniform_(0.5, 1.5);
    bn->bias.uniform_(-0.5, 0.5);
    bn->eval();
  }
  const auto format =
      c.channels_last ? torch::MemoryFormat::ChannelsLast : torch::MemoryFormat::Contiguous;
  auto x = (torch::randn({2, 24, 9, 13}) * 3 + 1).contiguous(format);
  torch::Tensor expected;
  {
    torch::NoGradGuard ng;
    // From the same (possibly bf16-rounded) input, so only the kernel's own error remains.
    expected = norm.forward(x.to(c.dtype).to(torch::kFloat32));
    if (c.relu) expected = torch::relu(expected);
  }
  // The kind was resolved at construction, and the fused kernel ran: in place.
  EXPECT_TRUE(c.norm == "batch" ? norm.batch() != nullptr : norm.instance() != nullptr);
  torch::InferenceMode im;
  auto input = x.to(c.dtype);
  const auto path = defom::models::norm_act_path(norm, input);
  std::cout << "norm_act: " << kernel_path_name(path) << "\n";
  ASSERT_EQ(path, KernelPath::kGeneric);
  {
    // Forced to ATen, the module's own forward runs: a new tensor.
    KernelsScope aten(KernelChoice::kAten);
    auto copy = input.clone();
    EXPECT_EQ(defom::models::norm_act_path(norm, copy), KernelPath::kAten);
    EXPECT_NE(defom::models::norm_act(norm, copy, c.relu).data_ptr(), copy.data_ptr());
  }
  auto got = defom::models::norm_act(norm, input, c.relu);
  EXPECT_EQ(got.data_ptr(), input.data_ptr()) << "not the in-place kernel";
  EXPECT_TRUE(got.is_contiguous(format));
  EXPECT_EQ(got.scalar_type(), c.dtype);
  // bf16 output rounding: half an ulp, 2^-9 relative.
  const double tol =
      c.dtype == torch::kBFloat16 ? std::ldexp(expected.abs().max().item<double>(), -8) : 1e-5;
  EXPECT_LT((got.to(torch::kFloat32) - expected).abs().max().item<double>(), tol);
}

INSTANTIATE_TEST_SUITE_P(Norms, NormActKernel,
                         ::testing::Values(NormCase{"instance", true, torch::kFloat32},
                                           NormCase{"instance", false, torch::kFloat32},
                                           NormCase{"batch", true, torch::kFloat32},
                                           NormCase{"batch", false, torch::kFloat32},
                                           NormCase{"instance", true, torch::kBFloat16},
                                           NormCase{"batch", false, torch::kBFloat16},
                                           NormCase{"instance", true, torch::kFloat32, false},
                                           NormCase{"instance", false, torch::kFloat32, false},
                                           NormCase{"batch", true, torch::kFloat32, false},
                                           NormCase{"batch", false, torch::kFloat32, false},
                                           NormCase{"instance", true, torch::kBFloat16, false}),
                         [](const auto& info) {
                           return info.param.norm + (info.param.relu ? "Relu" : "") +
                                  (info.param.dtype == torch::kBFloat16 ? "Bf16" : "Fp32") +
                                  (info.param.channels_last ? "" : "Nchw");
                         });

// In training (autograd on, NCHW float32) an instance norm and its ReLU are one autograd function
// (norm_act.cpp): its output is ATen's own, bit for bit; its input gradient against ATen's in
// float64, ATen's own float32 error printed beside it. Measured 1.2e-7 and 1.0e-7 relative to the
// largest value (with and without the ReLU; ATen's the same) on the AVX-512 host. The backward
// is plain C++ compiled for the baseline ISA, the same rounding on every CPU kind; the mean and
// rstd it uses are ATen's, whose AVX2 and AVX-512 kernels sum in another order, a difference of
// the same size as these figures, not larger.
TEST(NormActKernel, TrainingInstanceNormMatchesFloat64) {
  KernelsScope kernels(KernelChoice::kAuto);
  torch::manual_seed(11);
  auto norm = defom::models::make_norm("instance", 24);
  // A plane of 37 x 53 (not a multiple of the 16 lanes) and an offset mean, as after a convolution.
  const auto x0 = torch::randn({2, 24, 37, 53}) * 3 + 1;
  const auto gy = torch::randn({2, 24, 37, 53});
  for (bool relu : {true, false}) {
    auto x = x0.clone().requires_grad_(true);
    ASSERT_EQ(defom::models::norm_act_path(norm, x), KernelPath::kGeneric);
    auto y = defom::models::norm_act(norm, x, relu);
    EXPECT_NE(y.data_ptr(), x.data_ptr());  // a new output: x is saved for the backward
    y.backward(gy);
    // float64 reference through ATen's own autograd.
    auto x64 = x0.to(torch::kFloat64).requires_grad_(true);
    auto y64 = torch::instance_norm(x64, {}, {}, {}, {}, true, 0.0, 1e-5, false);
    if (relu) y64 = torch::relu(y64);
    y64.backward(gy.to(torch::kFloat64));
    // ATen in float32 for scale.
    auto x32 = x0.clone().requires_grad_(true);
    auto y32 = torch::instance_norm(x32, {}, {}, {}, {}, true, 0.0, 1e-5, false);
    if (relu) y32 = torch::relu(y32);
    y32.backward(gy);
    const auto err = [](const torch::Tensor& a, const torch::Tensor& ref) {
      return (a.to(torch::kFloat64) - ref).abs().max().item<double>() /
             ref.abs().max().item<double>();
    };
    const double ey = err(y, y64), eg = err(x.grad(), x64.grad());
    std::cout << (relu ? "relu" : "no relu") << ": y " << ey << " (ATen " << err(y32, y64)
              << "), dx " << eg << " (ATen " << err(x32.grad(), x64.grad()) << ")\n";
    EXPECT_TRUE(torch::equal(y, y32)) << ey;
    EXPECT_LT(eg, 2.5e-7);
  }
  // Not for NCHW bf16, or under kernel_choice() aten: ATen's autograd.
  auto xb = x0.to(torch::kBFloat16).requires_grad_(true);
  EXPECT_EQ(defom::models::norm_act_path(norm, xb), KernelPath::kAten);
  KernelsScope aten(KernelChoice::kAten);
  auto x = x0.clone().requires_grad_(true);
  EXPECT_EQ(defom::models::norm_act_path(norm, x), KernelPath::kAten);
  auto xc = x0.contiguous(torch::MemoryFormat::ChannelsLast).requires_grad_(true);
  EXPECT_EQ(defom::models::norm_act_path(norm, xc), KernelPath::kAten);
}

// The channels-last training kernel (norm_act.cpp, InstanceNormReluCl), float32 and bf16: output
// and input gradient channels-last, against float64 from the same stored input and output
// gradient, relative to the largest value. float32: measured y 8.6e-8 and dx 9.5e-8 on the
// AVX-512 host (plain C++ compiled for the baseline ISA: the same rounding on every CPU kind;
// the NCHW kernel's bound above). bf16: the one rounding of each output to bf16, at most 2^-8 of
// it (bf16's unit roundoff; measured 3.5e-3 and 2.7e-3), plus the float arithmetic's 1e-6.
TEST(NormActKernel, TrainingInstanceNormChannelsLast) {
  KernelsScope kernels(KernelChoice::kAuto);
  torch::manual_seed(12);
  auto norm = defom::models::make_norm("instance", 24);
  for (auto dtype : {torch::kFloat32, torch::kBFloat16}) {
    const auto x0 = (torch::randn({2, 24, 37, 53}) * 3 + 1)
                        .to(dtype)
                        .contiguous(torch::MemoryFormat::ChannelsLast);
    const auto gy =
        torch::randn({2, 24, 37, 53}).to(dtype).contiguous(torch::MemoryFormat::ChannelsLast);
    const double bound = dtype == torch::kFloat32 ? 2.5e-7 : std::ldexp(1.0, -8) + 1e-6;
    for (bool relu : {true, false}) {
      auto x = x0.clone().requires_grad_(true);
      ASSERT_EQ(defom::models::norm_act_path(norm, x), KernelPath::kGeneric);
      auto y = defom::models::norm_act(norm, x, relu);
      EXPECT_TRUE(y.is_contiguous(torch::MemoryFormat::ChannelsLast));
      EXPECT_EQ(y.scalar_type(), dtype);
      y.backward(gy);
      EXPECT_TRUE(x.grad().is_contiguous(torch::MemoryFormat::ChannelsLast));
      EXPECT_EQ(x.grad().scalar_type(), dtype);
      auto x64 = x0.to(torch::kFloat64).contiguous().requires_grad_(true);
      auto y64 = torch::instance_norm(x64, {}, {}, {}, {}, true, 0.0, 1e-5, false);
      if (relu) y64 = torch::relu(y64);
      y64.backward(gy.to(torch::kFloat64).contiguous());
      const auto err = [](const torch::Tensor& a, const torch::Tensor& ref) {
        return (a.to(torch::kFloat64) - ref).abs().max().item<double>() /
               ref.abs().max().item<double>();
      };
      const double ey = err(y, y64), eg = err(x.grad(), x64.grad());
      std::cout << c10::toString(dtype) << (relu ? " relu" : " no relu") << ": y " << ey << ", dx "
                << eg << "\n";
      EXPECT_LT(ey, bound);
      EXPECT_LT(eg, bound);
    }
  }
}

}  // namespace

namespace {

// Query blocks (inference at large token counts) give the same attention output as the one-shot
// product: 1 x 6 heads x 3,500 tokens is a 294 MB attention matrix, over the 256 MB block limit.
TEST(AttentionBlocks, BlockedRowsMatchOneShotProduct) {
  torch::manual_seed(7);
  defom::models::Attention attn(384, 6);
  auto x = torch::randn({1, 3500, 384});
  torch::Tensor one_shot, blocked;
  one_shot = attn->forward(x).detach();  // autograd on: the unblocked path
  {
    torch::NoGradGuard ng;
    blocked = attn->forward(x);
  }
  EXPECT_LT((one_shot - blocked).abs().max().item<double>(),
            1e-5 * one_shot.abs().max().item<double>());
}

// The attention softmax's AVX-512 kernel against ATen's, on row lengths around the 16-lane
// vector width and the 544x960 token count, in fp32 and bf16, and on rows with infinite or NaN
// scores.
TEST(AttentionSoftmax, Avx512KernelMatchesATen) {
  if (!defom::models::can_run(KernelChoice::kAvx512))
    GTEST_SKIP() << "the AVX-512 softmax needs avx512_core; this CPU is "
                 << defom::models::isa_name(defom::models::host_isa());
  KernelsScope kernels(KernelChoice::kAvx512);
  torch::manual_seed(8);
  torch::NoGradGuard ng;
  {
    auto probe = torch::zeros({2, 3});
    const auto path = defom::models::softmax_lastdim_path(probe);
    std::cout << "softmax_lastdim_: " << kernel_path_name(path) << "\n";
    ASSERT_EQ(path, KernelPath::kAvx512);
    auto probe_b = probe.to(torch::kBFloat16);
    ASSERT_EQ(defom::models::softmax_lastdim_path(probe_b), KernelPath::kAvx512);
  }
  for (int64_t n : {1, 5, 16, 17, 40, 2041}) {
    auto x = torch::randn({3, 7, n}) * 8;
    auto expected = torch::softmax(x, -1);
    auto got = x.clone();
    defom::models::softmax_lastdim_(got);
    EXPECT_LT((got - expected).abs().max().item<double>(), 1e-6) << "fp32, n = " << n;

    auto xb = x.to(torch::kBFloat16);
    auto expected_b = torch::softmax(xb.to(torch::kFloat32), -1);
    auto gotb = xb.clone();
    defom::models::softmax_lastdim_(gotb);
    ASSERT_EQ(gotb.scalar_type(), torch::kBFloat16);
    // One rounding to bf16: at most half an ulp, 2^-9 relative, plus the float error.
    auto err = (gotb.to(torch::kFloat32) - expected_b).abs();
    EXPECT_TRUE((err <= expected_b * std::ldexp(1.0, -8) + 1e-7).all().item<bool>())
        << "bf16, n = " << n;
  }
  // Rows: a NaN, a +inf, some -inf, all -inf, one large score, ordinary.
  auto x = torch::randn({6, 20});
  x[0][3] = NAN;
  x[1][19] = INFINITY;
  x[2][0] = -INFINITY;
  x[2][17] = -INFINITY;
  x[3].fill_(-INFINITY);
  x[4][5] = 1e30;
  auto expected = torch::softmax(x, -1);
  auto got = x.clone();
  defom::models::softmax_lastdim_(got);
  EXPECT_TRUE(torch::allclose(got, expected, 1e-6, 1e-7, /*equal_nan=*/true)) << got - expected;
}

// Where the AVX-512 path does not apply (forced off, autograd, a strided tensor), ATen's softmax
// runs: the same numbers as torch::softmax to the bit.
TEST(AttentionSoftmax, FallsBackToATen) {
  torch::manual_seed(9);
  auto x = torch::randn({4, 33});
  {
    KernelsScope generic(KernelChoice::kGeneric);
    ASSERT_EQ(defom::models::softmax_lastdim_path(x), KernelPath::kAten);
    auto got = x.clone();
    torch::NoGradGuard ng;
    defom::models::softmax_lastdim_(got);
    EXPECT_TRUE(torch::equal(got, torch::softmax(x, -1)));
  }
  KernelsScope kernels(KernelChoice::kAuto);
  auto t = x.t();
  EXPECT_EQ(defom::models::softmax_lastdim_path(t), KernelPath::kAten);
  auto xg = x.clone().requires_grad_();
  EXPECT_EQ(defom::models::softmax_lastdim_path(xg), KernelPath::kAten);
}

// Distance in units in the last place between two finite floats of one sign (or both zero).
int64_t ulps_apart(float a, float b) {
  int32_t ia, ib;
  std::memcpy(&ia, &a, 4);
  std::memcpy(&ib, &b, 4);
  if (ia < 0) ia = INT32_MIN - ia;  // order the negative floats below the positive ones
  if (ib < 0) ib = INT32_MIN - ib;
  return std::abs(static_cast<int64_t>(ia) - ib);
}

// The AVX-512 tanh (models/kernels/tanh.h) against float64's, rounded to float: a dense sweep of
// [-12, 12], tiny and huge magnitudes, both sides of the series/exponential switch at 1/2, and
// the special values (signed zeros, infinities, NaN), in a channels-last tensor (dense, not
// contiguous). ATen's tanh (SLEEF, 1 ulp) is what the other paths run.
TEST(TanhKernel, Avx512WithinTwoUlpOfFloat64) {
  if (!defom::models::can_run(KernelChoice::kAvx512)) {
    GTEST_SKIP() << "the AVX-512 tanh needs avx512_core; this CPU is "
                 << defom::models::cpu_summary();
  }
  KernelsScope kernels(KernelChoice::kAvx512);
  std::vector<float> v;
  for (int i = -600000; i <= 600000; ++i) v.push_back(static_cast<float>(i) * 2e-5f);
  for (float m = 1e-38f; m < 1e30f; m *= 1.01f) {
    v.push_back(m);
    v.push_back(-m);
  }
  for (float c : {0.5f, -0.5f}) {
    float lo = c, hi = c;
    for (int k = 0; k < 64; ++k) {
      lo = std::nextafter(lo, 0.f);
      hi = std::nextafter(hi, 2 * c);
      v.push_back(lo);
      v.push_back(hi);
    }
  }
  for (float sp : {0.f, -0.f, 1e-45f, -1e-45f, INFINITY, -INFINITY}) v.push_back(sp);
  const int64_t n = static_cast<int64_t>(v.size());
  // (1, 3, n / 3 rounded up, 1) channels-last, padded with NaN.
  const int64_t rows = (n + 2) / 3;
  auto flat = torch::full({rows * 3}, NAN);
  std::memcpy(flat.data_ptr<float>(), v.data(), n * sizeof(float));
  auto t = flat.view({1, rows, 1, 3}).permute({0, 3, 1, 2});  // dense, channels-last strides
  ASSERT_FALSE(t.is_contiguous());
  ASSERT_EQ(defom::models::tanh_inplace_path(t), KernelPath::kAvx512);
  defom::models::tanh_inplace(t);
  const float* out = flat.data_ptr<float>();
  int64_t worst = 0;
  float worst_at = 0.f;
  for (int64_t i = 0; i < n; ++i) {
    const float want = static_cast<float>(std::tanh(static_cast<double>(v[i])));
    ASSERT_EQ(std::signbit(out[i]), std::signbit(want)) << v[i];
    const int64_t u = ulps_apart(out[i], want);
    if (u > worst) {
      worst = u;
      worst_at = v[i];
    }
  }
  for (int64_t i = n; i < rows * 3; ++i) EXPECT_TRUE(std::isnan(out[i]));
  std::cout << "tanh avx512: " << n << " values, largest error " << worst << " ulp (at " << worst_at
            << ")\n";
  EXPECT_LE(worst, 2) << "at " << worst_at;
  // Autograd, another dtype, or the generic kernels: ATen's.
  auto g = torch::randn({4}).requires_grad_();
  EXPECT_EQ(defom::models::tanh_inplace_path(g), KernelPath::kAten);
  EXPECT_EQ(defom::models::tanh_inplace_path(torch::randn({4}, torch::kBFloat16)),
            KernelPath::kAten);
  KernelsScope generic(KernelChoice::kGeneric);
  EXPECT_EQ(defom::models::tanh_inplace_path(torch::randn({4})), KernelPath::kAten);
}

// The pool between the GRU levels against torch::avg_pool2d(x, 3, 2, 1), forward and backward:
// equal to the bit (the same additions in the same order, and one division by 9; no products an
// FMA could contract), on even and odd sizes down to one pixel. Channels-last, bf16 (which
// models::pool2x computes in fp32) and another dtype take ATen's.
TEST(AvgPool3x3s2, KernelEqualsATenForwardAndBackward) {
  KernelsScope kernels(KernelChoice::kAuto);
  torch::manual_seed(19);
  for (const auto& [H, W] : std::vector<std::pair<int64_t, int64_t>>{
           {64, 128}, {7, 9}, {1, 1}, {2, 1}, {1, 2}, {3, 2}, {4, 3}, {5, 4}, {6, 6}, {9, 11}}) {
    SCOPED_TRACE(testing::Message() << H << "x" << W);
    const auto x = torch::randn({2, 3, H, W});
    auto x1 = x.clone().requires_grad_(), x2 = x.clone().requires_grad_();
    ASSERT_EQ(defom::models::avg_pool3x3s2_path(x1), KernelPath::kGeneric);
    auto mine = defom::models::avg_pool3x3s2(x1);
    auto want = torch::avg_pool2d(x2, 3, 2, 1);
    ASSERT_EQ(mine.sizes(), want.sizes());
    EXPECT_TRUE(torch::equal(mine, want));
    const auto g = torch::randn_like(want);
    mine.backward(g);
    want.backward(g);
    EXPECT_TRUE(torch::equal(x1.grad(), x2.grad()));
  }
  std::cout << "avg_pool3x3s2: " << kernel_path_name(KernelPath::kGeneric) << "\n";
  const auto cl = torch::randn({1, 4, 6, 6}).contiguous(torch::MemoryFormat::ChannelsLast);
  EXPECT_EQ(defom::models::avg_pool3x3s2_path(cl), KernelPath::kAten);
  EXPECT_EQ(defom::models::avg_pool3x3s2_path(torch::randn({1, 4, 6, 6}, torch::kFloat64)),
            KernelPath::kAten);
  KernelsScope aten(KernelChoice::kAten);
  EXPECT_EQ(defom::models::avg_pool3x3s2_path(torch::randn({1, 4, 6, 6})), KernelPath::kAten);
}

// The convex upsampling kernel against the reference's expression (its ATen fallback), forward
// and both gradients: factors 4 and 8 (n_downsample 2 and 3), one and two disparity channels,
// widths that are no multiple of a vector, and a channels-last mask.
TEST(ConvexUpsample, KernelMatchesItsATenFallbackForwardAndBackward) {
  KernelsScope kernels(KernelChoice::kAuto);
  torch::manual_seed(17);
  struct Case {
    int64_t f, D, H, W;
    bool channels_last;
  };
  for (const Case& c : {Case{4, 1, 6, 13, false}, Case{8, 1, 3, 5, false}, Case{4, 2, 5, 9, false},
                        Case{4, 1, 4, 7, true}}) {
    SCOPED_TRACE(testing::Message() << "f " << c.f << " D " << c.D << " " << c.H << "x" << c.W);
    auto disp = torch::randn({2, c.D, c.H, c.W}) * 20;
    auto mask = torch::randn({2, 9 * c.f * c.f, c.H, c.W}) * 3;
    if (c.channels_last) mask = mask.contiguous(torch::MemoryFormat::ChannelsLast);
    auto d1 = disp.clone().requires_grad_(), m1 = mask.clone().requires_grad_();
    auto d2 = disp.clone().requires_grad_(), m2 = mask.clone().requires_grad_();
    const auto path = defom::models::convex_upsample_path(d1, m1, c.f);
    std::cout << "convex_upsample: " << kernel_path_name(path) << "\n";
    ASSERT_EQ(path, KernelPath::kGeneric);
    auto mine = defom::models::convex_upsample(d1, m1, c.f);
    auto want = defom::models::convex_upsample_aten(d2, m2, c.f);
    ASSERT_EQ(mine.sizes(), want.sizes());
    // The same products summed in the same order (measured equal to the bit); the bound leaves
    // ATen room to add the nine in another order (9 roundings of 6e-8 of the largest term).
    const float scale = want.abs().max().item<float>();
    EXPECT_LE((mine - want).abs().max().item<float>(), 6e-7f * scale);
    auto g = torch::randn_like(mine);
    (mine * g).sum().backward();
    (want * g).sum().backward();
    // The mask's gradient is m_j g (u_j - up) here and m_j (g u_j - sum_i m_i g u_i) in ATen's
    // softmax backward: the same up to the cancellation of terms of size |g| |u|.
    const float gm = (m1.grad() - m2.grad()).abs().max().item<float>();
    const float gm_scale = g.abs().max().item<float>() * disp.abs().max().item<float>() * c.f;
    EXPECT_LE(gm, 2e-7f * gm_scale) << gm << " of " << gm_scale;
    const float gd = (d1.grad() - d2.grad()).abs().max().item<float>();
    const float gd_scale = d2.grad().abs().max().item<float>();
    EXPECT_LE(gd, 4e-7f * gd_scale) << gd << " of " << gd_scale;
    std::cout << "  errors: out " << (mine - want).abs().max().item<float>() / scale << ", mask "
              << gm / gm_scale << ", disp " << gd / gd_scale << " (relative)\n";
  }
  // Another dtype, or forced to ATen: the fallback.
  auto dd = torch::randn({1, 1, 3, 4}, torch::kFloat64),
       md = torch::randn({1, 144, 3, 4}, torch::kFloat64);
  EXPECT_EQ(defom::models::convex_upsample_path(dd, md, 4), KernelPath::kAten);
  KernelsScope aten(KernelChoice::kAten);
  auto df = torch::randn({1, 1, 3, 4}), mf = torch::randn({1, 144, 3, 4});
  EXPECT_EQ(defom::models::convex_upsample_path(df, mf, 4), KernelPath::kAten);
  EXPECT_TRUE(torch::equal(defom::models::convex_upsample(df, mf, 4),
                           defom::models::convex_upsample_aten(df, mf, 4)));
}

}  // namespace

// The GRU's stacked z/r weight is built once for inference and rebuilt when convz or convr
// change: in place (an optimizer step, load_state_dict) or replaced (layout, dtype).
TEST(ConvGRU, StackedGateWeightFollowsTheParameters) {
  torch::manual_seed(11);
  defom::models::ConvGRU gru(8, 4);
  const auto h = torch::randn({1, 8, 5, 6}), x = torch::randn({1, 4, 5, 6});
  const std::vector<torch::Tensor> c{torch::randn({1, 16, 5, 6}), torch::randn({1, 8, 5, 6})};
  // With autograd the weights are concatenated on every call: the reference for the cache.
  auto fresh = [&] {
    torch::AutoGradMode on(true);
    return gru->forward(h, c, {x}).detach();
  };
  torch::NoGradGuard no_grad;
  const auto a = gru->forward(h, c, {x});
  EXPECT_TRUE(torch::equal(a, gru->forward(h, c, {x})));
  EXPECT_LE((a - fresh()).abs().max().item<float>(), 1e-6f);
  gru->convz->weight.add_(0.05);
  const auto b = gru->forward(h, c, {x});
  EXPECT_GT((b - a).abs().max().item<float>(), 1e-3f);
  EXPECT_LE((b - fresh()).abs().max().item<float>(), 1e-6f);
  gru->convr->bias.set_data(gru->convr->bias + 0.1);
  const auto d = gru->forward(h, c, {x});
  EXPECT_GT((d - b).abs().max().item<float>(), 1e-3f);
  EXPECT_LE((d - fresh()).abs().max().item<float>(), 1e-6f);
}

// The training gates' autograd functions (models/kernels/gru_gates.h) against the ATen expression
// of ConvGRUImpl::forward, through a whole ConvGRU: its output and the gradients of every input
// (hidden state, inputs, both context terms) and parameter. Two inputs as the update block's
// gru16 has, so that x's gradient joins from both consumers of [h, x].
TEST(ConvGRU, TrainingGatesMatchTheATenExpression) {
  torch::manual_seed(13);
  defom::models::ConvGRU gru(8, 12);
  const auto h = torch::randn({2, 8, 5, 7}), x1 = torch::randn({2, 4, 5, 7});
  const auto x2 = torch::randn({2, 8, 5, 7});
  const auto c0 = torch::randn({2, 16, 5, 7}), c1 = torch::randn({2, 8, 5, 7});
  const auto g = torch::randn({2, 8, 5, 7});
  struct Run {
    torch::Tensor out;
    std::vector<torch::Tensor> grads;
  };
  auto run = [&](KernelChoice choice, torch::Dtype dtype) {
    KernelsScope kernels(choice);
    for (auto& p : gru->parameters()) p.mutable_grad() = torch::Tensor();
    std::vector<torch::Tensor> in{h, x1, x2, c0, c1};
    for (auto& t : in) t = t.to(dtype).clone().requires_grad_();
    EXPECT_EQ(defom::models::gru_gates_path(torch::empty({2, 16, 5, 7}, dtype), in[3],
                                            torch::empty({2, 20, 5, 7}, dtype), in[0], in[4]),
              choice == KernelChoice::kAten || dtype != torch::kFloat32 ? KernelPath::kAten
                                                                        : KernelPath::kGeneric);
    auto out = gru->forward(in[0], {in[3], in[4]}, {in[1], in[2]});
    (out * g.to(dtype)).sum().backward();
    Run r{out.detach().to(torch::kFloat64), {}};
    for (auto& t : in) r.grads.push_back(t.grad().to(torch::kFloat64));
    for (auto& p : gru->parameters()) r.grads.push_back(p.grad().to(torch::kFloat64));
    return r;
  };
  // The exact values: the ATen expression in float64 (the parameters go there and back exactly).
  gru->to(torch::kFloat64);
  const Run exact = run(KernelChoice::kAten, torch::kFloat64);
  gru->to(torch::kFloat32);
  // Generic: the gates' kernels with ATen's tanh, as the ATen path (the AVX-512 tanh has its own
  // test).
  const Run mine = run(KernelChoice::kGeneric, torch::kFloat32);
  const Run aten = run(KernelChoice::kAten, torch::kFloat32);
  // Each float32 result is held to the ATen path's own error from the exact value, not to the
  // ATen path: the parameters' gradients are sums over the pixels that cancel (convr.bias: 70
  // terms to 0.24), so both paths' rounding, the convolutions' included, is a larger share of
  // them than of the terms, and oneDNN's kernels add in another order on each ISA (against the
  // ATen path itself the largest gradient difference was 1.9e-7 of that gradient's largest value
  // on the AVX-512 host, 4.4e-7 (convr.bias) with oneDNN held to AVX2). The kernel writes the
  // reference's (1 - z) h + z q where the ATen path calls lerp: a rounding or two apart, so the
  // bound is twice the ATen path's error, or two roundings (6e-8 each) of the largest value where
  // that error is smaller. Measured (the ratio printed): 1.0x on the AVX-512 host, 1.07x held to
  // AVX2; a 3e-6 relative error in the reset gate's h gradient fails on both (1e-6 passes).
  ASSERT_EQ(mine.grads.size(), aten.grads.size());
  ASSERT_EQ(exact.grads.size(), aten.grads.size());
  auto check = [](const torch::Tensor& m, const torch::Tensor& a, const torch::Tensor& e) {
    const double scale = e.abs().max().item<double>();
    const double err_mine = (m - e).abs().max().item<double>();
    const double err_aten = (a - e).abs().max().item<double>();
    EXPECT_LE(err_mine, 2.0 * std::max(err_aten, 6e-8 * scale))
        << "kernel " << err_mine << ", ATen " << err_aten << " of " << scale;
    return err_mine / std::max(err_aten, 6e-8 * scale);
  };
  const char* names[] = {"h", "x1", "x2", "c0", "c1"};
  double worst = check(mine.out, aten.out, exact.out);
  std::cout << "gru gates: output error " << worst << "x the bound's base";
  for (size_t i = 0; i < aten.grads.size(); ++i) {
    SCOPED_TRACE(i < 5 ? names[i] : gru->named_parameters()[i - 5].key().c_str());
    ASSERT_TRUE(mine.grads[i].defined() && aten.grads[i].defined() && exact.grads[i].defined());
    worst = std::max(worst, check(mine.grads[i], aten.grads[i], exact.grads[i]));
  }
  std::cout << ", largest over the gradients " << worst << "x\n";
}
