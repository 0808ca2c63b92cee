// 3x3 convolutions (stride 1, padding 1) to one output channel, the disparity heads' last layer
// (256 -> 1 at 1/4 resolution, every iteration): per image, the nine taps' maps T = W9 x (9 x C
// times the C x HW matrix an NCHW map already is) on oneDNN's sgemm, then y = b + the nine maps
// shifted by their taps. oneDNN's direct convolution ran this shape at ~15 GFLOP/s (one output
// channel leaves its kernels idle). Forward and backward (dx = W9^T G9, dw = G9 x^T with G9 the
// output gradient shifted nine ways, db = the sum of gy) as one autograd function.
#pragma once

#include <torch/torch.h>

namespace defom::models {

// Whether one_channel_conv3x3_forward takes m(x): m a 3x3 convolution to one channel, stride 1,
// zero padding 1, dilation 1, one group; x a float32 NCHW-contiguous CPU tensor; oneDNN built in,
// kernel_choice() not aten, no autocast.
bool one_channel_conv3x3_applies(const torch::nn::Conv2dImpl& m, const torch::Tensor& x);

// m(x) by the products above where one_channel_conv3x3_applies, else conv_forward(m, x).
torch::Tensor one_channel_conv3x3_forward(torch::nn::Conv2dImpl& m, const torch::Tensor& x);

}  // namespace defom::models
