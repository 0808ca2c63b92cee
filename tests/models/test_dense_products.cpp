// The frozen DINOv2's products on oneDNN's sgemm (models/kernels/dense_products.cpp) against
// float64, on the views the attention passes (transposed, sliced, permuted outputs), and where
// they must leave the products to ATen (a graph to record, another dtype, DEFOM_KERNELS=aten).
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "models/cpu_features.h"
#include "models/dinov2.h"
#include "models/kernels/dense_products.h"
#include "models/kernels/onednn_gemm.h"

namespace defom::models {
namespace {

double rel(const torch::Tensor& a, const torch::Tensor& ref) {
  return ((a.to(torch::kFloat64) - ref).norm() / ref.norm()).item<double>();
}

#define SKIP_WITHOUT_ONEDNN() \
  if (!have_onednn_sgemm()) GTEST_SKIP() << "this build has no oneDNN sgemm"

TEST(DenseProducts, LinearMatchesFloat64) {
  SKIP_WITHOUT_ONEDNN();
  torch::manual_seed(5);
  torch::nn::Linear lin(torch::nn::LinearOptions(96, 160));
  for (auto& p : lin->parameters()) p.set_requires_grad(false);
  const auto x = torch::randn({3, 37, 96});
  ASSERT_TRUE(dense_products_on_onednn({x, lin->weight, lin->bias}));
  const auto y = linear_forward(*lin, x);
  const auto ref = torch::matmul(x.to(torch::kFloat64), lin->weight.to(torch::kFloat64).t()) +
                   lin->bias.to(torch::kFloat64);
  ASSERT_EQ(y.sizes(), ref.sizes());
  // float32 sums of 96 products: measured 1.7e-7 on AVX-512;
  // the bias dropped or the weight taken untransposed fails by O(1).
  std::printf("linear: relative error %.2g\n", rel(y, ref));
  EXPECT_LT(rel(y, ref), 5e-7);
  // A non-contiguous input (a transposed view) is read as its values.
  const auto xt = torch::randn({96, 20}).t();
  EXPECT_LT(rel(linear_forward(*lin, xt),
                torch::matmul(xt.to(torch::kFloat64), lin->weight.to(torch::kFloat64).t()) +
                    lin->bias.to(torch::kFloat64)),
            5e-7);
}

TEST(DenseProducts, BatchedMatmulOnTheAttentionsViews) {
  SKIP_WITHOUT_ONEDNN();
  torch::manual_seed(6);
  // q, k, v as DINOv2 slices them out of qkv (B, N, 3, heads, D): row stride 3 C.
  const int64_t B = 2, N = 29, H = 3, D = 16;
  const auto qkv = torch::randn({B, N, 3, H, D}).permute({2, 0, 3, 1, 4});
  const auto q = qkv[0], k = qkv[1], v = qkv[2];
  const auto kt = k.transpose(-2, -1);  // unit stride along its rows: op 'T'
  auto attn = torch::empty({B, H, 11, N});
  batched_matmul_out(attn, q.narrow(2, 7, 11), kt);
  const auto qd = q.to(torch::kFloat64), ktd = kt.to(torch::kFloat64);
  const double e = rel(attn, torch::matmul(qd.narrow(2, 7, 11), ktd));
  std::printf("q k^T: relative error %.2g\n", e);
  EXPECT_LT(e, 2e-7);  // measured 5.9e-8 on AVX-512 (sums of 16)
  // Into a permuted output: (B, N, heads, D) storage seen as (B, heads, N, D).
  auto out = torch::zeros({B, N, H, D});
  const auto p = torch::randn({B, H, N, N});
  batched_matmul_out(out.permute({0, 2, 1, 3}), p, v);
  const auto ref = torch::matmul(p.to(torch::kFloat64), v.to(torch::kFloat64));
  EXPECT_LT(rel(out.permute({0, 2, 1, 3}), ref), 2e-7);
}

TEST(DenseProducts, LeftToAtenWhereTheyMustBe) {
  torch::manual_seed(7);
  const auto x = torch::randn({4, 8});
  const auto w = torch::randn({8, 8});
  EXPECT_EQ(dense_products_on_onednn({x, w}), have_onednn_sgemm());
  // A graph to record: the gradient must reach w.
  const auto wg = w.clone().requires_grad_();
  EXPECT_FALSE(dense_products_on_onednn({x, wg}));
  {
    torch::NoGradGuard no_grad;  // no graph: oneDNN again
    EXPECT_EQ(dense_products_on_onednn({x, wg}), have_onednn_sgemm());
  }
  EXPECT_FALSE(dense_products_on_onednn({x.to(torch::kBFloat16), w}));
  EXPECT_FALSE(dense_products_on_onednn({x.to(torch::kFloat64), w}));
  {
    KernelsScope aten(KernelChoice::kAten);
    EXPECT_FALSE(dense_products_on_onednn({x, w}));
  }
  // With autograd the linear layer is ATen's, gradients and all.
  torch::nn::Linear lin(8, 3);
  const auto y = linear_forward(*lin, x);
  ASSERT_TRUE(y.requires_grad());
  y.sum().backward();
  EXPECT_TRUE(lin->weight.grad().defined());
}

// The attention block by oneDNN (frozen, as DEFOMStereo holds it) and by ATen: the same result.
TEST(DenseProducts, FrozenAttentionMatchesAten) {
  SKIP_WITHOUT_ONEDNN();
  torch::manual_seed(8);
  Attention attn(64, 4);
  for (auto& p : attn->parameters()) p.set_requires_grad(false);
  const auto x = torch::randn({2, 50, 64});
  const auto y = attn->forward(x);  // grad mode on, no graph to record: oneDNN
  torch::Tensor ref;
  {
    KernelsScope aten(KernelChoice::kAten);
    ref = attn->forward(x);
  }
  // Measured 1.4e-7 on AVX-512; softmax and the sums in float32 either way.
  std::printf("attention against ATen's: relative difference %.2g\n",
              rel(y, ref.to(torch::kFloat64)));
  EXPECT_LT(rel(y, ref.to(torch::kFloat64)), 5e-7);
}

}  // namespace
}  // namespace defom::models
