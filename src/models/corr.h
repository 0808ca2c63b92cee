// The 1D correlation volume of RAFT-Stereo and its two lookups:
//   pyramid lookup (delta update): levels of 1D average pooling, radius `corr_radius` around x - d
//   scale lookup (DEFOM's scale update): level 0 only, radius `scale_corr_radius` around x - s*d
//   for every s in `scale_list`.
#pragma once

#include <torch/torch.h>

#include <vector>

namespace defom::models {

class CorrBlock1D {
 public:
  // fmap1, fmap2: (B, D, H, W). Builds C[b,i,j,k] = <f1[:,i,j], f2[:,i,k]> / sqrt(D) and its
  // pyramid. The lookups answer in `out_format`: channels-last is their windows' own layout (no
  // copy); Contiguous (NCHW) copies them, for a motion encoder that runs faster in NCHW.
  CorrBlock1D(const torch::Tensor& fmap1, const torch::Tensor& fmap2, int num_levels, int radius,
              std::vector<double> scale_list, int scale_radius,
              at::MemoryFormat out_format = at::MemoryFormat::ChannelsLast);

  // disp: (B, 1, H, W). Returns (B, num_levels*(2r+1), H, W) in out_format.
  torch::Tensor pyramid_lookup(const torch::Tensor& disp) const;
  // Returns (B, len(scale_list)*(2R+1), H, W) in out_format.
  torch::Tensor scale_lookup(const torch::Tensor& disp) const;

  // Level l of the volume as (B, H, W1, W2 / 2^l).
  torch::Tensor volume(int level) const;

  static torch::Tensor correlation(const torch::Tensor& fmap1, const torch::Tensor& fmap2);

 private:
  // Lookup windows (B*H*W1, K_i) side by side as a (B, sum K_i, H, W1) tensor in out_format.
  torch::Tensor gather(const std::vector<torch::Tensor>& windows) const;

  int num_levels_, radius_, scale_radius_;
  at::MemoryFormat out_format_;
  std::vector<double> scale_list_;
  int64_t batch_, h_, w1_;
  std::vector<torch::Tensor> pyramid_;  // (B*H*W1, W2/2^l)
  torch::Tensor coords_;                // (B*H*W1,) x coordinate of each pixel
  torch::Tensor scales_;                // (1, S) scale_list
};

}  // namespace defom::models
