// The attention softmax of the DINOv2 blocks (models/dinov2.cpp), a hand-written CPU kernel.
#pragma once

#include <torch/torch.h>

namespace defom::models {

// Softmax over the last dimension of a contiguous fp32 or bf16 tensor, in place, without
// autograd (inference). AVX-512 kernel when the CPU has it (float arithmetic, one rounding to
// the tensor's dtype at the end, as ATen's); otherwise (no AVX-512, another dtype or layout,
// autograd) ATen's softmax. Returns x.
torch::Tensor& softmax_lastdim_(torch::Tensor& x);

}  // namespace defom::models
