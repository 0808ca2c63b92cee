// The training recipe against the reference: the one-cycle schedule, the sequence loss, and one
// full training step of the ViT-S model (loss, gradient norm, clipped gradients, AdamW update).
#include <gtest/gtest.h>

#include "golden.h"
#include "models/defom_stereo.h"
#include "models/fill.h"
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

TEST(TrainStep, MatchesReferenceStep) {
  DEFOM_REQUIRE_GOLDEN();
  auto j = golden_json("train_step_vits.json");
  auto g = golden_tensors("train_step_vits.pt");
  const auto& mj = j.at("model");
  ModelConfig cfg;
  cfg.dinov2_encoder = mj.at("dinov2_encoder");
  cfg.idepth_scale = mj.at("idepth_scale");
  cfg.corr_levels = mj.at("corr_levels");
  cfg.corr_radius = mj.at("corr_radius");
  cfg.drop_path_rate = j.at("drop_path_rate");
  models::DEFOMStereo model(cfg);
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
  auto stats =
      train::train_step(model, *opt, g["input.left"], g["input.right"], g["gt"], g["valid"],
                        j.at("iters"), j.at("scale_iters"), lr, j.at("clip_grad_norm"));
  for (size_t i = 0; i < stats.predictions.size(); ++i) {
    EXPECT_LT(max_abs_error(stats.predictions[i], g["pred" + std::to_string(i)]), 1e-3)
        << "pred" << i;
  }
  EXPECT_NEAR(stats.loss, g["loss"].item<double>(), 1e-4 * std::abs(g["loss"].item<double>()));
  EXPECT_NEAR(stats.grad_norm, g["grad_norm_before_clip"].item<double>(),
              1e-4 * g["grad_norm_before_clip"].item<double>());
  const auto& m = j.at("metrics");
  EXPECT_NEAR(stats.metrics.epe, m.at("epe").get<double>(), 1e-4 * m.at("epe").get<double>());
  std::map<std::string, torch::Tensor> params;
  for (auto& p : model->named_parameters()) params[p.key()] = p.value();
  int checked = 0;
  for (const auto& [key, ref] : g) {
    for (const std::string prefix : {"grad_after_clip.", "param_after_step."}) {
      if (key.rfind(prefix, 0) != 0) continue;
      const std::string name = key.substr(prefix.size());
      ASSERT_TRUE(params.count(name)) << name;
      const auto& p = params[name];
      if (prefix == "grad_after_clip.") {
        ASSERT_TRUE(p.grad().defined()) << name;
        EXPECT_LT(rel_error(p.grad(), ref), 1e-4) << key;
      } else {
        // Relative to the size of this step's update, not just to the parameter's scale.
        EXPECT_LT(rel_error(p, ref), 1e-4) << key;
      }
      ++checked;
    }
  }
  EXPECT_EQ(checked, 14);
}

