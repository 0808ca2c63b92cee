// The convex upsampling of the disparity (DEFOMStereoImpl::upsample_disp, the reference's
// upsample_disp): every full-resolution pixel a softmax-weighted mix of the 3x3 low-resolution
// neighbours of its pixel, as one autograd function.
#pragma once

#include <torch/torch.h>

#include "models/cpu_features.h"

namespace defom::models {

// disp (N, D, H, W) at 1/f resolution, mask (N, 9 f f, H, W) the logits, channel j f^2 + a f + b
// weighting neighbour j (row-major 3x3) of sub-pixel (a, b). Returns (N, D, f H, f W):
//   out[n, d, f h + a, f w + b] = sum_j softmax_j(mask[n, j f^2 + a f + b, h, w]) f u_j
// with u_j the neighbour's disparity (zero outside the map). Differentiable in both.
// The hand-written kernel or the ATen expression below, as convex_upsample_path says.
torch::Tensor convex_upsample(const torch::Tensor& disp, const torch::Tensor& mask, int64_t f);

// kGeneric (the kernel) for float32 CPU tensors of matching shapes unless kernel_choice() is
// aten; kAten otherwise.
KernelPath convex_upsample_path(const torch::Tensor& disp, const torch::Tensor& mask, int64_t f);

// The reference's expression in ATen (softmax, im2col, product, sum, permute): the fallback, and
// what the kernel is tested against.
torch::Tensor convex_upsample_aten(const torch::Tensor& disp, const torch::Tensor& mask, int64_t f);

}  // namespace defom::models
