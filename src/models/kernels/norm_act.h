// The encoders' normalisation + ReLU (models/extractor.cpp) as one hand-written CPU kernel for
// channels-last inference.
#pragma once

#include <torch/torch.h>

namespace defom::models {

// norm(x) followed by a ReLU when `relu`. Without autograd, on a channels-last float32 or bf16
// tensor and an instance norm (no affine, no running statistics) or an eval-mode batch norm
// (SyncBatchNorm2d with running statistics and affine), this runs a fused kernel that
// overwrites x (the callers pass fresh convolution outputs): ATen's instance norm returns NCHW
// from channels-last input, which made every following convolution reorder its input.
// Otherwise the module's own forward (ATen), then torch::relu.
torch::Tensor norm_act(torch::nn::AnyModule& norm, torch::Tensor x, bool relu);

}  // namespace defom::models
