#include "models/corr.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>

namespace defom::models {

namespace {

// Consecutive pixels read windows about one row (W floats) apart: a near-constant stride, but
// rows of a 240-wide level cross a 4 KB page every few pixels and the hardware prefetcher stops
// at page boundaries, so without this the lookups wait on memory (~2x slower).
constexpr int64_t kPrefetchRows = 16;

// A lookup window: taps at x, x+1, ..., x+K-1 along one row, linear interpolation with zero
// padding, the value grid_sample(align_corners=True) gives on a (N, 1, 1, W) input at y = 0.
// All taps of a window share one fractional weight, so only a window that leaves the row needs
// per-tap bounds checks. A window wholly outside (or a non-finite x) reads zeros.
struct Window {
  int64_t x0;    // first left neighbour
  float w0, w1;  // weights of x0 + k and x0 + k + 1
  bool inside;   // every tap and its right neighbour are in [0, W)
  bool empty;    // no tap touches the row
};

inline Window window_at(float x, int64_t W, int64_t K) {
  Window w{0, 0.f, 0.f, false, true};
  if (!(x > -1.f - static_cast<float>(K)) || !(x < static_cast<float>(W))) return w;
  const float fx = std::floor(x);
  w.x0 = static_cast<int64_t>(fx);
  w.w1 = x - fx;
  w.w0 = 1.f - w.w1;
  w.inside = w.x0 >= 0 && w.x0 + K < W;
  w.empty = false;
  return w;
}

inline void lerp_window(const float* row, int64_t W, float x, int64_t K, float* out) {
  const Window w = window_at(x, W, K);
  if (w.empty) {
    std::fill(out, out + K, 0.f);
    return;
  }
  if (w.inside) {
    const float* r = row + w.x0;
    for (int64_t k = 0; k < K; ++k) out[k] = w.w0 * r[k] + w.w1 * r[k + 1];
    return;
  }
  for (int64_t k = 0; k < K; ++k) {
    const int64_t i = w.x0 + k;
    float v = 0.f;
    if (i >= 0 && i < W) v += w.w0 * row[i];
    if (i + 1 >= 0 && i + 1 < W) v += w.w1 * row[i + 1];
    out[k] = v;
  }
}

// Adds the window's gradient into the row's and returns d out / d x contracted with `go`.
inline float lerp_window_backward(const float* row, float* grow, int64_t W, float x, int64_t K,
                                  const float* go) {
  const Window w = window_at(x, W, K);
  if (w.empty) return 0.f;
  float gc = 0.f;
  for (int64_t k = 0; k < K; ++k) {
    const int64_t i = w.x0 + k;
    const bool in0 = w.inside || (i >= 0 && i < W);
    const bool in1 = w.inside || (i + 1 >= 0 && i + 1 < W);
    if (in0) grow[i] += w.w0 * go[k];
    if (in1) grow[i + 1] += w.w1 * go[k];
    gc += go[k] * ((in1 ? row[i + 1] : 0.f) - (in0 ? row[i] : 0.f));
  }
  return gc;
}

inline void prefetch_row(const float* row, int64_t W, const float* centers, int64_t S,
                         int64_t radius) {
  if (S > 1) {  // windows spread over the row (scale lookup): bring the whole row
    for (int64_t i = 0; i < W; i += 16) __builtin_prefetch(row + i);
    return;
  }
  const float c = centers[0];
  if (!(c > -static_cast<float>(W)) || !(c < 2.f * static_cast<float>(W))) return;
  const int64_t x = static_cast<int64_t>(c);
  __builtin_prefetch(row + std::clamp<int64_t>(x - radius, 0, W - 1));
  __builtin_prefetch(row + std::clamp<int64_t>(x + radius + 1, 0, W - 1));
}

// out[n, s*K + k] = lerp(level[n, :], center[n, s] + k - r) for k in [0, 2r]: S lookup windows
// per pixel on one volume level (S = 1 for a pyramid level, len(scale_list) for the scale
// lookup, whose windows then share the row's cache lines). Its own autograd function (gradients
// to the volume and to the centres), so training and inference share one kernel instead of
// grid_sample over a reshaped volume.
struct RowWindowLookup : torch::autograd::Function<RowWindowLookup> {
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& level,
                               const torch::Tensor& center, int64_t radius) {
    auto lv = level.contiguous();
    auto c = center.reshape({level.size(0), -1}).contiguous();
    const int64_t N = lv.size(0), W = lv.size(1), S = c.size(1), K = 2 * radius + 1;
    auto out = torch::empty({N, S * K}, lv.options());
    const float* L = lv.data_ptr<float>();
    const float* C = c.data_ptr<float>();
    float* O = out.data_ptr<float>();
    at::parallel_for(0, N, 256, [&](int64_t begin, int64_t end) {
      for (int64_t n = begin; n < end; ++n) {
        if (n + kPrefetchRows < end)
          prefetch_row(L + (n + kPrefetchRows) * W, W, C + (n + kPrefetchRows) * S, S, radius);
        for (int64_t s = 0; s < S; ++s)
          lerp_window(L + n * W, W, C[n * S + s] - static_cast<float>(radius), K,
                      O + (n * S + s) * K);
      }
    });
    ctx->save_for_backward({lv, c});
    ctx->saved_data["radius"] = radius;
    ctx->saved_data["center_sizes"] = center.sizes();
    return out;
  }

  static torch::autograd::tensor_list backward(torch::autograd::AutogradContext* ctx,
                                               torch::autograd::tensor_list grads) {
    const auto saved = ctx->get_saved_variables();
    const auto& lv = saved[0];
    const auto& c = saved[1];
    const int64_t radius = ctx->saved_data["radius"].toInt();
    auto g = grads[0].contiguous();
    const int64_t N = lv.size(0), W = lv.size(1), S = c.size(1), K = 2 * radius + 1;
    auto grad_level = torch::zeros_like(lv);
    auto grad_center = torch::empty_like(c);
    const float* L = lv.data_ptr<float>();
    const float* C = c.data_ptr<float>();
    const float* G = g.data_ptr<float>();
    float* GL = grad_level.data_ptr<float>();
    float* GC = grad_center.data_ptr<float>();
    // Rows are independent, so the scatter into each row needs no atomics.
    at::parallel_for(0, N, 256, [&](int64_t begin, int64_t end) {
      for (int64_t n = begin; n < end; ++n)
        for (int64_t s = 0; s < S; ++s)
          GC[n * S + s] = lerp_window_backward(L + n * W, GL + n * W, W,
                                               C[n * S + s] - static_cast<float>(radius), K,
                                               G + (n * S + s) * K);
    });
    return {grad_level, grad_center.view(ctx->saved_data["center_sizes"].toIntVector()),
            torch::Tensor()};
  }
};

}  // namespace

torch::Tensor CorrBlock1D::correlation(const torch::Tensor& fmap1, const torch::Tensor& fmap2) {
  const int64_t D = fmap1.size(1);
  // einsum('aijk,aijh->ajkh') as a batched matmul over (b, row).
  auto corr = torch::matmul(fmap1.permute({0, 2, 3, 1}), fmap2.permute({0, 2, 1, 3}));
  return corr / std::sqrt(static_cast<float>(D));
}

CorrBlock1D::CorrBlock1D(const torch::Tensor& fmap1, const torch::Tensor& fmap2, int num_levels,
                         int radius, std::vector<double> scale_list, int scale_radius)
    : num_levels_(num_levels),
      radius_(radius),
      scale_radius_(scale_radius),
      scale_list_(std::move(scale_list)) {
  auto corr = correlation(fmap1.to(torch::kFloat32), fmap2.to(torch::kFloat32));
  batch_ = corr.size(0);
  h_ = corr.size(1);
  w1_ = corr.size(2);
  const int64_t w2 = corr.size(3);
  corr = corr.reshape({batch_ * h_ * w1_, 1, 1, w2});
  pyramid_.push_back(corr.view({batch_ * h_ * w1_, w2}));
  for (int i = 1; i < num_levels_; ++i) {
    corr = torch::avg_pool2d(corr, {1, 2}, {1, 2});
    pyramid_.push_back(corr.view({batch_ * h_ * w1_, corr.size(3)}));
  }
  // The x coordinate of every pixel, computed once per forward (paper, Table 3 footnote).
  coords_ = torch::arange(w1_, fmap1.options().dtype(torch::kFloat32))
                .view({1, 1, w1_})
                .expand({batch_, h_, w1_})
                .reshape({batch_ * h_ * w1_});
  scales_ =
      torch::tensor(std::vector<float>(scale_list_.begin(), scale_list_.end()), coords_.options())
          .view({1, -1});
}

torch::Tensor CorrBlock1D::volume(int level) const {
  return pyramid_.at(level).view({batch_, h_, w1_, -1});
}

torch::Tensor CorrBlock1D::gather(const std::vector<torch::Tensor>& windows) const {
  // (B*H*W1, C) rows are (B, H, W1, C): permuted to (B, C, H, W1) this is a channels-last
  // tensor, the layout the motion encoder's convolutions want, with no copy.
  auto rows = windows.size() == 1 ? windows[0] : torch::cat(windows, 1);
  return rows.view({batch_, h_, w1_, -1}).permute({0, 3, 1, 2});
}

torch::Tensor CorrBlock1D::pyramid_lookup(const torch::Tensor& disp) const {
  auto d = disp.reshape({batch_ * h_ * w1_}).to(torch::kFloat32);
  auto x = coords_ - d;
  std::vector<torch::Tensor> out;
  for (int i = 0; i < num_levels_; ++i) {
    out.push_back(RowWindowLookup::apply(pyramid_[i], x / std::pow(2.0, i), radius_));
  }
  return gather(out);
}

torch::Tensor CorrBlock1D::scale_lookup(const torch::Tensor& disp) const {
  auto d = disp.reshape({batch_ * h_ * w1_, 1}).to(torch::kFloat32);
  // All scales' windows of a pixel in one pass over its row: centres (B*H*W1, S).
  auto centers = coords_.unsqueeze(1) - d * scales_;
  return gather({RowWindowLookup::apply(pyramid_[0], centers, scale_radius_)});
}

}  // namespace defom::models
