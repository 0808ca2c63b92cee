// Small tensor operations shared by several of the reference's modules.
#pragma once

#include <torch/torch.h>

namespace defom::models {

// Bilinear resize with align_corners=True: the reference's F.interpolate(..., mode="bilinear",
// align_corners=True) in the DPT heads, the DAv2 input resize and the depth init.
torch::Tensor resize_bilinear_ac(const torch::Tensor& x, int64_t h, int64_t w);

// Whether m is a "plain" k x k convolution: stride 1, zero padding k / 2 (the size-preserving
// one), dilation 1, one group. The hand-written convolutions (models/kernels/) take only these.
bool is_plain_conv(const torch::nn::Conv2dImpl& m, int64_t k);

}  // namespace defom::models
