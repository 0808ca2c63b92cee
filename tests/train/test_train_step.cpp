// The training recipe against the reference: the one-cycle schedule, the sequence loss, one full
// training step of the ViT-S model with BatchNorm frozen, and two consecutive steps with BatchNorm
// training (loss, metrics, gradient norm, clipped gradients, the AdamW update, running
// statistics).
#include <gtest/gtest.h>

#include <iostream>

#include "golden.h"
#include "models/defom_stereo.h"
#include "models/fill.h"
#include "models/kernels/winograd_conv.h"
#include "train/loss.h"
#include "train/schedule.h"
#include "train/step.h"
#include "train/train_test_util.h"

using namespace defom;
using defom::testing::golden_json;
using defom::testing::golden_tensors;
using defom::testing::max_abs_error;
using defom::testing::rel_error;

TEST(OneCycle, MatchesPyTorchSchedule) {
  DEFOM_REQUIRE_GOLDEN();
  auto j = golden_json("numbers.json").at("onecycle");
  train::OneCycleSchedule s(j.at("max_lr"), j.at("total_steps"), j.at("pct_start"));
  const auto steps = j.at("steps").get<std::vector<int64_t>>();
  const auto lrs = j.at("lr_before_step").get<std::vector<double>>();
  for (size_t i = 0; i < steps.size(); ++i) {
    EXPECT_NEAR(s.lr(steps[i]), lrs[i], 1e-12 + 1e-9 * lrs[i]) << "step " << steps[i];
  }
  EXPECT_THROW(s.lr(j.at("total_steps").get<int64_t>()), std::out_of_range);
}

TEST(SequenceLoss, MatchesReference) {
  DEFOM_REQUIRE_GOLDEN();
  auto j = golden_json("sequence_loss.json");
  auto g = golden_tensors("sequence_loss.pt");
  std::vector<torch::Tensor> preds;
  for (int i = 0; g.count("pred" + std::to_string(i)); ++i)
    preds.push_back(g["pred" + std::to_string(i)]);
  auto out = train::sequence_loss(preds, g["gt"], g["valid"], j.at("loss_gamma"), j.at("max_flow"));
  EXPECT_LT(rel_error(out.loss.reshape({1}), g["loss"]), 1e-6);
  const auto& m = j.at("metrics");
  EXPECT_NEAR(out.metrics.epe, m.at("epe").get<double>(), 1e-6);
  EXPECT_NEAR(out.metrics.px1, m.at("1px").get<double>(), 1e-6);
  EXPECT_NEAR(out.metrics.px3, m.at("3px").get<double>(), 1e-6);
  EXPECT_NEAR(out.metrics.px5, m.at("5px").get<double>(), 1e-6);
}

TEST(SequenceLoss, RefusesNonFinitePredictions) {
  auto gt = torch::ones({1, 1, 4, 4});
  auto bad = gt.clone();
  bad[0][0][1][1] = std::numeric_limits<float>::quiet_NaN();
  EXPECT_THROW(train::sequence_loss({bad}, gt, torch::ones({1, 1, 4, 4})), std::invalid_argument);
}

namespace {

// ||(ours - before) - (ref - ref_before)|| / ||ref - ref_before||: the error of this step's
// update relative to the update itself (a parameter moves by ~lr per step, far below its own
// scale, so comparing parameters would hide a missing or mis-scaled step).
double update_error(const torch::Tensor& ours, const torch::Tensor& before,
                    const torch::Tensor& ref, const torch::Tensor& ref_before) {
  auto u_ours = ours.to(torch::kFloat64) - before.to(torch::kFloat64);
  auto u_ref = ref.to(torch::kFloat64) - ref_before.to(torch::kFloat64);
  return ((u_ours - u_ref).norm() / u_ref.norm()).item<double>();
}

std::map<std::string, torch::Tensor> parameters_of(models::DEFOMStereo& model) {
  std::map<std::string, torch::Tensor> params;
  for (auto& p : model->named_parameters()) params[p.key()] = p.value();
  for (auto& b : model->named_buffers()) params[b.key()] = b.value();
  return params;
}

// The bounds, from what this build measures against the golden files (printed by the tests).
// Loss and gradient norm agree to <= 3e-7 relative in every step. A first step's clipped
// gradients agree to <= 4.6e-5 of their largest element (1.4e-4 for
// depth_feat.projects.0.weight, whose terms cancel), its updates to <= 1.7e-3 of their norm.
// After the first AdamW update the gradients of convolutions followed by a normalisation become
// ill-conditioned: our own two-step run with 1 and with 2 threads differs by 5.1e-3 on
// cnet.conv08.conv.weight and 5e-4 on fnet.conv1.weight, as much as we differ from the
// reference there (5.1e-3, 3.8e-4), so later steps get that bound. A skipped optimizer step or
// a learning rate off by 1 % moves every update by >= 1e-2.
// Those numbers are from a host with AVX-512. On a host with AVX2 only, oneDNN runs other
// convolution kernels, which round differently, and the ill-conditioning shows from the first
// step: measured there (same build, same threads) first-step gradients 4.6e-3 of their largest
// element (cnet.layer1.0.norm1.bias) and updates 3.3e-2 of their norm (fnet.conv1.weight),
// second-step gradients and updates 3.3e-2, running statistics 1.7e-5, while loss and gradient
// norm still agree to 5e-5. On such a host the gradient and update bounds are 5e-2 and the
// statistics' 5e-5: a skipped or mis-scaled step (error ~1) still fails, a 1 % learning-rate
// error does not.
constexpr double kLossTol = 1e-4;
const double kStatTol = defom::testing::avx512_host() ? 1e-5 : 5e-5;
double grad_tol(int step) {
  return defom::testing::avx512_host() ? (step == 0 ? 2e-4 : 1e-2) : 5e-2;
}
double update_tol(int step) {
  return defom::testing::avx512_host() ? (step == 0 ? 2.5e-3 : 5e-3) : 5e-2;
}

// Checks one recorded step `prefix` ("" or "step0." ...) of golden `g` after `stats`; `before`
// holds the parameters before the step, `ref_before` the reference's.
void expect_step_matches(const train::StepStats& stats, models::DEFOMStereo& model,
                         std::map<std::string, torch::Tensor>& g, const std::string& prefix,
                         const nlohmann::ordered_json& metrics, int iters,
                         const std::vector<std::string>& keys,
                         const std::map<std::string, torch::Tensor>& before,
                         const std::map<std::string, torch::Tensor>& ref_before,
                         const std::string& param_after_prefix, int step) {
  ASSERT_EQ(stats.predictions.size(), static_cast<size_t>(iters));
  for (size_t i = 0; i < stats.predictions.size(); ++i) {
    const auto key = prefix + "pred" + std::to_string(i);
    ASSERT_TRUE(g.count(key)) << key;
    EXPECT_LT(max_abs_error(stats.predictions[i], g[key]), 1e-3) << key;
  }
  EXPECT_FALSE(g.count(prefix + "pred" + std::to_string(iters))) << "more recorded predictions";
  const double loss = g[prefix + "loss"].item<double>();
  const double gnorm = g[prefix + "grad_norm_before_clip"].item<double>();
  std::cout << prefix << "loss " << stats.loss << " (ref " << loss << ", rel "
            << std::abs(stats.loss - loss) / loss << "), grad norm " << stats.grad_norm << " (ref "
            << gnorm << ", rel " << std::abs(stats.grad_norm - gnorm) / gnorm << ")\n";
  EXPECT_NEAR(stats.loss, loss, kLossTol * std::abs(loss));
  EXPECT_NEAR(stats.grad_norm, gnorm, kLossTol * gnorm);
  // The metrics are means over valid pixels: epe relative, the pixel fractions absolute.
  EXPECT_NEAR(stats.metrics.epe, metrics.at("epe").get<double>(),
              kLossTol * metrics.at("epe").get<double>());
  EXPECT_NEAR(stats.metrics.px1, metrics.at("1px").get<double>(), 1e-5);
  EXPECT_NEAR(stats.metrics.px3, metrics.at("3px").get<double>(), 1e-5);
  EXPECT_NEAR(stats.metrics.px5, metrics.at("5px").get<double>(), 1e-5);
  auto params = parameters_of(model);
  for (const auto& name : keys) {
    ASSERT_TRUE(params.count(name)) << name;
    const auto& p = params[name];
    ASSERT_TRUE(p.grad().defined()) << name;
    const auto gkey = prefix + "grad_after_clip." + name;
    const auto akey = prefix + param_after_prefix + name;
    ASSERT_TRUE(g.count(gkey) && g.count(akey)) << name;
    const double ge = rel_error(p.grad(), g[gkey]);
    const double ue = update_error(p, before.at(name), g[akey], ref_before.at(name));
    std::cout << "  " << name << ": gradient " << ge << ", update " << ue << "\n";
    EXPECT_LT(ge, grad_tol(step)) << gkey;
    EXPECT_LT(ue, update_tol(step)) << akey;
  }
}

std::map<std::string, torch::Tensor> snapshot(models::DEFOMStereo& model) {
  std::map<std::string, torch::Tensor> out;
  for (auto& [k, v] : parameters_of(model)) out[k] = v.detach().clone();
  return out;
}

}  // namespace

class TrainStepConvolutions : public ::testing::TestWithParam<bool> {};

// model.winograd (the encoders' and update blocks' 3x3 convolutions by F(4x4, 3x3)) is held to
// the same bars.
TEST_P(TrainStepConvolutions, MatchesReferenceStep) {
  DEFOM_REQUIRE_GOLDEN();
  auto j = golden_json("train_step_vits.json");
  auto g = golden_tensors("train_step_vits.pt");
  auto cfg = defom::testing::golden_model_config(j);
  cfg.winograd = GetParam();
  models::DEFOMStereo model(cfg);
  models::WinogradEverywhereScope everywhere;  // the golden images are below its size threshold
  models::fill_deterministic(*model);
  model->train();
  model->freeze_bn();
  EXPECT_EQ(model->count_parameters(true), j.at("trainable_parameter_count").get<int64_t>());
  const auto& o = j.at("optimizer");
  auto opt = train::make_adamw(model, o.at("max_lr"), o.at("weight_decay"));
  train::OneCycleSchedule sched(o.at("max_lr"), j.at("schedule").at("total_steps"),
                                j.at("schedule").at("pct_start"));
  const double lr = sched.lr(0);
  EXPECT_NEAR(lr, o.at("lr_used_for_this_step").get<double>(), 1e-15);
  EXPECT_NEAR(sched.lr(1), o.at("lr_after_scheduler_step").get<double>(), 1e-15);
  std::vector<std::string> keys;
  for (const auto& [key, ref] : g)
    if (key.rfind("param_after_step.", 0) == 0) keys.push_back(key.substr(17));
  EXPECT_EQ(keys.size(), 7u);
  // The reference's parameters before the step are the FILL.md rule's, which fill_deterministic
  // reproduces exactly (tests/models: fill_check.json).
  const auto before = snapshot(model);
  auto stats =
      train::train_step(model, *opt, g["input.left"], g["input.right"], g["gt"], g["valid"],
                        j.at("iters"), j.at("scale_iters"), lr, j.at("clip_grad_norm"));
  expect_step_matches(stats, model, g, "", j.at("metrics"), j.at("iters"), keys, before, before,
                      "param_after_step.", 0);
}

INSTANTIATE_TEST_SUITE_P(Convolutions, TrainStepConvolutions, ::testing::Values(false, true),
                         [](const auto& info) { return info.param ? "Winograd" : "Direct"; });

TEST(TrainStep, MatchesReferenceWithBatchNormTraining) {
  // Two consecutive steps with BatchNorm in training mode, as the authors' runs train
  // (../shared/REFERENCE.md, Training recipe): batch statistics normalise, running statistics
  // move, the BatchNorm affine parameters get gradients.
  DEFOM_REQUIRE_GOLDEN();
  auto j = golden_json("train_step_vits_bn.json");
  auto g = golden_tensors("train_step_vits_bn.pt");
  ASSERT_FALSE(j.at("freeze_bn").get<bool>());
  models::DEFOMStereo model(defom::testing::golden_model_config(j));
  models::fill_deterministic(*model);
  model->train();
  const auto keys = j.at("parameters").get<std::vector<std::string>>();
  const auto bn_buffers = j.at("bn_buffers").get<std::vector<std::string>>();
  ASSERT_EQ(keys.size(), 9u);
  ASSERT_EQ(bn_buffers.size(), 6u);
  std::map<std::string, torch::Tensor> ref_before;
  auto params = parameters_of(model);
  for (const auto& k : keys) {
    ref_before[k] = g.at("param_before." + k);
    EXPECT_EQ(max_abs_error(params.at(k), ref_before[k]), 0.0) << "FILL.md rule: " << k;
  }
  const auto& o = j.at("optimizer");
  auto opt = train::make_adamw(model, o.at("max_lr"), o.at("weight_decay"));
  train::OneCycleSchedule sched(o.at("max_lr"), j.at("schedule").at("total_steps"),
                                j.at("schedule").at("pct_start"));
  const int steps = j.at("steps");
  ASSERT_EQ(steps, 2);
  for (int step = 0; step < steps; ++step) {
    const std::string prefix = "step" + std::to_string(step) + ".";
    const auto before = snapshot(model);
    auto stats = train::train_step(model, *opt, g["input.left"], g["input.right"], g["gt"],
                                   g["valid"], j.at("iters"), j.at("scale_iters"), sched.lr(step),
                                   j.at("clip_grad_norm"));
    expect_step_matches(stats, model, g, prefix, j.at("metrics")[step], j.at("iters"), keys, before,
                        ref_before, "param_after.", step);
    params = parameters_of(model);
    for (const auto& b : bn_buffers) {
      const double e = rel_error(params.at(b), g.at(prefix + "buffer." + b));
      std::cout << "  " << b << ": " << e << "\n";
      EXPECT_LT(e, kStatTol) << prefix << b;
    }
    // The next step starts from the reference's parameters after this one.
    for (const auto& k : keys) ref_before[k] = g.at(prefix + "param_after." + k);
  }
}
