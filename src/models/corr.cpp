#include "models/corr.h"

#include <algorithm>
#include <cmath>

#include "models/kernels/row_window_lookup.h"

namespace defom::models {

torch::Tensor CorrBlock1D::correlation(const torch::Tensor& fmap1, const torch::Tensor& fmap2) {
  const int64_t D = fmap1.size(1);
  // einsum('aijk,aijh->ajkh') as a batched matmul over (b, row).
  auto corr = torch::matmul(fmap1.permute({0, 2, 3, 1}), fmap2.permute({0, 2, 1, 3}));
  return corr / std::sqrt(static_cast<float>(D));
}

CorrBlock1D::CorrBlock1D(const torch::Tensor& fmap1, const torch::Tensor& fmap2, int num_levels,
                         int radius, std::vector<double> scale_list, int scale_radius,
                         at::MemoryFormat out_format)
    : num_levels_(num_levels),
      radius_(radius),
      scale_radius_(scale_radius),
      out_format_(out_format),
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
  // tensor with no copy; NCHW costs one copy of these few planes.
  auto rows = windows.size() == 1 ? windows[0] : torch::cat(windows, 1);
  return rows.view({batch_, h_, w1_, -1}).permute({0, 3, 1, 2}).contiguous(out_format_);
}

torch::Tensor CorrBlock1D::pyramid_lookup(const torch::Tensor& disp) const {
  auto d = disp.reshape({batch_ * h_ * w1_}).to(torch::kFloat32);
  auto x = coords_ - d;
  std::vector<torch::Tensor> out;
  for (int i = 0; i < num_levels_; ++i) {
    out.push_back(row_window_lookup(pyramid_[i], x / std::pow(2.0, i), radius_));
  }
  return gather(out);
}

torch::Tensor CorrBlock1D::scale_lookup(const torch::Tensor& disp) const {
  auto d = disp.reshape({batch_ * h_ * w1_, 1}).to(torch::kFloat32);
  // All scales' windows of a pixel in one pass over its row: centres (B*H*W1, S).
  auto centers = coords_.unsqueeze(1) - d * scales_;
  return gather({row_window_lookup(pyramid_[0], centers, scale_radius_)});
}

}  // namespace defom::models
