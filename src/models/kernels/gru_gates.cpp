#include "models/kernels/gru_gates.h"

#include <ATen/Parallel.h>
#include <ATen/record_function.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "models/kernels/tanh.h"

namespace defom::models {

namespace {

// In ATen the gates are ten passes over the hidden state's size forward (add, sigmoid, r h, the
// second concatenation, add, tanh, lerp) and about twenty backward (lerp's three products,
// tanh's, r h's two, the split's concatenation, sigmoid's, and the sums of h's and x's gradients
// from the two concatenations), all memory-bound. Here the sigmoid stays ATen's and the tanh is
// tanh_inplace's (both vectorised, on fresh tensors in place), and each function is one more
// pass forward and one backward, over (n, channel) planes. At gru08's training shapes
// (2 x 128 x 64 x 128) on the AVX-512 host, before tanh_inplace: forward 6.8 -> 6.2 ms,
// backward 10.2 -> 7.7 ms; most of what was left forward was the sigmoid and tanh themselves.

template <typename Fn>
void for_planes(int64_t planes, const Fn& fn) {
  at::parallel_for(0, planes, 1, [&](int64_t begin, int64_t end) {
    for (int64_t p = begin; p < end; ++p) fn(p);
  });
}

// The (n, channel) planes of an (N, C, H, W) tensor [h, x], h its first hd channels: x's planes
// copied from `src` to `dst` (they pass through the reset gate both ways), fn(n, c, p) for h's
// (p the plane's index).
template <typename Fn>
void for_h_planes(int64_t N, int64_t C, int64_t hd, int64_t HW, const float* src, float* dst,
                  const Fn& fn) {
  for_planes(N * C, [&](int64_t p) {
    const int64_t n = p / C, c = p % C;
    if (c >= hd) {
      std::copy(src + p * HW, src + (p + 1) * HW, dst + p * HW);
    } else {
      fn(n, c, p);
    }
  });
}

// The reference's h = (1 - z) h + z q (ConvGRUImpl's ATen path calls torch::lerp, the same up
// to rounding; ATen's branches on z, which the sigmoid keeps near 0.5, and did not vectorise
// here).
inline float blend(float h, float q, float z) { return (1.f - z) * h + z * q; }

struct ResetGate : torch::autograd::Function<ResetGate> {
  static torch::autograd::tensor_list forward(torch::autograd::AutogradContext* ctx,
                                              const torch::Tensor& zr, const torch::Tensor& c0,
                                              const torch::Tensor& hx, int64_t hd) {
    RECORD_FUNCTION("defom::gru_reset_gate", std::vector<c10::IValue>({zr, hx}));
    const int64_t N = hx.size(0), C = hx.size(1), HW = hx.size(2) * hx.size(3);
    // z and r each their own tensor (z is an output and Update keeps it; kept together they
    // would be the (N, 2 hd) sigmoid plus a copy of z per iteration).
    auto gate = [&](int64_t first) {
      auto g = torch::empty({N, hd, hx.size(2), hx.size(3)}, hx.options());
      at::add_out(g, zr.narrow(1, first, hd), c0.narrow(1, first, hd));
      return g.sigmoid_();
    };
    auto z = gate(0), r = gate(hd);
    auto hxq = torch::empty_like(hx);
    const float* R = r.data_ptr<float>();
    const float* X = hx.data_ptr<float>();
    float* Q = hxq.data_ptr<float>();
    for_h_planes(N, C, hd, HW, X, Q, [&](int64_t n, int64_t c, int64_t p) {
      const float* x = X + p * HW;
      float* q = Q + p * HW;
      const float* rp = R + (n * hd + c) * HW;
      for (int64_t i = 0; i < HW; ++i) q[i] = rp[i] * x[i];
    });
    ctx->save_for_backward({z, r, hx});
    ctx->saved_data["hd"] = hd;
    return {z, hxq};
  }

  // d/d zr of sigmoid: s (1 - s) (ATen's sigmoid_backward: g (1 - s) s); z's gradient is gz, r's
  // is g_rh h; h's part of hx gets g_rh r, x's passes through.
  static torch::autograd::tensor_list backward(torch::autograd::AutogradContext* ctx,
                                               torch::autograd::tensor_list grads) {
    RECORD_FUNCTION("defom::gru_reset_gate_backward", std::vector<c10::IValue>({grads[1]}));
    const auto saved = ctx->get_saved_variables();
    const auto& z = saved[0];
    const auto& r = saved[1];
    const auto& hx = saved[2];
    const int64_t hd = ctx->saved_data["hd"].toInt();
    const auto gz = grads[0].defined() ? grads[0].contiguous() : torch::Tensor();
    const auto gq = grads[1].defined() ? grads[1].contiguous() : torch::zeros_like(hx);
    const int64_t N = hx.size(0), C = hx.size(1), HW = hx.size(2) * hx.size(3);
    auto gs = torch::empty({N, 2 * hd, hx.size(2), hx.size(3)}, hx.options());
    auto ghx = torch::empty_like(hx);
    const float* Z = z.data_ptr<float>();
    const float* R = r.data_ptr<float>();
    const float* X = hx.data_ptr<float>();
    const float* GZ = gz.defined() ? gz.data_ptr<float>() : nullptr;
    const float* GQ = gq.data_ptr<float>();
    float* GS = gs.data_ptr<float>();
    float* GX = ghx.data_ptr<float>();
    for_h_planes(N, C, hd, HW, GQ, GX, [&](int64_t n, int64_t c, int64_t p) {
      const float* g = GQ + p * HW;
      float* gx = GX + p * HW;
      const float* x = X + p * HW;
      const float* zp = Z + (n * hd + c) * HW;
      const float* rp = R + (n * hd + c) * HW;
      float* gsz = GS + (n * 2 * hd + c) * HW;
      float* gsr = gsz + hd * HW;
      if (GZ) {
        const float* gzp = GZ + (n * hd + c) * HW;
        for (int64_t i = 0; i < HW; ++i) gsz[i] = gzp[i] * (1.f - zp[i]) * zp[i];
      } else {
        std::fill(gsz, gsz + HW, 0.f);
      }
      for (int64_t i = 0; i < HW; ++i) {
        gsr[i] = g[i] * x[i] * (1.f - rp[i]) * rp[i];
        gx[i] = g[i] * rp[i];
      }
    });
    // zr and c0 have the same gradient (their sum is what the sigmoid reads).
    return {gs, gs, ghx, torch::Tensor()};
  }
};

struct Update : torch::autograd::Function<Update> {
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& q,
                               const torch::Tensor& c1, const torch::Tensor& h,
                               const torch::Tensor& z) {
    RECORD_FUNCTION("defom::gru_update", std::vector<c10::IValue>({q, h}));
    auto t = at::add(q, c1);
    tanh_inplace(t);
    auto out = torch::empty_like(h);
    const int64_t HW = h.size(2) * h.size(3);
    const float* T = t.data_ptr<float>();
    const float* H = h.data_ptr<float>();
    const float* Z = z.data_ptr<float>();
    float* O = out.data_ptr<float>();
    for_planes(h.size(0) * h.size(1), [&](int64_t p) {
      const int64_t o = p * HW;
      for (int64_t i = o; i < o + HW; ++i) O[i] = blend(H[i], T[i], Z[i]);
    });
    ctx->save_for_backward({t, h, z});
    return out;
  }

  // With t = tanh(q + c1): d/dt = z, d/dh = 1 - z, d/dz = t - h, d/dq = d/dt (1 - t^2) (ATen's
  // tanh_backward).
  static torch::autograd::tensor_list backward(torch::autograd::AutogradContext* ctx,
                                               torch::autograd::tensor_list grads) {
    RECORD_FUNCTION("defom::gru_update_backward", std::vector<c10::IValue>({grads[0]}));
    const auto saved = ctx->get_saved_variables();
    const auto& t = saved[0];
    const auto& h = saved[1];
    const auto& z = saved[2];
    const auto g = grads[0].contiguous();
    auto gt = torch::empty_like(t), gh = torch::empty_like(h), gz = torch::empty_like(z);
    const int64_t HW = h.size(2) * h.size(3);
    const float* T = t.data_ptr<float>();
    const float* H = h.data_ptr<float>();
    const float* Z = z.data_ptr<float>();
    const float* G = g.data_ptr<float>();
    float* GT = gt.data_ptr<float>();
    float* GH = gh.data_ptr<float>();
    float* GZ = gz.data_ptr<float>();
    for_planes(h.size(0) * h.size(1), [&](int64_t p) {
      const int64_t o = p * HW;
      for (int64_t i = o; i < o + HW; ++i) {
        GT[i] = G[i] * Z[i] * (1.f - T[i] * T[i]);
        GH[i] = G[i] * (1.f - Z[i]);
        GZ[i] = G[i] * (T[i] - H[i]);
      }
    });
    return {gt, gt, gh, gz};
  }
};

bool nchw_float(const torch::Tensor& t) {
  return t.defined() && t.device().is_cpu() && t.scalar_type() == torch::kFloat32 && t.dim() == 4 &&
         t.is_contiguous();
}

}  // namespace

KernelPath gru_gates_path(const torch::Tensor& zr, const torch::Tensor& c0, const torch::Tensor& hx,
                          const torch::Tensor& h, const torch::Tensor& c1) {
  const bool kernel =
      kernel_choice() != KernelChoice::kAten && nchw_float(zr) && nchw_float(c0) &&
      nchw_float(hx) && nchw_float(h) && nchw_float(c1) && zr.sizes() == c0.sizes() &&
      h.sizes() == c1.sizes() && zr.size(0) == h.size(0) && zr.size(1) == 2 * h.size(1) &&
      zr.size(2) == h.size(2) && zr.size(3) == h.size(3) && hx.size(0) == h.size(0) &&
      hx.size(1) >= h.size(1) && hx.size(2) == h.size(2) && hx.size(3) == h.size(3);
  return kernel ? KernelPath::kGeneric : KernelPath::kAten;
}

std::pair<torch::Tensor, torch::Tensor> gru_reset_gate(const torch::Tensor& zr,
                                                       const torch::Tensor& c0,
                                                       const torch::Tensor& hx, int64_t hd) {
  auto out = ResetGate::apply(zr, c0, hx, hd);
  return {out[0], out[1]};
}

torch::Tensor gru_update(const torch::Tensor& q, const torch::Tensor& c1, const torch::Tensor& h,
                         const torch::Tensor& z) {
  return Update::apply(q, c1, h, z);
}

}  // namespace defom::models
