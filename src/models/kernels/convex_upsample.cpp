#include "models/kernels/convex_upsample.h"

#include <ATen/Parallel.h>
#include <ATen/record_function.h>

#include <vector>

namespace defom::models {

namespace {

// The reference's expression makes nine ATen passes over the (N, 9 f f, H, W) weights per
// training iteration (softmax, im2col, product, sum, permute copy; and backward the product's,
// the sum's, the softmax's and im2col's): 0.17 s of one profiled 256x512 training step on the
// AVX-512 host, 0.12 s this way. The softmax stays ATen's (vectorised); the rest is one pass
// each way, a row of low-resolution pixels at a time.

// The nine neighbours of row h of one disparity plane, times f, zero outside the map:
// u[j W + w] = f disp[h + j / 3 - 1, w + j % 3 - 1].
void neighbours(const float* plane, int64_t H, int64_t W, int64_t h, float f, float* u) {
  for (int64_t j = 0; j < 9; ++j) {
    const int64_t y = h + j / 3 - 1, dx = j % 3 - 1;
    float* uj = u + j * W;
    if (y < 0 || y >= H) {
      std::fill(uj, uj + W, 0.f);
      continue;
    }
    const float* row = plane + y * W;
    for (int64_t w = 0; w < W; ++w) {
      const int64_t x = w + dx;
      uj[w] = x >= 0 && x < W ? f * row[x] : 0.f;
    }
  }
}

// The per-(n, h) loop shared by both directions: fn(n, h, d, a, u, buf) for every disparity
// channel d and sub-pixel row a, with u the nine neighbour rows of channel d (9 x W) and buf
// scratch for one output row's f sub-pixel columns (f x W). Each (n, h) runs on one thread.
template <typename Fn>
void for_rows(const torch::Tensor& disp, int64_t f, const Fn& fn) {
  const int64_t N = disp.size(0), D = disp.size(1), H = disp.size(2), W = disp.size(3);
  const float* P = disp.data_ptr<float>();
  at::parallel_for(0, N * H, 1, [&](int64_t begin, int64_t end) {
    std::vector<float> u(9 * W), buf(f * W);
    for (int64_t nh = begin; nh < end; ++nh) {
      const int64_t n = nh / H, h = nh % H;
      for (int64_t d = 0; d < D; ++d) {
        neighbours(P + (n * D + d) * H * W, H, W, h, static_cast<float>(f), u.data());
        for (int64_t a = 0; a < f; ++a) fn(n, h, d, a, u.data(), buf.data());
      }
    }
  });
}

struct ConvexUpsample : torch::autograd::Function<ConvexUpsample> {
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& disp,
                               const torch::Tensor& mask, int64_t f) {
    RECORD_FUNCTION("defom::convex_upsample", std::vector<c10::IValue>({disp, mask}));
    const auto d = disp.contiguous();
    const int64_t N = d.size(0), D = d.size(1), H = d.size(2), W = d.size(3), ff = f * f;
    const int64_t HW = H * W;
    // (N, 9, ff, H, W), contiguous: the weights of neighbour j for sub-pixel s at [n][j][s].
    const auto m = at::_softmax(mask.contiguous().view({N, 9, ff, H, W}), 1, false);
    auto out = torch::empty({N, D, f * H, f * W}, d.options());
    const float* M = m.data_ptr<float>();
    float* O = out.data_ptr<float>();
    for_rows(d, f, [&](int64_t n, int64_t h, int64_t c, int64_t a, const float* u, float* buf) {
      // buf[b W + w]: the sub-pixel (a, b) of pixel w; sum over j in the reference's order (the
      // products rounded, then added: no FMA in this baseline-ISA file).
      for (int64_t b = 0; b < f; ++b) {
        const float* ms = M + (n * 9 * ff + a * f + b) * HW + h * W;
        float* acc = buf + b * W;
        for (int64_t w = 0; w < W; ++w) acc[w] = ms[w] * u[w];
        for (int64_t j = 1; j < 9; ++j) {
          const float* mj = ms + j * ff * HW;
          const float* uj = u + j * W;
          for (int64_t w = 0; w < W; ++w) acc[w] += mj[w] * uj[w];
        }
      }
      float* orow = O + ((n * D + c) * f * H + f * h + a) * f * W;
      for (int64_t w = 0; w < W; ++w)
        for (int64_t b = 0; b < f; ++b) orow[w * f + b] = buf[b * W + w];
    });
    ctx->save_for_backward({d, m});
    ctx->saved_data["f"] = f;
    return out;
  }

  // With up = sum_j m_j u_j: d up / d logit_j = m_j (u_j - up) (the softmax's Jacobian), and
  // d up / d u_j = m_j, gathered back to the neighbours' pixels (im2col's adjoint) times f.
  static torch::autograd::tensor_list backward(torch::autograd::AutogradContext* ctx,
                                               torch::autograd::tensor_list grads) {
    RECORD_FUNCTION("defom::convex_upsample_backward", std::vector<c10::IValue>({grads[0]}));
    const auto saved = ctx->get_saved_variables();
    const auto& d = saved[0];
    const auto& m = saved[1];
    const int64_t f = ctx->saved_data["f"].toInt();
    const bool want_disp = ctx->needs_input_grad(0), want_mask = ctx->needs_input_grad(1);
    const auto g = grads[0].contiguous();
    const int64_t N = d.size(0), D = d.size(1), H = d.size(2), W = d.size(3), ff = f * f;
    const int64_t HW = H * W;
    torch::Tensor gm, t;
    if (want_mask) {
      gm = D == 1 ? torch::empty({N, 9 * ff, H, W}, d.options())
                  : torch::zeros({N, 9 * ff, H, W}, d.options());
    }
    // t[n, c, j, h, w] = sum over the sub-pixels of m_j g: the gradient of neighbour j of (h, w).
    if (want_disp) t = torch::zeros({N, D, 9, H, W}, d.options());
    const float* M = m.data_ptr<float>();
    const float* G = g.data_ptr<float>();
    float* GM = want_mask ? gm.data_ptr<float>() : nullptr;
    float* T = want_disp ? t.data_ptr<float>() : nullptr;
    for_rows(d, f, [&](int64_t n, int64_t h, int64_t c, int64_t a, const float* u, float* buf) {
      // buf[b W + w]: the output gradient of sub-pixel (a, b) of pixel w.
      const float* grow = G + ((n * D + c) * f * H + f * h + a) * f * W;
      for (int64_t w = 0; w < W; ++w)
        for (int64_t b = 0; b < f; ++b) buf[b * W + w] = grow[w * f + b];
      // Every (n, h) runs on one thread: its rows of gm and t have no other writer.
      float* tr = T ? T + (n * D + c) * 9 * HW + h * W : nullptr;
      for (int64_t b = 0; b < f; ++b) {
        const int64_t s = (n * 9 * ff + a * f + b) * HW + h * W;
        const float* ms = M + s;
        const float* gb = buf + b * W;
        if (tr) {
          for (int64_t j = 0; j < 9; ++j) {
            const float* mj = ms + j * ff * HW;
            float* tj = tr + j * HW;
            for (int64_t w = 0; w < W; ++w) tj[w] += mj[w] * gb[w];
          }
        }
        if (!GM) continue;
        float* gs = GM + s;
        for (int64_t w = 0; w < W; ++w) {
          float up = 0.f;
          for (int64_t j = 0; j < 9; ++j) up += ms[j * ff * HW + w] * u[j * W + w];
          for (int64_t j = 0; j < 9; ++j) {
            const float v = ms[j * ff * HW + w] * gb[w] * (u[j * W + w] - up);
            if (D == 1) {
              gs[j * ff * HW + w] = v;
            } else {
              gs[j * ff * HW + w] += v;  // D > 1: the channels' terms
            }
          }
        }
      }
    });
    torch::Tensor gd;
    if (want_disp) {
      // gd[y, x] = f sum_j t_j[y - dy_j, x - dx_j] over the neighbours inside the map.
      gd = torch::empty({N, D, H, W}, d.options());
      float* GD = gd.data_ptr<float>();
      const float fs = static_cast<float>(f);
      at::parallel_for(0, N * D * H, 1, [&](int64_t begin, int64_t end) {
        for (int64_t i = begin; i < end; ++i) {
          const int64_t nc = i / H, y = i % H;
          float* row = GD + nc * HW + y * W;
          std::fill(row, row + W, 0.f);
          for (int64_t j = 0; j < 9; ++j) {
            const int64_t h = y - (j / 3 - 1), dx = j % 3 - 1;
            if (h < 0 || h >= H) continue;
            const float* tj = T + (nc * 9 + j) * HW + h * W;
            for (int64_t x = 0; x < W; ++x) {
              const int64_t w = x - dx;
              if (w >= 0 && w < W) row[x] += tj[w];
            }
          }
          for (int64_t x = 0; x < W; ++x) row[x] *= fs;
        }
      });
    }
    return {gd, gm, torch::Tensor()};
  }
};

}  // namespace

KernelPath convex_upsample_path(const torch::Tensor& disp, const torch::Tensor& mask, int64_t f) {
  const bool kernel =
      kernel_choice() != KernelChoice::kAten && disp.scalar_type() == torch::kFloat32 &&
      mask.scalar_type() == torch::kFloat32 && disp.device().is_cpu() && mask.device().is_cpu() &&
      disp.dim() == 4 && mask.dim() == 4 && f >= 1 && mask.size(0) == disp.size(0) &&
      mask.size(1) == 9 * f * f && mask.size(2) == disp.size(2) && mask.size(3) == disp.size(3);
  return kernel ? KernelPath::kGeneric : KernelPath::kAten;
}

torch::Tensor convex_upsample(const torch::Tensor& disp, const torch::Tensor& mask, int64_t f) {
  if (convex_upsample_path(disp, mask, f) == KernelPath::kAten)
    return convex_upsample_aten(disp, mask, f);
  return ConvexUpsample::apply(disp, mask, f);
}

torch::Tensor convex_upsample_aten(const torch::Tensor& disp, const torch::Tensor& mask,
                                   int64_t f) {
  const int64_t N = disp.size(0), D = disp.size(1), H = disp.size(2), W = disp.size(3);
  auto m = mask.view({N, 1, 9, f, f, H, W}).softmax(2);
  auto up = torch::im2col(disp * static_cast<double>(f), {3, 3}, {1, 1}, {1, 1}, {1, 1});
  up = up.view({N, D, 9, 1, 1, H, W});
  up = (m * up).sum(2);
  return up.permute({0, 1, 4, 2, 5, 3}).reshape({N, D, f * H, f * W});
}

}  // namespace defom::models
