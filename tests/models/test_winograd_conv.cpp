// The F(4x4, 3x3) Winograd convolution (models/kernels/winograd_conv.cpp) against conv2d in
// float64: forward and the three gradients, on sizes that are and are not multiples of the tile.
#include <ATen/autocast_mode.h>
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "models/cpu_features.h"
#include "models/extractor.h"
#include "models/kernels/winograd_conv.h"
#include "models/kernels/winograd_transforms.h"
#include "precision_test_util.h"

namespace defom::models {
namespace {

double rel(const torch::Tensor& a, const torch::Tensor& ref) {
  return ((a.to(torch::kFloat64) - ref).norm() / ref.norm()).item<double>();
}

struct Shape {
  int64_t N, C, Co, H, W;
};

bool host_runs(KernelPath transforms) {
  return transforms == KernelPath::kGeneric ||
         (transforms == KernelPath::kAvx2 && host_has(Isa::kAvx2)) ||
         (transforms == KernelPath::kAvx512 && host_has(Isa::kAvx512Core));
}

// Each shape with the products on oneDNN's sgemm and on ATen's bmm, and with each variant of the
// tile transforms this CPU runs.
class WinogradConv
    : public ::testing::TestWithParam<std::tuple<Shape, WinogradProducts, KernelPath>> {};

TEST_P(WinogradConv, MatchesConv2dForwardAndBackward) {
  const auto s = std::get<0>(GetParam());
  WinogradProductsScope products(std::get<1>(GetParam()));
  if (winograd_products() != std::get<1>(GetParam()))
    GTEST_SKIP() << "this build has no oneDNN sgemm (libdnnl not found by CMake)";
  const KernelPath path = std::get<2>(GetParam());
  if (!host_runs(path))
    GTEST_SKIP() << "this CPU (" << isa_name(host_isa()) << ") cannot run the "
                 << kernel_path_name(path) << " transforms";
  winograd::TransformsScope transforms(path);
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

  // Measured on these shapes (AVX-512 host): forward 1.9e-7 to 1.4e-6 relative, input gradient
  // 4e-7 to 1.7e-6, weight gradient 2.9e-7 to 3.2e-6, bias gradient 3.5e-8 to 1.3e-7 (float32's
  // direct convolution: ~1e-6; F(4x4, 3x3)'s transform constants reach 8 and 1/24, and its error
  // grows with the channels: 3e-6 at 384). One coefficient off by 1e-3 gives 2.6e-3.
  ASSERT_EQ(y.sizes(), yd.sizes());
  std::printf("relative errors: y %.2g, dx %.2g, dw %.2g, db %.2g\n", rel(y, yd), rel(g[0], gd[0]),
              rel(g[1], gd[1]), rel(g[2], gd[2]));
  EXPECT_LT(rel(y, yd), 5e-6);
  EXPECT_LT(rel(g[0], gd[0]), 5e-6);
  EXPECT_LT(rel(g[1], gd[1]), 5e-6);
  EXPECT_LT(rel(g[2], gd[2]), 5e-6);
}

INSTANTIATE_TEST_SUITE_P(
    Shapes, WinogradConv,
    ::testing::Combine(::testing::Values(Shape{2, 32, 48, 16, 24},  // whole tiles
                                         Shape{1, 40, 32, 13, 18},  // partial tiles
                                         Shape{3, 33, 35, 5, 7},    // partial, odd channels
                                         Shape{1, 64, 64, 1, 30},   // one row
                                         Shape{2, 8, 16, 3, 2},     // narrower than a tile
                                         // two chunks of tiles, frequency planes streamed
                                         // (rows of 23 tiles: partial 64-byte blocks)
                                         Shape{2, 96, 64, 64, 92},
                                         Shape{2, 64, 32, 32, 64}),  // streamed, whole blocks
                       ::testing::Values(WinogradProducts::kOneDnn, WinogradProducts::kAten),
                       ::testing::Values(KernelPath::kGeneric, KernelPath::kAvx2,
                                         KernelPath::kAvx512)),
    [](const auto& info) {  // e.g. N2_C32_Co48_16x24_onednn_avx512
      const Shape& s = std::get<0>(info.param);
      return "N" + std::to_string(s.N) + "_C" + std::to_string(s.C) + "_Co" + std::to_string(s.Co) +
             "_" + std::to_string(s.H) + "x" + std::to_string(s.W) +
             (std::get<1>(info.param) == WinogradProducts::kOneDnn ? "_onednn_" : "_bmm_") +
             kernel_path_name(std::get<2>(info.param));
    });

// The bias gradient comes from the weight gradient's tile sums when both are asked for, and from
// gy itself when the weights are frozen: the same sums either way.
TEST(WinogradConv, BiasGradientWithAndWithoutTheWeights) {
  torch::manual_seed(11);
  const auto x = torch::randn({2, 48, 20, 36});
  const auto w = torch::randn({40, 48, 3, 3}) / std::sqrt(9.0 * 48);
  const auto gy = torch::randn({2, 40, 20, 36});
  const auto expected = gy.to(torch::kFloat64).sum({0, 2, 3});
  for (const bool weights : {true, false}) {
    const auto wg = w.clone().requires_grad_(weights);
    const auto b = torch::randn({40}).requires_grad_();
    const auto y = conv3x3_winograd(x, wg, b);
    const auto gb = weights ? torch::autograd::grad({y}, {wg, b}, {gy})[1]
                            : torch::autograd::grad({y}, {b}, {gy})[0];
    std::printf("bias gradient %s the weights: relative error %.2g\n", weights ? "with" : "without",
                rel(gb, expected));
    EXPECT_LT(rel(gb, expected), 5e-7);  // measured 1e-7 and 1.5e-7 (float32 sums of 1440)
  }
}

// The backward computes each gradient asked for alone as it does all three together (one adjoint
// transform of gy serves the input and the weight gradients): a frozen input (the weights'
// gradient only) and frozen weights (the input's only) get the same values.
TEST(WinogradConv, GradientsAloneAsTogether) {
  torch::manual_seed(12);
  const auto x = torch::randn({2, 48, 20, 36});
  const auto w = torch::randn({40, 48, 3, 3}) / std::sqrt(9.0 * 48);
  const auto b = torch::randn({40});
  const auto gy = torch::randn({2, 40, 20, 36});
  const auto grads = [&](bool gx, bool gw) {
    const auto xg = x.clone().requires_grad_(gx);
    const auto wg = w.clone().requires_grad_(gw);
    const auto bg = b.clone().requires_grad_();
    std::vector<torch::Tensor> in;
    if (gx) in.push_back(xg);
    if (gw) in.push_back(wg);
    in.push_back(bg);
    return torch::autograd::grad({conv3x3_winograd(xg, wg, bg)}, in, {gy});
  };
  const auto all = grads(true, true);
  const auto only_x = grads(true, false);
  const auto only_w = grads(false, true);
  // The same operations in the same order: measured equal; 1e-7 leaves room for a product kernel
  // that rounds differently with another buffer's alignment (the Winograd error itself is 1e-6).
  EXPECT_LT(rel(only_x[0], all[0].to(torch::kFloat64)), 1e-7);
  EXPECT_LT(rel(only_x[1], all[2].to(torch::kFloat64)), 1e-7);
  EXPECT_LT(rel(only_w[0], all[1].to(torch::kFloat64)), 1e-7);
  EXPECT_LT(rel(only_w[1], all[2].to(torch::kFloat64)), 1e-7);
}

// The transforms run the highest variant the CPU has (a dispatch on the CPU model instead of its
// features once ran the SSE2 code on every CPU but one), each variant is its own code, and a
// variant the CPU lacks is refused.
TEST(WinogradConv, TransformsFollowTheCpu) {
  const KernelPath expected = host_has(Isa::kAvx512Core) ? KernelPath::kAvx512
                              : host_has(Isa::kAvx2)     ? KernelPath::kAvx2
                                                         : KernelPath::kGeneric;
  std::cout << "Winograd transforms: " << kernel_path_name(winograd::transforms_path()) << " on "
            << isa_name(host_isa()) << "\n";
  EXPECT_EQ(winograd::transforms_path(), expected);
  {
    KernelsScope generic(KernelChoice::kGeneric);
    EXPECT_EQ(winograd::transforms_path(), KernelPath::kGeneric);
  }
  {
    winograd::TransformsScope forced(KernelPath::kGeneric);
    EXPECT_EQ(winograd::transforms_path(), KernelPath::kGeneric);
  }
  EXPECT_EQ(winograd::transforms_path(), expected);
#if defined(__x86_64__)
  EXPECT_NE(winograd::avx2_transforms().input_row, winograd::generic_transforms().input_row);
  EXPECT_NE(winograd::avx512_transforms().input_row, winograd::avx2_transforms().input_row);
#endif
  if (!host_has(Isa::kAvx512Core)) {
    EXPECT_THROW(winograd::TransformsScope(KernelPath::kAvx512), std::invalid_argument);
  }
  EXPECT_THROW(winograd::transforms(KernelPath::kAten), std::invalid_argument);
}

// Where the products run: oneDNN by default when the build found it, ATen's bmm when forced.
TEST(WinogradConv, ProductsOnOneDnnByDefault) {
#if DEFOM_HAVE_DNNL_SGEMM
  EXPECT_EQ(winograd_products(), WinogradProducts::kOneDnn);
#else
  EXPECT_EQ(winograd_products(), WinogradProducts::kAten);
#endif
  {
    WinogradProductsScope aten(WinogradProducts::kAten);
    EXPECT_EQ(winograd_products(), WinogradProducts::kAten);
  }
}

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
  // The channel threshold, on the input and on the output side.
  const int64_t channels = winograd_min_channels();
  EXPECT_EQ(channels,
            host_has(Isa::kAvx2) && winograd_products() == WinogradProducts::kOneDnn ? 32 : 96);
  const int64_t below = channels - 1;
  EXPECT_FALSE(
      winograd_is_faster(torch::randn({2, below, 16, 64}), torch::randn({96, below, 3, 3})));
  EXPECT_FALSE(winograd_is_faster(x, torch::randn({below, 96, 3, 3})));
  EXPECT_TRUE(winograd_is_faster(torch::randn({2, channels, 16, 64}),
                                 torch::randn({channels, channels, 3, 3})));
  // The tile threshold: one row of tiles fewer than it is refused, exactly it is taken.
  const int64_t tiles = winograd_min_tiles();
  EXPECT_EQ(tiles,
            host_has(Isa::kAvx2) && winograd_products() == WinogradProducts::kOneDnn ? 64 : 128);
  EXPECT_TRUE(winograd_is_faster(torch::randn({1, 96, 4, 4 * tiles}), w));
  EXPECT_FALSE(winograd_is_faster(torch::randn({1, 96, 4, 4 * tiles - 4}), w));
  {
    WinogradProductsScope aten(WinogradProducts::kAten);  // the AVX2-timed threshold
    EXPECT_EQ(winograd_min_tiles(), 128);
    EXPECT_EQ(winograd_min_channels(), 96);
    EXPECT_FALSE(winograd_is_faster(torch::randn({2, 96, 16, 60}), w));  // 120 tiles
  }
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

// A narrow output (the disparity heads' 256 -> 1) as one product over the channels for the nine
// taps and their shifted sum: against conv2d in float64, forward and the three gradients, at the
// borders (rows and columns of one) too, with the products on oneDNN and on ATen; conv3x3 takes
// it only under the scope.
TEST(WinogradConv, NarrowOutputsByTheTapsProduct) {
  torch::manual_seed(3);
  for (const auto products : {WinogradProducts::kOneDnn, WinogradProducts::kAten}) {
    WinogradProductsScope scope(products);
    if (winograd_products() != products) continue;  // a build without oneDNN's sgemm
    for (const Shape s : {Shape{2, 256, 1, 16, 32}, Shape{1, 40, 3, 5, 7}, Shape{2, 8, 1, 1, 9},
                          Shape{1, 16, 4, 9, 1}}) {
      for (const bool bias : {true, false}) {
        SCOPED_TRACE(::testing::Message()
                     << (products == WinogradProducts::kOneDnn ? "oneDNN" : "ATen") << ", Co "
                     << s.Co << " " << s.H << "x" << s.W << (bias ? " with" : " without")
                     << " bias");
        const auto x = torch::randn({s.N, s.C, s.H, s.W}).requires_grad_();
        const auto w = (torch::randn({s.Co, s.C, 3, 3}) / std::sqrt(9.0 * s.C)).requires_grad_();
        const auto b = bias ? torch::randn({s.Co}).requires_grad_() : torch::Tensor();
        ASSERT_TRUE(taps_product_applies(x, w));
        const auto y = conv3x3_taps_product(x, w, b);
        const auto gy = torch::randn_like(y);
        std::vector<torch::Tensor> in{x, w};
        if (bias) in.push_back(b);
        const auto g = torch::autograd::grad({y}, in, {gy});
        std::vector<torch::Tensor> ind;
        for (const auto& t : in) ind.push_back(t.detach().to(torch::kFloat64).requires_grad_());
        const auto yd = torch::conv2d(ind[0], ind[1], bias ? ind[2] : torch::Tensor(), 1, 1);
        const auto gd = torch::autograd::grad({yd}, ind, {gy.to(torch::kFloat64)});
        // float32's direct convolution, for scale.
        const auto yf = torch::conv2d(in[0], in[1], bias ? in[2] : torch::Tensor(), 1, 1);
        const auto gf = torch::autograd::grad({yf}, in, {gy});
        ASSERT_EQ(y.sizes(), yd.sizes());
        std::printf(
            "taps product, Co %ld: y %.2g, dx %.2g, dw %.2g, db %.2g (direct: %.2g %.2g "
            "%.2g %.2g)\n",
            static_cast<long>(s.Co), rel(y, yd), rel(g[0], gd[0]), rel(g[1], gd[1]),
            bias ? rel(g[2], gd[2]) : 0.0, rel(yf, yd), rel(gf[0], gd[0]), rel(gf[1], gd[1]),
            bias ? rel(gf[2], gd[2]) : 0.0);
        // Measured (AVX-512 host): y, dx, dw 2.5e-8 to 3.1e-7, as float32's direct convolution
        // (2.5e-8 to 5.5e-7); db, the sum of gy, 2.2e-6 at 1024 values as the direct one's 2.1e-6.
        // The other CPU kind sums in another order, to the same size of error.
        EXPECT_LT(rel(y, yd), 6e-7);
        EXPECT_LT(rel(g[0], gd[0]), 6e-7);
        EXPECT_LT(rel(g[1], gd[1]), 6e-7);
        if (bias) {
          EXPECT_LT(rel(g[2], gd[2]), 4.5e-6);
        }
      }
    }
  }
  const auto x = torch::randn({2, 64, 8, 12});
  const auto w = torch::randn({1, 64, 3, 3});
  EXPECT_FALSE(taps_product_applies(x, torch::randn({kTapsProductMaxOutputs + 1, 64, 3, 3})));
  EXPECT_FALSE(taps_product_applies(x.to(torch::kFloat64), w.to(torch::kFloat64)));
  EXPECT_FALSE(taps_product_applies(x, torch::randn({1, 64, 1, 1})));
  EXPECT_TRUE(torch::equal(conv3x3(x, w, {}), torch::conv2d(x, w, {}, 1, 1)));  // off
  WinogradScope on(true);
  EXPECT_TRUE(torch::equal(conv3x3(x, w, {}), conv3x3_taps_product(x, w, {})));
  EXPECT_FALSE(torch::equal(conv3x3(x, w, {}), torch::conv2d(x, w, {}, 1, 1)));
}

// conv_forward: a module's forward, Winograd only for plain 3x3 convolutions (stride 1, padding
// 1, no dilation, one group) under a WinogradScope.
TEST(WinogradConv, ConvForwardTakesOnlyPlain3x3Modules) {
  namespace nn = torch::nn;
  const auto x = torch::randn({2, 96, 32, 64});
  auto plain = nn::Conv2d(nn::Conv2dOptions(96, 96, 3).padding(1));
  auto strided = nn::Conv2d(nn::Conv2dOptions(96, 96, 3).padding(1).stride(2));
  auto dilated = nn::Conv2d(nn::Conv2dOptions(96, 96, 3).padding(1).dilation(2));
  auto unpadded = nn::Conv2d(nn::Conv2dOptions(96, 96, 3));
  auto grouped = nn::Conv2d(nn::Conv2dOptions(96, 96, 3).padding(1).groups(2));
  auto reflect = nn::Conv2d(nn::Conv2dOptions(96, 96, 3).padding(1).padding_mode(torch::kReflect));
  auto wide = nn::Conv2d(nn::Conv2dOptions(96, 96, 5).padding(2));
  torch::NoGradGuard ng;
  EXPECT_TRUE(torch::equal(conv_forward(*plain, x), plain(x)));  // off: the module's forward
  WinogradScope on(true);
  const auto y = conv_forward(*plain, x);
  EXPECT_FALSE(torch::equal(y, plain(x)));
  EXPECT_TRUE(torch::equal(y, conv3x3_winograd(x, plain->weight, plain->bias)));
  for (auto* m :
       {strided.get(), dilated.get(), unpadded.get(), grouped.get(), reflect.get(), wide.get()}) {
    EXPECT_TRUE(torch::equal(conv_forward(*m, x), m->forward(x)));
  }
}

// The encoders run their plain 3x3 convolutions through conv_forward: under the scope their
// outputs move by Winograd's rounding only.
TEST(WinogradConv, EncodersTakeItUnderTheScope) {
  torch::manual_seed(0);
  BasicEncoder fnet(0, 256, "instance", 2);
  MultiBasicEncoder cnet(0, std::vector<int>{128, 128, 128}, "batch", 2, 0.0);
  fnet->eval();
  cnet->eval();
  torch::NoGradGuard ng;
  const auto image = torch::randn({1, 3, 32, 64});
  auto run = [&] {
    std::vector<torch::Tensor> out{fnet->forward(image, {})};
    for (auto& level : cnet->forward(image, {}, 3))
      for (auto& t : level) out.push_back(t);
    return out;
  };
  const auto direct = run();
  WinogradScope on(true);
  WinogradEverywhereScope everywhere;
  const auto wino = run();
  ASSERT_EQ(direct.size(), wino.size());
  for (size_t i = 0; i < direct.size(); ++i) {
    const double e = rel(wino[i], direct[i]);
    std::cout << "encoder output " << i << ": relative difference " << e << "\n";
    EXPECT_GT(e, 0.0) << i;  // Winograd was taken
    EXPECT_LT(e, 2e-5) << i;
  }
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

// The transformed filters are kept from a weight's second use (the update block's convolutions run
// once per iteration) while the weight is unchanged: an in-place change (version) or new data
// (set_data) recompute them, and the gradients of a weight used three times are conv2d's. Bounds:
// the suite's Winograd-against-float64 5e-6 (measured here 1.8e-6 for three chained convolutions,
// 1.3e-6 for their weight gradient, 1.1e-6 for one, on the AVX-512 host); a stale transform is
// off by O(1).
// y = three chained 3x3 convolutions of x with w (padding 1), in float64, and dy/dw of
// y.square().sum(): what three iterations' Winograd convolutions are checked against.
std::pair<torch::Tensor, torch::Tensor> three_uses_float64(const torch::Tensor& x,
                                                           const torch::Tensor& w) {
  const auto wd = w.detach().to(torch::kFloat64).contiguous().requires_grad_();
  auto yd = x.to(torch::kFloat64);
  for (int i = 0; i < 3; ++i) yd = torch::conv2d(yd, wd, {}, 1, 1);
  const auto gd = torch::autograd::grad({yd.square().sum()}, {wd})[0];
  return {yd, gd};
}

TEST(WinogradConv, FilterTransformsKeptWhileTheWeightIsUnchanged) {
  torch::manual_seed(3);
  const auto x = torch::randn({1, 16, 12, 12});
  auto w = (torch::randn({16, 16, 3, 3}) * 0.2).requires_grad_();
  const auto reference = [&](const torch::Tensor& weight) {
    return torch::conv2d(x.to(torch::kFloat64), weight.detach().to(torch::kFloat64), {}, 1, 1);
  };
  const int64_t t0 = winograd_filter_transforms();
  // Three uses in a row, as three iterations: two transforms (the first use does not keep it).
  auto y = x;
  for (int i = 0; i < 3; ++i) y = conv3x3_winograd(y, w, {});
  EXPECT_EQ(winograd_filter_transforms() - t0, 2);
  const auto gw = torch::autograd::grad({y.square().sum()}, {w})[0];
  EXPECT_EQ(winograd_filter_transforms() - t0, 4);  // the input gradient's U^T likewise
  {
    const auto [yd, gd] = three_uses_float64(x, w);
    EXPECT_LT(rel(y, yd), 5e-6);
    EXPECT_LT(rel(gw, gd), 5e-6);
  }
  EXPECT_LT(rel(conv3x3_winograd(x, w, {}), reference(w)), 5e-6);
  EXPECT_EQ(winograd_filter_transforms() - t0, 4);  // a hit
  {
    torch::NoGradGuard ng;
    w.mul_(-1);  // in place: a new version
  }
  EXPECT_LT(rel(conv3x3_winograd(x, w, {}), reference(w)), 5e-6);
  EXPECT_EQ(winograd_filter_transforms() - t0, 5);
  conv3x3_winograd(x, w, {});
  w.set_data(torch::randn({16, 16, 3, 3}));  // new data, the same version
  EXPECT_LT(rel(conv3x3_winograd(x, w, {}), reference(w)), 5e-6);
  const int64_t t1 = winograd_filter_transforms();
  clear_winograd_filter_cache();
  conv3x3_winograd(x, w, {});
  EXPECT_EQ(winograd_filter_transforms() - t1, 1);
}

// The same for a channels-last weight (a bf16 channels-last model's master weights, which its
// wide convolutions take to fp32 Winograd): kept, not transformed at every use; the values and
// gradients within the bound above.
TEST(WinogradConv, FilterTransformsKeptForAChannelsLastWeight) {
  torch::manual_seed(4);
  const auto x = torch::randn({1, 16, 12, 12});
  auto w = (torch::randn({16, 16, 3, 3}) * 0.2)
               .contiguous(torch::MemoryFormat::ChannelsLast)
               .requires_grad_();
  ASSERT_FALSE(w.is_contiguous());
  const int64_t t0 = winograd_filter_transforms();
  auto y = x;
  for (int i = 0; i < 3; ++i) y = conv3x3_winograd(y, w, {});
  EXPECT_EQ(winograd_filter_transforms() - t0, 2);
  const auto gw = torch::autograd::grad({y.square().sum()}, {w})[0];
  EXPECT_EQ(winograd_filter_transforms() - t0, 4);
  const auto [yd, gd] = three_uses_float64(x, w);
  EXPECT_LT(rel(y, yd), 5e-6);
  EXPECT_LT(rel(gw, gd), 5e-6);
}

// A bf16 model (CPU autocast to bf16, model.winograd auto) sends its wide 3x3 convolutions and the
// disparity heads' narrow one to the fp32 kernels, with the fp32 master weights, and rounds only
// their output to bf16; the rest run as autocast runs them.
TEST(WinogradConv, Bf16ModelTakesFp32KernelsWhereFaster) {
  DEFOM_SKIP_WHERE_BF16_CANNOT_RUN();
  struct Bf16Autocast {
    Bf16Autocast() {
      at::autocast::set_cpu_enabled(true);
      at::autocast::set_autocast_cpu_dtype(at::kBFloat16);
    }
    ~Bf16Autocast() {
      at::autocast::set_cpu_enabled(false);
      at::autocast::clear_cache();
    }
  };
  const auto beats = [](std::vector<int64_t> x, int64_t co) {
    return winograd_beats_bf16(torch::empty(x, torch::kBFloat16), torch::empty({co, x[1], 3, 3}));
  };
  if (host_has(Isa::kAvx512CoreBf16)) {  // the measured rule (winograd_conv.h)
    EXPECT_TRUE(beats({2, 384, 64, 128}, 256));
    EXPECT_TRUE(beats({2, 128, 64, 128}, 127));
    EXPECT_TRUE(beats({2, 384, 32, 64}, 256));
    EXPECT_FALSE(beats({2, 256, 16, 32}, 256));  // 64 tiles
    EXPECT_FALSE(beats({4, 96, 128, 256}, 96));
    EXPECT_FALSE(beats({2, 64, 64, 128}, 64));
  } else {  // bf16 emulated: fp32's rule
    const auto x = torch::empty({2, 64, 64, 128});
    const auto w = torch::empty({64, 64, 3, 3});
    EXPECT_EQ(winograd_beats_bf16(x.to(torch::kBFloat16), w), winograd_is_faster(x, w));
  }

  torch::manual_seed(5);
  const WinogradScope on(true);
  // Errors from float64 on the same bf16 input and fp32 weights, gy rounded to bf16 for both.
  // Measured here: the output 1.65e-3 (one rounding to bf16, a floor the same on every CPU) and
  // the weight gradient 1.2e-7-3.1e-6 (fp32's) through the fp32 kernels, against 2.3e-3 and
  // 1.7e-3 for the bf16 convolution (its weights and gradients rounded too: broken once, both
  // fail); bounds between.
  for (const int64_t co : {int64_t{128}, int64_t{1}}) {  // Winograd, the taps product
    const auto x = torch::randn({1, 128, 64, 64}).to(torch::kBFloat16);
    const auto w = (torch::randn({co, 128, 3, 3}) / std::sqrt(9.0 * 128)).requires_grad_();
    const auto b = torch::randn({co}).requires_grad_();
    const auto gy = torch::randn({1, co, 64, 64}).to(torch::kBFloat16);
    torch::Tensor y, gw;
    {
      Bf16Autocast autocast;
      y = conv3x3(x, w, b);
    }
    EXPECT_EQ(y.scalar_type(), torch::kBFloat16) << co;
    gw = torch::autograd::grad({y}, {w}, {gy})[0];
    const auto wd = w.detach().to(torch::kFloat64).requires_grad_();
    const auto yd = torch::conv2d(x.to(torch::kFloat64), wd, b.detach().to(torch::kFloat64), 1, 1);
    const auto gd = torch::autograd::grad({yd}, {wd}, {gy.to(torch::kFloat64)})[0];
    std::printf("bf16 model, 128 -> %ld: output %.3g, weight gradient %.3g from float64\n",
                static_cast<long>(co), rel(y, yd), rel(gw, gd));
    EXPECT_LT(rel(y, yd), 2e-3) << co;
    EXPECT_LT(rel(gw, gd), 1e-4) << co;
  }
  // Narrow channels stay bf16: autocast's own convolution, to the bit; so does every shape in a
  // forward without autograd (inference, validation).
  const auto x = torch::randn({2, 64, 32, 64}).to(torch::kBFloat16);
  const auto w = torch::randn({64, 64, 3, 3}) / 24;
  const auto xw = torch::randn({1, 128, 64, 64}).to(torch::kBFloat16);
  const auto ww = torch::randn({128, 128, 3, 3}) / 34;
  Bf16Autocast autocast;
  const auto y = conv3x3(x, w, {});
  EXPECT_EQ(y.scalar_type(), torch::kBFloat16);
  EXPECT_TRUE(torch::equal(y, torch::conv2d(x, w, {}, 1, 1)));
  torch::NoGradGuard no_grad;
  EXPECT_TRUE(torch::equal(conv3x3(xw, ww, {}), torch::conv2d(xw, ww, {}, 1, 1)));
}

}  // namespace
}  // namespace defom::models
