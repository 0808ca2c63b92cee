#include "models/kernels/avg_pool.h"

#include <ATen/Parallel.h>
#include <ATen/record_function.h>

#include <algorithm>
#include <vector>

namespace defom::models {

namespace {

// ATen's NCHW average pool runs one output at a time through the window's bounds (2 x 128 x 64 x
// 128 -> 32 x 64: 2.3 ms forward and 2.1 ms backward in the training step on the AVX-512 host;
// 4.7 ms a call at 544x960 inference). Here an output row is its input rows added in ATen's
// order, vectorised along the row, the window's bounds resolved per row and at the row's ends.

// Rows [2 o - 1, 2 o + 1] of the input (those inside [0, H)) for output row o.
struct Rows {
  int64_t begin, end;
};
inline Rows window_rows(int64_t o, int64_t H) {
  return {std::max<int64_t>(2 * o - 1, 0), std::min<int64_t>(2 * o + 2, H)};
}

// An output row accumulates its input rows one after the other, each as its three columns 2 ow - 1,
// 2 ow, 2 ow + 1 (those inside the row): the order of ATen's window loop, vectorised along ow.
// `acc` is scratch for one output row.
void pool_plane(const float* x, int64_t H, int64_t W, float* y, int64_t Ho, int64_t Wo,
                float* acc) {
  // Output columns [1, full) have all three input columns inside the row (2 ow + 1 <= W - 1);
  // column 0 and those from `full` on are clipped.
  const int64_t full = std::max<int64_t>(1, std::min(Wo, W / 2));
  auto clipped = [&](const float* xr, int64_t ow) {
    const int64_t w0 = std::max<int64_t>(2 * ow - 1, 0), w1 = std::min<int64_t>(2 * ow + 2, W);
    for (int64_t iw = w0; iw < w1; ++iw) acc[ow] += xr[iw];
  };
  for (int64_t oh = 0; oh < Ho; ++oh) {
    const Rows r = window_rows(oh, H);
    std::fill(acc, acc + Wo, 0.f);
    for (int64_t ih = r.begin; ih < r.end; ++ih) {
      const float* xr = x + ih * W;
      clipped(xr, 0);
      for (int64_t ow = 1; ow < full; ++ow) {
        float v = acc[ow];
        v += xr[2 * ow - 1];
        v += xr[2 * ow];
        v += xr[2 * ow + 1];
        acc[ow] = v;
      }
      for (int64_t ow = full; ow < Wo; ++ow) clipped(xr, ow);
    }
    float* yr = y + oh * Wo;
    for (int64_t ow = 0; ow < Wo; ++ow) yr[ow] = acc[ow] / 9.f;
  }
}

// The input gradient: every input pixel the sum of gy / 9 over the windows that hold it, in the
// order ATen's backward adds them (windows row-major): row 2 k of the input is in window row k
// alone, row 2 k + 1 in rows k and k + 1 (where that exists), and likewise along a row. `d` is
// scratch for gy / 9 (Ho x Wo).
void pool_plane_backward(const float* gy, int64_t Ho, int64_t Wo, float* gx, int64_t H, int64_t W,
                         float* d) {
  for (int64_t i = 0; i < Ho * Wo; ++i) d[i] = gy[i] / 9.f;
  for (int64_t ih = 0; ih < H; ++ih) {
    const int64_t oh0 = ih / 2, oh1 = std::min<int64_t>((ih + 1) / 2, Ho - 1);
    const float* a = d + oh0 * Wo;
    const float* b = oh1 != oh0 ? d + oh1 * Wo : nullptr;
    float* gr = gx + ih * W;
    // Columns 2 k (window k alone), then 2 k + 1 (windows k and k + 1 where both exist).
    for (int64_t k = 0; 2 * k < W; ++k) gr[2 * k] = b ? a[k] + b[k] : a[k];
    for (int64_t k = 0; 2 * k + 1 < W; ++k) {
      if (k + 1 < Wo) {
        gr[2 * k + 1] = b ? a[k] + a[k + 1] + b[k] + b[k + 1] : a[k] + a[k + 1];
      } else {
        gr[2 * k + 1] = b ? a[k] + b[k] : a[k];
      }
    }
  }
}

int64_t pooled(int64_t n) { return (n - 1) / 2 + 1; }

struct AvgPool3x3s2 : torch::autograd::Function<AvgPool3x3s2> {
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& x) {
    RECORD_FUNCTION("defom::avg_pool3x3s2", std::vector<c10::IValue>({x}));
    const int64_t N = x.size(0), C = x.size(1), H = x.size(2), W = x.size(3);
    const int64_t Ho = pooled(H), Wo = pooled(W);
    auto y = torch::empty({N, C, Ho, Wo}, x.options());
    const float* X = x.data_ptr<float>();
    float* Y = y.data_ptr<float>();
    at::parallel_for(0, N * C, 1, [&](int64_t begin, int64_t end) {
      std::vector<float> acc(Wo);
      for (int64_t p = begin; p < end; ++p)
        pool_plane(X + p * H * W, H, W, Y + p * Ho * Wo, Ho, Wo, acc.data());
    });
    ctx->saved_data["H"] = H;
    ctx->saved_data["W"] = W;
    return y;
  }

  static torch::autograd::tensor_list backward(torch::autograd::AutogradContext* ctx,
                                               torch::autograd::tensor_list grads) {
    RECORD_FUNCTION("defom::avg_pool3x3s2_backward", std::vector<c10::IValue>({grads[0]}));
    const auto gy = grads[0].contiguous();
    const int64_t N = gy.size(0), C = gy.size(1), Ho = gy.size(2), Wo = gy.size(3);
    const int64_t H = ctx->saved_data["H"].toInt(), W = ctx->saved_data["W"].toInt();
    auto gx = torch::empty({N, C, H, W}, gy.options());
    const float* G = gy.data_ptr<float>();
    float* GX = gx.data_ptr<float>();
    at::parallel_for(0, N * C, 1, [&](int64_t begin, int64_t end) {
      std::vector<float> d(Ho * Wo);
      for (int64_t p = begin; p < end; ++p)
        pool_plane_backward(G + p * Ho * Wo, Ho, Wo, GX + p * H * W, H, W, d.data());
    });
    return {gx};
  }
};

}  // namespace

KernelPath avg_pool3x3s2_path(const torch::Tensor& x) {
  const bool kernel = kernel_choice() != KernelChoice::kAten && x.device().is_cpu() &&
                      x.scalar_type() == torch::kFloat32 && x.dim() == 4 && x.is_contiguous() &&
                      x.size(2) > 0 && x.size(3) > 0;
  return kernel ? KernelPath::kGeneric : KernelPath::kAten;
}

torch::Tensor avg_pool3x3s2(const torch::Tensor& x) {
  if (avg_pool3x3s2_path(x) == KernelPath::kAten) return torch::avg_pool2d(x, 3, 2, 1);
  return AvgPool3x3s2::apply(x);
}

}  // namespace defom::models
