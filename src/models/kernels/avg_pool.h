// The update block's pool2x (models/ops.h: avg_pool2d(x, 3, 2, 1), the reference's) on NCHW
// float32 as one autograd function.
#pragma once

#include <torch/torch.h>

#include "models/cpu_features.h"

namespace defom::models {

// avg_pool2d(x, kernel 3, stride 2, padding 1), the padding counted (ATen's default): each output
// the sum of its window's pixels inside the map, in row-major order, divided by 9, as ATen's
// kernel computes it (the same values to the bit, forward and backward).
torch::Tensor avg_pool3x3s2(const torch::Tensor& x);

// kGeneric (the kernel) for an NCHW-contiguous float32 CPU tensor unless kernel_choice() is
// aten; kAten (torch::avg_pool2d) otherwise.
KernelPath avg_pool3x3s2_path(const torch::Tensor& x);

}  // namespace defom::models
