// Small tensor operations shared by several of the reference's modules.
#pragma once

#include <torch/torch.h>

namespace defom::models {

// Bilinear resize with align_corners=True: the reference's F.interpolate(..., mode="bilinear",
// align_corners=True) in the DPT heads, the DAv2 input resize and the depth init.
torch::Tensor resize_bilinear_ac(const torch::Tensor& x, int64_t h, int64_t w);

}  // namespace defom::models
