// The correlation lookups' kernel (models/corr.cpp): linear interpolation of windows along the
// rows of a correlation volume level, with its backward, as one autograd function.
#pragma once

#include <torch/torch.h>

namespace defom::models {

// level: (N, W) rows of one correlation volume level; center: N x S window centres (any shape
// with N * S elements). Returns (N, S * (2 * radius + 1)): out[n, s*K + k] =
// lerp(level[n, :], center[n, s] + k - radius), zero outside the row (grid_sample with
// align_corners=True and zero padding on a (N, 1, 1, W) input). Differentiable in both inputs.
// The hand-written kernel for float32 CPU tensors, else (another dtype or device) the ATen
// expression below.
torch::Tensor row_window_lookup(const torch::Tensor& level, const torch::Tensor& center,
                                int64_t radius);

// The same through ATen's grid_sample (the fallback, and the reference the kernel is tested
// against).
torch::Tensor row_window_lookup_aten(const torch::Tensor& level, const torch::Tensor& center,
                                     int64_t radius);

}  // namespace defom::models
