// One optimisation step of the reference recipe: forward (train mode, BatchNorm frozen), the
// sequence loss, backward, gradient-norm clipping, AdamW at the schedule's rate.
#pragma once

#include <torch/torch.h>

#include <functional>
#include <memory>
#include <vector>

#include "io/config.h"
#include "models/defom_stereo.h"
#include "train/loss.h"

namespace defom::train {

struct StepStats {
  double loss = 0.0;
  double grad_norm = 0.0;  // total L2 norm of the gradients before clipping
  double lr = 0.0;
  LossMetrics metrics;
  std::vector<torch::Tensor> predictions;  // detached
};

// AdamW (eps 1e-8) over the model's unique trainable parameters (shared modules once).
std::unique_ptr<torch::optim::AdamW> make_adamw(const models::DEFOMStereo& model, double lr,
                                                double wdecay);

// Sets the learning rate of every parameter group.
void set_learning_rate(torch::optim::Optimizer& opt, double lr);

// torch.nn.utils.clip_grad_norm_ (PyTorch 1.13): returns the total norm before clipping.
double clip_grad_norm(const std::vector<torch::Tensor>& params, double max_norm);

// Called between backward and clipping with the optimizer's parameters: distributed training
// averages their gradients over the ranks there (DDP), so clipping sees the global gradient.
using GradientHook = std::function<void(const std::vector<torch::Tensor>& params)>;

// Wall seconds of one step's phases (CPU work is synchronous, so each is exact); set by
// train_step when given (defom_bench --train).
struct StepTimes {
  double forward = 0, loss = 0, backward = 0, optimizer = 0;  // optimizer: hook, clip, AdamW
};

// train.bn_mode at global step `step`: whether the context encoder's BatchNorm layers are in
// eval mode (frozen: always; until_validation: from the first validation, step val_freq, on;
// train: never).
bool batch_norm_frozen_at(const TrainConfig& train, int64_t step);

// train.bn_mode over a run: the model in train mode with the context encoder's BatchNorm frozen
// from the steps batch_norm_frozen_at says; training ones normalise with the global batch
// (SyncBatchNorm over the ranks, models/sync_batchnorm.h).
class BatchNormPolicy {
 public:
  BatchNormPolicy(const TrainConfig& train, models::DEFOMStereo model);
  // Train mode as at global step `step`: at the start of a session.
  void enter(int64_t step);
  // Back to train mode after a validation (the mode of `step`; update() reports a change).
  void restore(int64_t step);
  // Before step `step`: switches when the policy changes there; true when it did.
  bool update(int64_t step);
  bool frozen() const { return frozen_; }

 private:
  void apply(bool frozen);
  const TrainConfig& train_;
  models::DEFOMStereo model_;
  bool frozen_ = false;
};

// Runs one step at learning rate `lr`. The model must already be in train mode with its
// BatchNorm frozen as the caller wants it. Throws std::runtime_error if the loss or the
// gradient norm is not finite (nothing is updated then); exceptions of the hook propagate.
StepStats train_step(models::DEFOMStereo& model, torch::optim::AdamW& opt,
                     const torch::Tensor& left, const torch::Tensor& right, const torch::Tensor& gt,
                     const torch::Tensor& valid, int iters, int scale_iters, double lr, double clip,
                     const GradientHook& after_backward = {}, StepTimes* times = nullptr);

}  // namespace defom::train
