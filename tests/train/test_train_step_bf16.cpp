// model.precision bf16 in training (autocast for convolutions and matrix products, fp32 master
// weights, loss and disparity): one step of the full ViT-S model against the same step in fp32.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <string>
#include <tuple>
#include <vector>

#include "models/defom_stereo.h"
#include "models/fill.h"
#include "precision_test_util.h"
#include "train/step.h"

using namespace defom;

namespace {

struct StepResult {
  train::StepStats stats;
  std::map<std::string, torch::Tensor> grads, params;
};

StepResult one_step(Precision precision, const torch::Tensor& left, const torch::Tensor& right,
                    const torch::Tensor& gt, const torch::Tensor& valid) {
  ModelConfig cfg;  // the full DEFOM-Stereo ViT-S
  cfg.precision = precision;
  models::DEFOMStereo model(cfg);
  models::fill_deterministic(*model);
  model->train();
  model->freeze_bn();
  auto opt = train::make_adamw(model, 2e-4, 1e-5);
  torch::manual_seed(1);  // the same drop-path draws in both steps
  StepResult r;
  r.stats = train::train_step(model, *opt, left, right, gt, valid, 4, 2, 2e-4, 1.0);
  for (const auto& [name, p] : model->unique_named_parameters(/*trainable_only=*/true)) {
    if (p.grad().defined()) r.grads[name] = p.grad().clone();
    r.params[name] = p.detach().clone();
  }
  return r;
}

}  // namespace

TEST(TrainStepBf16, GradientsStayNearTheFp32Steps) {
  DEFOM_SKIP_WHERE_BF16_CANNOT_RUN();
  torch::manual_seed(7);
  const auto left = torch::rand({1, 3, 64, 128}) * 255;
  const auto right = torch::roll(left, -24, 3);  // a 24 px disparity but at the border
  const auto gt = torch::full({1, 1, 64, 128}, 24.0);
  const auto valid = torch::ones({1, 64, 128});
  const auto fp32 = one_step(Precision::fp32, left, right, gt, valid);
  const auto bf16 = one_step(Precision::bf16, left, right, gt, valid);
  const double dloss = std::abs(bf16.stats.loss - fp32.stats.loss) / fp32.stats.loss;
  const double dnorm = std::abs(bf16.stats.grad_norm - fp32.stats.grad_norm) / fp32.stats.grad_norm;
  // The whole gradient (every trainable tensor, after clipping) as one vector.
  double diff2 = 0, ref2 = 0, worst = 0, largest = 0;
  std::string worst_name;
  std::vector<std::tuple<std::string, double, double>> per_tensor;  // name, relative error, norm
  ASSERT_EQ(fp32.grads.size(), bf16.grads.size());
  for (const auto& [name, g] : fp32.grads) {
    ASSERT_TRUE(bf16.grads.count(name)) << name;
    const auto& gb = bf16.grads.at(name);
    // Master weights and their gradients stay fp32.
    ASSERT_EQ(gb.scalar_type(), torch::kFloat32) << name;
    ASSERT_EQ(bf16.params.at(name).scalar_type(), torch::kFloat32) << name;
    const double d = (gb.to(torch::kFloat64) - g.to(torch::kFloat64)).norm().item<double>();
    const double n = g.to(torch::kFloat64).norm().item<double>();
    diff2 += d * d;
    ref2 += n * n;
    largest = std::max(largest, n);
    per_tensor.emplace_back(name, n > 0 ? d / n : 0.0, n);
  }
  // Per tensor, among those whose gradient is not ~0 (>= 1e-3 of the largest tensor's norm: a
  // bias before a normalisation has a gradient of rounding noise only).
  for (const auto& [name, rel, n] : per_tensor) {
    if (n >= 1e-3 * largest && rel > worst) {
      worst = rel;
      worst_name = name;
    }
  }
  const double dgrad = std::sqrt(diff2 / ref2);
  double dpred = 0;  // mean |d_bf16 - d_fp32| over the iterations' predictions, px
  ASSERT_EQ(fp32.stats.predictions.size(), bf16.stats.predictions.size());
  for (size_t i = 0; i < fp32.stats.predictions.size(); ++i) {
    dpred += (bf16.stats.predictions[i] - fp32.stats.predictions[i]).abs().mean().item<double>() /
             fp32.stats.predictions.size();
  }
  std::printf(
      "bf16 vs fp32 step: predictions %.3f px apart (mean), loss %.3g, gradient norm %.3g, "
      "gradient %.3g relative (worst tensor: %s, %.3g)\n",
      dpred, dloss, dnorm, dgrad, worst_name.c_str(), worst);
  EXPECT_GT(dloss, 0.0);  // it really ran in bf16
  // Measured on an AVX2 host (ATen's bf16 kernels): predictions 1.05 px apart, loss 3.5e-3,
  // gradient norm 1.4e-2, the whole gradient 0.28 of its norm. That last is large, and it is
  // bf16's own: DAv2 in bf16 moves the initial disparity by ~1 px (TestModeGoldenBf16 sees
  // 0.45 px at the end of a test-mode forward), which flips the sign of the L1 loss's gradient
  // at 4 % of the pixels, and the update blocks' weight gradients sum those signs. (An fp32
  // step whose left image is perturbed by 2^-9 relative noise moves the gradient by 1.8 %;
  // keeping the correlation fp32 or the disparity in bf16 changes none of these numbers by more
  // than 3 %.) So this bounds gross errors of the bf16 path - a lost or mis-scaled term, a
  // gradient not reaching a parameter, bf16 master weights - not bf16's rounding itself.
  EXPECT_LT(dpred, 2.0);
  EXPECT_LT(dloss, 1e-2);
  EXPECT_LT(dnorm, 5e-2);
  EXPECT_LT(dgrad, 0.4);
  // Per tensor, measured at most 0.72 (update_block.disp_head.conv2.bias; fnet's weights 0.62 to
  // 0.68). Doubling the upsampling mask's logits in the bf16 path only moves the whole gradient
  // from 0.276 to 0.268 but the mask heads' weights from 0.17-0.20 to 1.07-1.24.
  EXPECT_LT(worst, 0.9) << worst_name;
}
