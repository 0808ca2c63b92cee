#include "train/step.h"

#include <chrono>
#include <cmath>
#include <stdexcept>

namespace defom::train {

bool batch_norm_frozen_at(const TrainConfig& train, int64_t step) {
  return train.bn_mode == BnMode::frozen ||
         (train.bn_mode == BnMode::until_validation && step >= train.val_freq);
}

BatchNormPolicy::BatchNormPolicy(const TrainConfig& train, models::DEFOMStereo model)
    : train_(train), model_(std::move(model)) {}

void BatchNormPolicy::apply(bool frozen) {
  model_->train();
  if (frozen) model_->freeze_bn();
}

void BatchNormPolicy::enter(int64_t step) {
  frozen_ = batch_norm_frozen_at(train_, step);
  apply(frozen_);
}

void BatchNormPolicy::restore(int64_t step) { apply(batch_norm_frozen_at(train_, step)); }

bool BatchNormPolicy::update(int64_t step) {
  if (batch_norm_frozen_at(train_, step) == frozen_) return false;
  enter(step);
  return true;
}

std::unique_ptr<torch::optim::AdamW> make_adamw(const models::DEFOMStereo& model, double lr,
                                                double wdecay) {
  auto opts = torch::optim::AdamWOptions(lr).weight_decay(wdecay).eps(1e-8).betas({0.9, 0.999});
  return std::make_unique<torch::optim::AdamW>(model->unique_parameters(/*trainable_only=*/true),
                                               opts);
}

void set_learning_rate(torch::optim::Optimizer& opt, double lr) {
  for (auto& group : opt.param_groups())
    static_cast<torch::optim::AdamWOptions&>(group.options()).lr(lr);
}

double clip_grad_norm(const std::vector<torch::Tensor>& params, double max_norm) {
  std::vector<torch::Tensor> norms;
  for (const auto& p : params) {
    if (p.grad().defined()) norms.push_back(p.grad().detach().norm(2));
  }
  if (norms.empty()) return 0.0;
  auto total = torch::stack(norms).norm(2);
  const double total_norm = total.item<double>();
  // clip_coef = max_norm / (total + 1e-6), clamped to 1, applied to every gradient.
  auto coef = torch::clamp(max_norm / (total + 1e-6), c10::nullopt, 1.0);
  for (const auto& p : params) {
    if (p.grad().defined()) p.grad().detach().mul_(coef);
  }
  return total_norm;
}

StepStats train_step(models::DEFOMStereo& model, torch::optim::AdamW& opt,
                     const torch::Tensor& left, const torch::Tensor& right, const torch::Tensor& gt,
                     const torch::Tensor& valid, int iters, int scale_iters, double lr, double clip,
                     const GradientHook& after_backward, StepTimes* times) {
  using clock = std::chrono::steady_clock;
  auto mark = clock::now();
  // Adds the seconds since the last mark to `slot` (when timing).
  const auto lap = [&](double StepTimes::*slot) {
    if (!times) return;
    const auto t = clock::now();
    times->*slot += std::chrono::duration<double>(t - mark).count();
    mark = t;
  };
  opt.zero_grad();
  auto preds = model->forward(left, right, iters, scale_iters, /*test_mode=*/false);
  lap(&StepTimes::forward);
  auto seq = sequence_loss(preds, gt, valid);
  StepStats stats;
  stats.loss = seq.loss.item<double>();
  lap(&StepTimes::loss);
  stats.metrics = seq.metrics;
  stats.lr = lr;
  if (!std::isfinite(stats.loss))
    throw std::runtime_error("non-finite loss " + std::to_string(stats.loss));
  seq.loss.backward();
  lap(&StepTimes::backward);
  std::vector<torch::Tensor> params;
  for (const auto& group : opt.param_groups()) {
    for (const auto& p : group.params()) params.push_back(p);
  }
  if (after_backward) after_backward(params);
  stats.grad_norm = clip_grad_norm(params, clip);
  if (!std::isfinite(stats.grad_norm)) {
    opt.zero_grad();
    throw std::runtime_error("non-finite gradient norm " + std::to_string(stats.grad_norm));
  }
  set_learning_rate(opt, lr);
  opt.step();
  lap(&StepTimes::optimizer);
  for (auto& p : preds) stats.predictions.push_back(p.detach());
  return stats;
}

}  // namespace defom::train
