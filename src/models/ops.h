// Small tensor operations shared by several of the reference's modules.
#pragma once

#include <torch/torch.h>

namespace defom::models {

// Bilinear resize with align_corners=True: the reference's F.interpolate(..., mode="bilinear",
// align_corners=True) in the DPT heads, the DAv2 input resize, the depth init and the update
// block's interpolation between GRU levels.
torch::Tensor resize_bilinear_ac(const torch::Tensor& x, int64_t h, int64_t w);

// avg_pool2d(x, 3, 2, 1): the reference's pool2x between the GRU levels (on NCHW float32 the
// kernel of models/kernels/avg_pool.h, the same values as ATen's).
torch::Tensor pool2x(const torch::Tensor& x);

// Both keep x's dtype. A bf16 x (model.precision bf16) is computed in fp32 and rounded once:
// LibTorch 1.13's bf16 kernels for them accumulate in bf16 (the interpolation's output 9.2e-3
// from float64 and its input gradient 1.0e-2, against 1.7e-3 and 2.3e-3 through fp32, the floor
// of rounding to bf16) and run unvectorised (2 x 128 x 32 x 64 -> 64 x 128 on the AVX-512 host:
// forward 14.1 -> 2.1 ms, backward 23.1 -> 3.6 ms; the pool's backward 6.8 -> 3.0 ms). fp32 is
// computed as it comes.

}  // namespace defom::models
