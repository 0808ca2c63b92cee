// The encoders' normalisation + ReLU (models/extractor.cpp) as one hand-written CPU kernel for
// inference, channels-last or NCHW.
#pragma once

#include <torch/torch.h>

#include "models/cpu_features.h"

namespace defom::models {

class SyncBatchNorm2dImpl;

// A normalisation layer of the encoders (the reference's norm_fn: batch, group, instance or
// none) with its kind resolved once, at construction, so that norm_act dispatches without
// casting on every forward. Copies share the module.
class Norm {
 public:
  Norm() = default;
  explicit Norm(torch::nn::AnyModule module);
  const torch::nn::AnyModule& module() const { return module_; }
  std::shared_ptr<torch::nn::Module> ptr() const { return module_.ptr(); }
  torch::Tensor forward(const torch::Tensor& x) { return module_.forward(x); }
  // The module when it is of that kind, else null (owned by module()).
  torch::nn::InstanceNorm2dImpl* instance() const { return instance_; }
  SyncBatchNorm2dImpl* batch() const { return batch_; }

 private:
  torch::nn::AnyModule module_;
  torch::nn::InstanceNorm2dImpl* instance_ = nullptr;
  SyncBatchNorm2dImpl* batch_ = nullptr;
};

// norm(x) followed by a ReLU when `relu`. Without autograd, on a channels-last or NCHW-contiguous
// float32 or bf16 tensor and an instance norm (no affine, no running statistics) or an eval-mode
// batch norm (SyncBatchNorm2d with running statistics and affine), this runs a fused kernel that
// overwrites x (the callers pass fresh convolution outputs): ATen's instance norm returns NCHW
// from channels-last input, which made every following convolution reorder its input; in NCHW
// the fused pass saves ATen's separate output and ReLU passes over full-resolution maps.
// With autograd, on an NCHW-contiguous float32 tensor and such an instance norm, one autograd
// function for both (ATen's forward, a new output; its own backward, two passes per plane:
// norm_act.cpp).
// Otherwise (or under kernel_choice() aten) the module's own forward (ATen), then torch::relu.
torch::Tensor norm_act(Norm& norm, torch::Tensor x, bool relu);

// The path norm_act(norm, x, ...) takes: kGeneric (the fused kernel) or kAten.
KernelPath norm_act_path(const Norm& norm, const torch::Tensor& x);

}  // namespace defom::models
