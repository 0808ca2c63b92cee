// 1x1 convolutions of NCHW float32 maps as matrix products on oneDNN's sgemm (onednn_gemm.h):
// per image, y = W x + b with x the (C, H*W) matrix the NCHW layout already is. oneDNN's own 1x1
// convolution reorders an NCHW input to its blocked layout and back; the update blocks' mask
// head (256 -> 144 at 1/4 resolution, every iteration of a training step) ran at ~230 GFLOP/s
// forward and ~175 backward that way on the AVX-512 host. Forward and backward (dx = W^T gy,
// dw = sum over images of gy x^T, db = the sum of gy) as one autograd function.
#pragma once

#include <torch/torch.h>

namespace defom::models {

// Whether conv1x1_sgemm takes m(x): m a 1x1 convolution with stride 1, no padding, dilation 1
// and one group; x a float32 NCHW-contiguous CPU tensor; oneDNN built in, kernel_choice() not
// aten, no autocast.
bool pointwise_conv_applies(const torch::nn::Conv2dImpl& m, const torch::Tensor& x);

// m(x) by the products above where pointwise_conv_applies, else m's own forward.
torch::Tensor pointwise_conv_forward(torch::nn::Conv2dImpl& m, const torch::Tensor& x);

}  // namespace defom::models
