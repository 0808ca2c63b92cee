// The training recipe against the reference: the one-cycle schedule, the sequence loss, one full
// training step of the ViT-S model with BatchNorm frozen, and two consecutive steps with BatchNorm
// training (loss, metrics, gradient norm, clipped gradients, the AdamW update, running
// statistics).
#include <gtest/gtest.h>

#include <cmath>
#include <iostream>

#include "golden.h"
#include "models/defom_stereo.h"
#include "models/fill.h"
#include "models/kernels/winograd_conv.h"
#include "train/loss.h"
#include "train/schedule.h"
#include "train/step.h"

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

// How a recorded training step is checked against the reference, and why each bound holds on
// every CPU (oneDNN runs other convolution kernels on AVX2 and AVX-512 hosts, and each rounds
// differently). The checks form a chain, from the loss to the weights:
//
// 1. Loss, gradient norm before clipping and metrics: <= 1e-4 relative. Measured <= 5e-5 on
//    AVX2 and <= 2e-7 on AVX-512 hosts, every variant: sums over the whole batch, insensitive
//    to which side of a ReLU kink a few activations fall. Catches an error of the forward or
//    the loss.
// 2. Each checked parameter's clipped gradient: relative to its largest element, <= 3e-2 in a
//    first step and 5e-2 after one. Rounding is amplified here: gradients of convolutions
//    behind a normalisation are ill-conditioned, one activation a rounding error away from a
//    ReLU kink moves them, and which one flips depends on the kernels. Measured first step on
//    AVX-512 hosts: direct 4e-6, channels-last 3.2e-4, Winograd 1.8e-3 (fnet.conv1.weight;
//    4.5e-3 on another AVX-512 host); on AVX2: direct 4.6e-3 (cnet.layer1.0.norm1.bias).
//    Winograd on AVX2 adds its rounding (about three times the direct convolution's) to those
//    kernels': with oneDNN and ATen held to AVX2 on an AVX-512 host (ONEDNN_MAX_CPU_ISA=AVX2
//    ATEN_CPU_CAPABILITY=avx2, 2026-12-24) 1.48e-2 on that same tensor, so a first step's bound
//    is 3e-2. After one AdamW update the parameters themselves differ and it grows (AVX-512
//    6.2e-4 to 5.1e-3, AVX2 3.3e-2, AVX2-held Winograd 1.7e-2). Catches a missing or wrong term
//    of a parameter's gradient (an error of O(1)).
// 3. The optimizer: our update equals AdamW's (PyTorch 1.13's formula, replicated in double
//    below) applied to our own clipped gradient at the schedule's rate, within the parameter's
//    float32 storage: the update is ~lr (8e-6 in the first step) while the weight it is added
//    to rounds to half an ulp twice (decay, then the Adam term), so the bound is
//    |ulp(p)| / |update| + 1e-5, computed per tensor. No oneDNN kernel is involved: the same on
//    every CPU. Catches a learning rate off by 1 % (the update off by 1e-2) and a skipped
//    optimizer step (off by 1) wherever that floor is below 1e-2 (asserted: for most tensors
//    it is below 1e-3, measured 1.7e-4 to 9.4e-4, errors 4e-5 to 3e-4; for weights near 1, a
//    BatchNorm's, an ulp is 1.2 % of the first update and check 5 catches a skipped step).
// 4. The reference's update equals the same replica applied to the reference's gradient at
//    the schedule's rate, within the same floor: the replica is the reference's optimizer, and
//    the schedule gives the rate the reference used. With 3, our optimizer is the reference's.
// 5. Our update against the reference's, per tensor: <= 1e-1 of its norm. AdamW's first update
//    is lr * g / (|g| + eps), i.e. +-lr for each element whose gradient is not ~0: an element
//    whose tiny gradient changes sign under 2's rounding moves by 2 lr. Measured on AVX-512
//    hosts: direct 1.4e-4 (1.8e-3 after a step), channels-last 7.0e-3, Winograd 3.8e-2
//    (fnet.conv1.weight; 6.8e-2 on another AVX-512 host); on AVX2 3.3e-2. Catches an update
//    that is missing or wrong for one tensor (error ~1).
// 6. BatchNorm running statistics (BatchNorm training only): each buffer's change in the step
//    against the reference's change, relative to its norm (bound and measurements at
//    kRunningStatTol). The change is momentum * (batch statistic - running), and the batch
//    statistics come from the forward, which agrees to ~1e-6: catches a momentum off by 1 %
//    (the change off by 1e-2), and statistics that do not move (off by 1).
//
// Seen on an AVX-512 host with the code broken on purpose: a learning rate 1 % high fails
// check 3 on every checked tensor of every test and step (and check 1 in the second step: the
// first update moves all weights by ~lr together); a skipped optimizer step fails checks 3 and
// 5 on every tensor (and 2 in the second step); a BatchNorm momentum 1 % high fails check 6 on
// every buffer in both steps (change error 1.0e-2). The frozen-BatchNorm steps update no
// running statistics, so the momentum is outside them.
// 0. Predictions. Before any update (the same parameters as the reference's): <= 1e-3 px;
//    measured <= 7.3e-5 px on AVX-512 hosts. After a step the parameters differ by the update
//    error of check 5, and so do the predictions, relative to the change the reference's step
//    made in them (2 to 5 px in the BatchNorm-training golden): <= 1e-3 of that change. Measured
//    on an AVX-512 host, 2 threads: direct 2.5e-5, Winograd 3.1e-4 (1 thread: 1.6e-4). AVX2
//    hosts round the direct step about as coarsely as Winograd does here (check 5: 3.3e-2
//    against 3.8e-2) and passed the former bound of 1e-3 px (<= 5e-4 of the change). Catches
//    a learning rate off by 1 % (the change off by 1e-2) and a skipped update (off by 1).
constexpr double kFirstPredictionTol = 1e-3;
constexpr double kLaterPredictionTol = 1e-3;
constexpr double kLossTol = 1e-4;
double grad_tol(int step) { return step == 0 ? 3e-2 : 5e-2; }
constexpr double kUpdateVsReferenceTol = 1e-1;
constexpr double kOptimizerTol = 1e-5;  // beyond the float32 storage floor
// Check 6: measured <= 7.1e-7 of the change on an AVX-512 host (2 steps). On AVX2 hosts the
// buffers after a step were measured within 1.7e-5 of their largest element; every checked
// buffer changes by at least 6.5e-2 of its norm in a step (printed; golden data, the same on
// any host), so that is <= 2.6e-4 of the change for errors spread like the buffer, and 2.1e-3
// if all of a 64-channel buffer's error sat at its largest element. A 1 % momentum error is 1e-2.
constexpr double kRunningStatTol = 2e-3;

// torch::optim::AdamW's step in LibTorch 1.13 (= PyTorch 1.13's torch.optim.AdamW), in double:
// p *= 1 - lr wd; m = b1 m + (1 - b1) g; v = b2 v + (1 - b2) g^2;
// p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps).
class AdamWReplica {
 public:
  explicit AdamWReplica(double weight_decay) : wd_(weight_decay) {}
  // The parameter after step t (1-based) from `p` with clipped gradient `g` at rate `lr`.
  torch::Tensor step(const std::string& key, const torch::Tensor& p, const torch::Tensor& g,
                     double lr, int t) {
    auto pd = p.detach().to(torch::kFloat64), gd = g.detach().to(torch::kFloat64);
    auto& m = m_[key];
    auto& v = v_[key];
    if (!m.defined()) m = torch::zeros_like(pd), v = torch::zeros_like(pd);
    m = kBeta1 * m + (1 - kBeta1) * gd;
    v = kBeta2 * v + (1 - kBeta2) * gd * gd;
    const double bc1 = 1 - std::pow(kBeta1, t), bc2 = 1 - std::pow(kBeta2, t);
    return pd * (1 - lr * wd_) - lr / bc1 * m / (v.sqrt() / std::sqrt(bc2) + kEps);
  }

 private:
  static constexpr double kBeta1 = 0.9, kBeta2 = 0.999, kEps = 1e-8;
  double wd_;
  std::map<std::string, torch::Tensor> m_, v_;
};

// |after - want| / |want - before| in double, and the float32 storage floor of that ratio:
// |ulp(before)| / |want - before| (two roundings of half an ulp each).
struct UpdateError {
  double error, floor;
};
UpdateError update_error(const torch::Tensor& after, const torch::Tensor& before,
                         const torch::Tensor& want) {
  auto b = before.detach().to(torch::kFloat64);
  auto u = want.to(torch::kFloat64) - b;
  auto e = after.detach().to(torch::kFloat64) - want.to(torch::kFloat64);
  auto bf = before.detach().to(torch::kFloat32).abs();
  auto ulp = (torch::nextafter(bf, torch::full_like(bf, INFINITY)) - bf).to(torch::kFloat64);
  const double un = u.norm().item<double>();
  return {e.norm().item<double>() / un, ulp.norm().item<double>() / un};
}

// ||(ours - before) - (ref - ref_before)|| / ||ref - ref_before||: the error of a step's change
// relative to the change itself (a parameter moves by ~lr per step, far below its own scale, so
// comparing parameters would hide a missing or mis-scaled step).
double change_error(const torch::Tensor& ours, const torch::Tensor& before,
                    const torch::Tensor& ref, const torch::Tensor& ref_before) {
  auto u_ours = ours.detach().to(torch::kFloat64) - before.to(torch::kFloat64);
  auto u_ref = ref.to(torch::kFloat64) - ref_before.to(torch::kFloat64);
  return ((u_ours - u_ref).norm() / u_ref.norm()).item<double>();
}

std::map<std::string, torch::Tensor> parameters_of(models::DEFOMStereo& model) {
  std::map<std::string, torch::Tensor> params;
  for (auto& p : model->named_parameters()) params[p.key()] = p.value();
  for (auto& b : model->named_buffers()) params[b.key()] = b.value();
  return params;
}

std::map<std::string, torch::Tensor> snapshot(models::DEFOMStereo& model) {
  std::map<std::string, torch::Tensor> out;
  for (auto& [k, v] : parameters_of(model)) out[k] = v.detach().clone();
  return out;
}

// One recorded step of golden `g` under `prefix` ("" or "step0." ...): keys of the clipped
// gradients and of the parameters after it.
struct RecordedStep {
  std::string prefix, grad_prefix, param_after_prefix;
  int step = 0;                 // 0-based, for grad_tol
  double lr = 0.0;              // the schedule's rate for this step
  std::string previous_prefix;  // the step before this one's ("" for the first)
};

// Checks 1-5 above for `stats`, `before` (our parameters before the step) and `ref_before`
// (the reference's); `adam_ours` / `adam_ref` carry each side's optimizer state across steps.
void expect_step_matches(const train::StepStats& stats, models::DEFOMStereo& model,
                         std::map<std::string, torch::Tensor>& g, const RecordedStep& r,
                         const nlohmann::ordered_json& metrics, int iters,
                         const std::vector<std::string>& keys,
                         const std::map<std::string, torch::Tensor>& before,
                         const std::map<std::string, torch::Tensor>& ref_before,
                         AdamWReplica& adam_ours, AdamWReplica& adam_ref) {
  ASSERT_EQ(stats.predictions.size(), static_cast<size_t>(iters));
  for (size_t i = 0; i < stats.predictions.size(); ++i) {
    const auto key = r.prefix + "pred" + std::to_string(i);
    ASSERT_TRUE(g.count(key)) << key;
    const double e = max_abs_error(stats.predictions[i], g[key]);
    if (r.previous_prefix.empty()) {
      EXPECT_LT(e, kFirstPredictionTol) << key;
      continue;
    }
    const double change = max_abs_error(g[key], g[r.previous_prefix + "pred" + std::to_string(i)]);
    std::cout << key << ": " << e << " px from the reference's, " << e / change
              << " of the change the reference's previous step made (" << change << " px)\n";
    EXPECT_LT(e, kLaterPredictionTol * change) << key;
  }
  EXPECT_FALSE(g.count(r.prefix + "pred" + std::to_string(iters))) << "more recorded predictions";
  // 1.
  const double loss = g[r.prefix + "loss"].item<double>();
  const double gnorm = g[r.prefix + "grad_norm_before_clip"].item<double>();
  std::cout << r.prefix << "loss " << stats.loss << " (ref " << loss << ", rel "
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
  int lr_sensitive = 0;  // tensors on which check 3 sees a 1 % rate error
  for (const auto& name : keys) {
    ASSERT_TRUE(params.count(name)) << name;
    const auto& p = params[name];
    ASSERT_TRUE(p.grad().defined()) << name;
    const auto gkey = r.prefix + r.grad_prefix + name;
    const auto akey = r.prefix + r.param_after_prefix + name;
    ASSERT_TRUE(g.count(gkey) && g.count(akey)) << name;
    // 2.
    const double ge = rel_error(p.grad(), g[gkey]);
    // 3. and 4.
    const auto ours = update_error(
        p, before.at(name), adam_ours.step(name, before.at(name), p.grad(), r.lr, r.step + 1));
    const auto ref =
        update_error(g[akey], ref_before.at(name),
                     adam_ref.step(name, ref_before.at(name), g[gkey], r.lr, r.step + 1));
    // 5.
    const double vs_ref = change_error(p, before.at(name), g[akey], ref_before.at(name));
    std::cout << "  " << name << ": gradient " << ge << ", optimizer " << ours.error << " (floor "
              << ours.floor << "), reference's optimizer " << ref.error << " (floor " << ref.floor
              << "), update vs reference " << vs_ref << "\n";
    EXPECT_LT(ge, grad_tol(r.step)) << gkey;
    EXPECT_LT(ours.error, ours.floor + kOptimizerTol) << "our AdamW update of " << name;
    EXPECT_LT(ref.error, ref.floor + kOptimizerTol) << "the reference's AdamW update of " << name;
    EXPECT_LT(vs_ref, kUpdateVsReferenceTol) << akey;
    if (ours.floor + kOptimizerTol < 5e-3) ++lr_sensitive;
  }
  // Check 3 must see a 1 % rate error on most of the checked tensors.
  EXPECT_GT(2 * lr_sensitive, static_cast<int>(keys.size())) << "tensors whose floor < 5e-3";
}

enum class StepVariant { kDirect, kWinograd, kChannelsLast };

}  // namespace

class TrainStepConvolutions : public ::testing::TestWithParam<StepVariant> {};

// The reference's recorded step with BatchNorm frozen, with the model's convolutions as they
// run by default (direct, NCHW), under model.winograd (the encoders' and update blocks' 3x3
// convolutions by F(4x4, 3x3)), and channels-last: every variant at the same bars.
TEST_P(TrainStepConvolutions, MatchesReferenceStep) {
  DEFOM_REQUIRE_GOLDEN();
  auto j = golden_json("train_step_vits.json");
  auto g = golden_tensors("train_step_vits.pt");
  auto cfg = defom::testing::golden_model_config(j);
  cfg.winograd = GetParam() == StepVariant::kWinograd ? WinogradMode::on : WinogradMode::off;
  models::DEFOMStereo model(cfg);
  models::WinogradEverywhereScope everywhere;  // the golden images are below its size threshold
  models::fill_deterministic(*model);
  if (GetParam() == StepVariant::kChannelsLast) model->to_channels_last();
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
  AdamWReplica adam_ours(o.at("weight_decay")), adam_ref(o.at("weight_decay"));
  const RecordedStep r{"", "grad_after_clip.", "param_after_step.", 0, lr, ""};
  expect_step_matches(stats, model, g, r, j.at("metrics"), j.at("iters"), keys, before, before,
                      adam_ours, adam_ref);
}

INSTANTIATE_TEST_SUITE_P(Convolutions, TrainStepConvolutions,
                         ::testing::Values(StepVariant::kDirect, StepVariant::kWinograd,
                                           StepVariant::kChannelsLast),
                         [](const auto& info) {
                           switch (info.param) {
                             case StepVariant::kWinograd:
                               return "Winograd";
                             case StepVariant::kChannelsLast:
                               return "ChannelsLast";
                             default:
                               return "Direct";
                           }
                         });

class TrainStepBatchNorm : public ::testing::TestWithParam<StepVariant> {};

// Two consecutive steps with BatchNorm in training mode, as the authors' runs train
// (../shared/REFERENCE.md, Training recipe): batch statistics normalise, running statistics
// move, the BatchNorm affine parameters get gradients. Direct (the reference's arithmetic) and
// by Winograd (model.winograd's default), at the same bars.
TEST_P(TrainStepBatchNorm, TwoStepsMatchTheReference) {
  DEFOM_REQUIRE_GOLDEN();
  auto j = golden_json("train_step_vits_bn.json");
  auto g = golden_tensors("train_step_vits_bn.pt");
  ASSERT_FALSE(j.at("freeze_bn").get<bool>());
  auto cfg = defom::testing::golden_model_config(j);
  cfg.winograd = GetParam() == StepVariant::kWinograd ? WinogradMode::on : WinogradMode::off;
  models::DEFOMStereo model(cfg);
  models::WinogradEverywhereScope everywhere;  // the golden images are below its size threshold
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
  // The reference's running statistics before the first step are the FILL.md rule's too.
  std::map<std::string, torch::Tensor> ref_stats_before;
  for (const auto& b : bn_buffers) ref_stats_before[b] = params.at(b).clone();
  const auto& o = j.at("optimizer");
  auto opt = train::make_adamw(model, o.at("max_lr"), o.at("weight_decay"));
  train::OneCycleSchedule sched(o.at("max_lr"), j.at("schedule").at("total_steps"),
                                j.at("schedule").at("pct_start"));
  AdamWReplica adam_ours(o.at("weight_decay")), adam_ref(o.at("weight_decay"));
  const int steps = j.at("steps");
  ASSERT_EQ(steps, 2);
  for (int step = 0; step < steps; ++step) {
    const std::string prefix = "step" + std::to_string(step) + ".";
    const auto before = snapshot(model);
    const RecordedStep r{prefix,         "grad_after_clip.",
                         "param_after.", step,
                         sched.lr(step), step == 0 ? "" : "step" + std::to_string(step - 1) + "."};
    auto stats =
        train::train_step(model, *opt, g["input.left"], g["input.right"], g["gt"], g["valid"],
                          j.at("iters"), j.at("scale_iters"), r.lr, j.at("clip_grad_norm"));
    expect_step_matches(stats, model, g, r, j.at("metrics")[step], j.at("iters"), keys, before,
                        ref_before, adam_ours, adam_ref);
    // 6.
    params = parameters_of(model);
    for (const auto& b : bn_buffers) {
      const auto& ref_after = g.at(prefix + "buffer." + b);
      const double e = change_error(params.at(b), before.at(b), ref_after, ref_stats_before.at(b));
      const double change =
          (ref_after.to(torch::kFloat64) - ref_stats_before.at(b)).norm().item<double>() /
          ref_after.to(torch::kFloat64).norm().item<double>();
      std::cout << "  " << b << ": change " << e << " of the reference's (the change is " << change
                << " of the buffer), buffer " << rel_error(params.at(b), ref_after) << "\n";
      EXPECT_LT(e, kRunningStatTol) << prefix << b;
      ref_stats_before[b] = ref_after;
    }
    // The next step starts from the reference's parameters after this one.
    for (const auto& k : keys) ref_before[k] = g.at(prefix + "param_after." + k);
  }
}

INSTANTIATE_TEST_SUITE_P(Convolutions, TrainStepBatchNorm,
                         ::testing::Values(StepVariant::kDirect, StepVariant::kWinograd),
                         [](const auto& info) {
                           return info.param == StepVariant::kWinograd ? "Winograd" : "Direct";
                         });
