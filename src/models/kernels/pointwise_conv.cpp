#include "models/kernels/pointwise_conv.h"

#include <ATen/record_function.h>

#include "models/kernels/dense_products.h"
#include "models/kernels/onednn_gemm.h"
#include "models/ops.h"

namespace defom::models {

namespace {

// y[n] (Co, P) = w (Co, C) x[n] (C, P) + b, P = H * W.
torch::Tensor pointwise_forward(const torch::Tensor& x, const torch::Tensor& w,
                                const torch::Tensor& b) {
  const int64_t N = x.size(0), C = x.size(1), P = x.size(2) * x.size(3), Co = w.size(0);
  auto y = torch::empty({N, Co, x.size(2), x.size(3)}, x.options());
  float beta = 0.f;
  if (b.defined()) {  // C = b, then C = w x + C (the bias first, as ATen's addmm)
    y.copy_(b.view({1, Co, 1, 1}).expand_as(y));
    beta = 1.f;
  }
  for (int64_t n = 0; n < N; ++n) {
    onednn_sgemm('N', 'N', Co, P, C, 1.f, w.data_ptr<float>(), C, x.data_ptr<float>() + n * C * P,
                 P, beta, y.data_ptr<float>() + n * Co * P, P);
  }
  return y;
}

struct PointwiseConv : torch::autograd::Function<PointwiseConv> {
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& x,
                               const torch::Tensor& w2, const torch::Tensor& b) {
    RECORD_FUNCTION("defom::conv1x1", std::vector<c10::IValue>({x, w2}));
    const auto w = w2.contiguous();
    ctx->save_for_backward({x, w});
    return pointwise_forward(x, w, b);
  }

  static torch::autograd::tensor_list backward(torch::autograd::AutogradContext* ctx,
                                               torch::autograd::tensor_list grads) {
    const auto saved = ctx->get_saved_variables();
    const auto& x = saved[0];
    const auto& w = saved[1];
    const auto gy = grads[0].contiguous();
    RECORD_FUNCTION("defom::conv1x1_backward", std::vector<c10::IValue>({x, gy}));
    const int64_t N = x.size(0), C = x.size(1), P = x.size(2) * x.size(3), Co = w.size(0);
    const float* G = gy.data_ptr<float>();
    torch::Tensor gx, gw, gb;
    if (ctx->needs_input_grad(0)) {
      // dx[n] (C, P) = w^T (C, Co) gy[n] (Co, P), with w^T made contiguous first: oneDNN ran
      // this product at ~400 GFLOP/s so and ~190 with op(A) = A^T (256 x 8192 x 144).
      const auto wt = w.t().contiguous();
      gx = torch::empty_like(x);
      for (int64_t n = 0; n < N; ++n) {
        onednn_sgemm('N', 'N', C, P, Co, 1.f, wt.data_ptr<float>(), Co, G + n * Co * P, P, 0.f,
                     gx.data_ptr<float>() + n * C * P, P);
      }
    }
    if (ctx->needs_input_grad(1)) {  // dw (Co, C) = sum over n of gy[n] (Co, P) x[n]^T (P, C)
      gw = torch::empty({Co, C}, w.options());
      for (int64_t n = 0; n < N; ++n) {
        onednn_sgemm('N', 'T', Co, C, P, 1.f, G + n * Co * P, P, x.data_ptr<float>() + n * C * P, P,
                     n == 0 ? 0.f : 1.f, gw.data_ptr<float>(), C);
      }
    }
    if (ctx->needs_input_grad(2)) gb = gy.sum({0, 2, 3});
    return {gx, gw, gb};
  }
};

}  // namespace

bool pointwise_conv_applies(const torch::nn::Conv2dImpl& m, const torch::Tensor& x) {
  return is_plain_conv(m, 1) && onednn_products_take({x, m.weight}) && x.dim() == 4 &&
         x.is_contiguous() && x.numel() > 0;
}

torch::Tensor pointwise_conv_forward(torch::nn::Conv2dImpl& m, const torch::Tensor& x) {
  if (!pointwise_conv_applies(m, x)) return m.forward(x);
  const auto w2 = m.weight.reshape({m.weight.size(0), m.weight.size(1)});
  // An autograd function's inputs must be defined: no bias is a zero one (no gradient asked).
  return PointwiseConv::apply(x, w2,
                              m.bias.defined() ? m.bias : torch::zeros({w2.size(0)}, w2.options()));
}

}  // namespace defom::models
