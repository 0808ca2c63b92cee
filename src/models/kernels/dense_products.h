// The frozen DINOv2's matrix products on oneDNN's sgemm (onednn_gemm.h): its linear layers and
// the attention's two batched products, where no autograd graph is recorded (the encoder is
// frozen and its input needs no gradient). LibTorch's matmul ran them on OpenBLAS at ~200
// GFLOP/s with OPENBLAS_CORETYPE=Haswell (the build machines' setting) and the attention's
// 513 x 64 x 513 products at ~100; oneDNN runs the linear layers at 270-430 on the same AVX-512
// host whatever that variable says. Same sums, another summation order: ~1e-7 relative.
#pragma once

#include <torch/torch.h>

#include <initializer_list>

namespace defom::models {

// Whether the products of these tensors take oneDNN: oneDNN built in, kernel_choice() not aten,
// no autocast (its bf16 casts would be bypassed), the defined ones float32 CPU tensors, and no
// graph to record (grad mode off, or none requires grad).
bool dense_products_on_onednn(std::initializer_list<torch::Tensor> tensors);

// m(x): x W^T + b (bias first, as ATen's addmm), on oneDNN where dense_products_on_onednn.
torch::Tensor linear_forward(torch::nn::LinearImpl& m, const torch::Tensor& x);

// out[i][j] = a[i][j] b[i][j] for 4-D tensors (I, J, M, K) x (I, J, K, N) -> out (I, J, M, N),
// written in place (any strides with out's last one 1; a and b with a unit stride in one of
// their last two dimensions, as transposed and sliced views have). On oneDNN (where
// dense_products_on_onednn) one single-threaded sgemm per matrix, the matrices spread over
// LibTorch's threads; else torch::matmul (into out where it is contiguous).
void batched_matmul_out(const torch::Tensor& out, const torch::Tensor& a, const torch::Tensor& b);

}  // namespace defom::models
