// tanh in place for the GRUs' candidate state and the hidden states' initialisation
// (models/update.cpp, models/kernels/gru_gates.cpp, models/defom_stereo.cpp).
#pragma once

#include <torch/torch.h>

#include "models/cpu_features.h"

namespace defom::models {

// t = tanh(t), returning t. ATen's tanh runs SLEEF's 1-ulp AVX2 kernel on the AVX-512 host
// (4.4 ms per 1 x 128 x 136 x 240 call, 32 a 544x960 forward; 0.6 ms here); the AVX-512 path
// (avx512_math.h) is within 2 ulp of float64 (tests/models/test_kernels.cpp).
torch::Tensor& tanh_inplace(torch::Tensor& t);

// kAvx512 for a dense float32 CPU tensor that needs no gradient, on an AVX-512 CPU, unless
// kernel_choice() is aten or generic; kAten (Tensor::tanh_) otherwise.
KernelPath tanh_inplace_path(const torch::Tensor& t);

}  // namespace defom::models
