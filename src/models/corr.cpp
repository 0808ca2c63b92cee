#include "models/corr.h"

#include <ATen/Parallel.h>

#include <cmath>

namespace defom::models {

namespace {

// Linear interpolation along one row with zero padding: the value grid_sample(align_corners=True)
// gives on a (N, 1, 1, W) input at y = 0, computed without the normalise/unnormalise round trip.
inline float lerp_row(const float* row, int64_t W, float x) {
  const float fx = std::floor(x);
  const int64_t x0 = static_cast<int64_t>(fx);
  const float w1 = x - fx;
  float v = 0.f;
  if (x0 >= 0 && x0 < W) v += (1.f - w1) * row[x0];
  if (x0 + 1 >= 0 && x0 + 1 < W) v += w1 * row[x0 + 1];
  return v;
}

// out[n, k] = lerp(level[n, :], center[n] + k - r) for k in [0, 2r]: the lookup window of one
// pixel. Its own autograd function (gradients to the volume and to the centres), so training and
// inference share one kernel instead of grid_sample over a reshaped volume.
struct RowWindowLookup : torch::autograd::Function<RowWindowLookup> {
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& level,
                               const torch::Tensor& center, int64_t radius) {
    auto lv = level.contiguous();
    auto c = center.contiguous();
    const int64_t N = lv.size(0), W = lv.size(1), K = 2 * radius + 1;
    auto out = torch::empty({N, K}, lv.options());
    const float* L = lv.data_ptr<float>();
    const float* C = c.data_ptr<float>();
    float* O = out.data_ptr<float>();
    at::parallel_for(0, N, 256, [&](int64_t begin, int64_t end) {
      for (int64_t n = begin; n < end; ++n) {
        const float* row = L + n * W;
        for (int64_t k = 0; k < K; ++k)
          O[n * K + k] = lerp_row(row, W, C[n] + static_cast<float>(k - radius));
      }
    });
    ctx->save_for_backward({lv, c});
    ctx->saved_data["radius"] = radius;
    return out;
  }

  static torch::autograd::tensor_list backward(torch::autograd::AutogradContext* ctx,
                                               torch::autograd::tensor_list grads) {
    const auto saved = ctx->get_saved_variables();
    const auto& lv = saved[0];
    const auto& c = saved[1];
    const int64_t radius = ctx->saved_data["radius"].toInt();
    auto g = grads[0].contiguous();
    const int64_t N = lv.size(0), W = lv.size(1), K = 2 * radius + 1;
    auto grad_level = torch::zeros_like(lv);
    auto grad_center = torch::zeros_like(c);
    const float* L = lv.data_ptr<float>();
    const float* C = c.data_ptr<float>();
    const float* G = g.data_ptr<float>();
    float* GL = grad_level.data_ptr<float>();
    float* GC = grad_center.data_ptr<float>();
    // Rows are independent, so the scatter into each row needs no atomics.
    at::parallel_for(0, N, 256, [&](int64_t begin, int64_t end) {
      for (int64_t n = begin; n < end; ++n) {
        const float* row = L + n * W;
        float* grow = GL + n * W;
        float gc = 0.f;
        for (int64_t k = 0; k < K; ++k) {
          const float x = C[n] + static_cast<float>(k - radius);
          const float fx = std::floor(x);
          const int64_t x0 = static_cast<int64_t>(fx);
          const float w1 = x - fx, go = G[n * K + k];
          const bool in0 = x0 >= 0 && x0 < W, in1 = x0 + 1 >= 0 && x0 + 1 < W;
          if (in0) grow[x0] += (1.f - w1) * go;
          if (in1) grow[x0 + 1] += w1 * go;
          gc += go * ((in1 ? row[x0 + 1] : 0.f) - (in0 ? row[x0] : 0.f));
        }
        GC[n] = gc;
      }
    });
    return {grad_level, grad_center, torch::Tensor()};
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
  auto d = disp.reshape({batch_ * h_ * w1_}).to(torch::kFloat32);
  std::vector<torch::Tensor> out;
  for (double s : scale_list_) {
    out.push_back(RowWindowLookup::apply(pyramid_[0], coords_ - s * d, scale_radius_));
  }
  return gather(out);
}

}  // namespace defom::models
