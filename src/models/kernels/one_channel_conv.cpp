#include "models/kernels/one_channel_conv.h"

#include <ATen/Parallel.h>
#include <ATen/record_function.h>

#include "models/kernels/dense_products.h"
#include "models/kernels/onednn_gemm.h"
#include "models/kernels/winograd_conv.h"
#include "models/ops.h"

namespace defom::models {

namespace {

// dst[y][x] += src[y + dy][x + dx] for the rows y0 <= y < y1 of H x W planes, nothing where the
// source is outside the plane: tap (dy, dx) of a 3x3 correlation, or with (-dy, -dx) its adjoint.
void add_shifted(const float* src, float* dst, int64_t H, int64_t W, int64_t dy, int64_t dx,
                 int64_t y0, int64_t y1) {
  const int64_t x0 = dx < 0 ? -dx : 0, x1 = dx > 0 ? W - dx : W;
  for (int64_t y = y0; y < y1; ++y) {
    const int64_t ys = y + dy;
    if (ys < 0 || ys >= H) continue;
    const float* __restrict s = src + ys * W + dx;
    float* __restrict d = dst + y * W;
    for (int64_t x = x0; x < x1; ++x) d[x] += s[x];
  }
}

// The 3x3 taps k = 3 ky + kx as offsets (ky - 1, kx - 1).
constexpr int64_t kTaps = 9;
inline int64_t tap_dy(int64_t k) { return k / 3 - 1; }
inline int64_t tap_dx(int64_t k) { return k % 3 - 1; }

struct OneChannelConv3x3 : torch::autograd::Function<OneChannelConv3x3> {
  // x (N, C, H, W), w9 (9, C) with w9[k][c] = w[0][c][ky][kx], b (1).
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& x,
                               const torch::Tensor& w9, const torch::Tensor& b) {
    RECORD_FUNCTION("defom::conv3x3_to_one", std::vector<c10::IValue>({x, w9}));
    const auto w = w9.contiguous();
    ctx->save_for_backward({x, w});
    const int64_t N = x.size(0), C = x.size(1), H = x.size(2), W = x.size(3), P = H * W;
    auto taps = torch::empty({kTaps, P}, x.options());
    auto y = torch::empty({N, 1, H, W}, x.options());
    const float bias = b.item<float>();
    for (int64_t n = 0; n < N; ++n) {
      onednn_sgemm('N', 'N', kTaps, P, C, 1.f, w.data_ptr<float>(), C,
                   x.data_ptr<float>() + n * C * P, P, 0.f, taps.data_ptr<float>(), P);
      float* out = y.data_ptr<float>() + n * P;
      const float* t = taps.data_ptr<float>();
      at::parallel_for(0, H, 16, [&](int64_t r0, int64_t r1) {
        for (int64_t r = r0; r < r1; ++r) {
          for (int64_t x_ = 0; x_ < W; ++x_) out[r * W + x_] = bias;
        }
        for (int64_t k = 0; k < kTaps; ++k)
          add_shifted(t + k * P, out, H, W, tap_dy(k), tap_dx(k), r0, r1);
      });
    }
    return y;
  }

  static torch::autograd::tensor_list backward(torch::autograd::AutogradContext* ctx,
                                               torch::autograd::tensor_list grads) {
    const auto saved = ctx->get_saved_variables();
    const auto& x = saved[0];
    const auto& w = saved[1];
    const auto gy = grads[0].contiguous();
    RECORD_FUNCTION("defom::conv3x3_to_one_backward", std::vector<c10::IValue>({x, gy}));
    const int64_t N = x.size(0), C = x.size(1), H = x.size(2), W = x.size(3), P = H * W;
    // G9[k] = gy shifted by the tap's adjoint: G9[k][y][x] = gy[y - dy][x - dx].
    auto g9 = torch::zeros({kTaps, P}, x.options());
    torch::Tensor gx, gw;
    if (ctx->needs_input_grad(0)) gx = torch::empty_like(x);
    if (ctx->needs_input_grad(1)) gw = torch::empty({kTaps, C}, w.options());
    const auto wt = ctx->needs_input_grad(0) ? w.t().contiguous() : torch::Tensor();  // (C, 9)
    for (int64_t n = 0; n < N; ++n) {
      const float* g = gy.data_ptr<float>() + n * P;
      float* s = g9.data_ptr<float>();
      if (n > 0) g9.zero_();
      at::parallel_for(0, kTaps, 1, [&](int64_t k0, int64_t k1) {
        for (int64_t k = k0; k < k1; ++k) {
          add_shifted(g, s + k * P, H, W, -tap_dy(k), -tap_dx(k), 0, H);
        }
      });
      if (gx.defined()) {  // dx[n] (C, P) = W9^T (C, 9) G9 (9, P)
        onednn_sgemm('N', 'N', C, P, kTaps, 1.f, wt.data_ptr<float>(), kTaps, s, P, 0.f,
                     gx.data_ptr<float>() + n * C * P, P);
      }
      if (gw.defined()) {  // dW9 (9, C) += G9 (9, P) x[n]^T (P, C)
        onednn_sgemm('N', 'T', kTaps, C, P, 1.f, s, P, x.data_ptr<float>() + n * C * P, P,
                     n == 0 ? 0.f : 1.f, gw.data_ptr<float>(), C);
      }
    }
    torch::Tensor gb;
    if (ctx->needs_input_grad(2)) gb = gy.sum().view({1});
    return {gx, gw, gb};
  }
};

}  // namespace

bool one_channel_conv3x3_applies(const torch::nn::Conv2dImpl& m, const torch::Tensor& x) {
  return is_plain_conv(m, 3) && m.options.out_channels() == 1 &&
         onednn_products_take({x, m.weight}) && x.dim() == 4 && x.is_contiguous() && x.numel() > 0;
}

torch::Tensor one_channel_conv3x3_forward(torch::nn::Conv2dImpl& m, const torch::Tensor& x) {
  if (!one_channel_conv3x3_applies(m, x)) return conv_forward(m, x);
  const int64_t C = m.weight.size(1);
  const auto w9 = m.weight.reshape({C, kTaps}).t();  // (9, C)
  return OneChannelConv3x3::apply(
      x, w9, m.bias.defined() ? m.bias : torch::zeros({1}, m.weight.options()));
}

}  // namespace defom::models
