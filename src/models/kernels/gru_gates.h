// The ConvGRU's gates for training (models/update.cpp), around its two convolutions, as two
// autograd functions: the reset gate applied to the hidden state before convq, and the update
// after it.
#pragma once

#include <torch/torch.h>

#include <utility>

#include "models/cpu_features.h"

namespace defom::models {

// The reset gate: with s = sigmoid(zr + c0) (zr the convz/convr output, c0 their context term,
// both (N, 2 hd, H, W)) and hx = [h, x] (N, C, H, W), h its first hd channels, returns
// {z, [r h, x]}: z = s's first hd channels, r the others.
std::pair<torch::Tensor, torch::Tensor> gru_reset_gate(const torch::Tensor& zr,
                                                       const torch::Tensor& c0,
                                                       const torch::Tensor& hx, int64_t hd);

// The update: (1 - z) h + z tanh(q + c1), with q the convq output and c1 its context term, all
// four (N, hd, H, W).
torch::Tensor gru_update(const torch::Tensor& q, const torch::Tensor& c1, const torch::Tensor& h,
                         const torch::Tensor& z);

// kGeneric (the two autograd functions) when every tensor is NCHW-contiguous float32 on the CPU
// with the shapes above (the Winograd and direct NCHW fp32 training), unless kernel_choice() is
// aten; kAten otherwise, where ConvGRUImpl::forward runs the reference's ATen expression (the
// fallback the kernels are tested against: tests/models/test_kernels.cpp).
KernelPath gru_gates_path(const torch::Tensor& zr, const torch::Tensor& c0, const torch::Tensor& hx,
                          const torch::Tensor& h, const torch::Tensor& c1);

}  // namespace defom::models
