// The recurrent update blocks: three ConvGRUs (1/16 -> 1/8 -> 1/4), the motion encoder, the
// disparity head and the convex-upsampling mask head. The same shape serves DEFOM's
// `scale_update_block` (its head predicts a scale, paper Eq. 5) and the RAFT-Stereo
// `update_block` (its head predicts a delta).
#pragma once

#include <torch/torch.h>

#include <array>
#include <utility>
#include <vector>

namespace defom::models {

struct DispHeadImpl : torch::nn::Module {
  DispHeadImpl(int64_t input_dim, int64_t hidden_dim);
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::Conv2d conv1{nullptr}, conv2{nullptr};
};
TORCH_MODULE(DispHead);

// z = sigmoid(convz[h,x] + cz), r = sigmoid(convr[h,x] + cr), q = tanh(convq[r*h,x] + cq),
// h' = (1-z) h + z q. czrq = {[cz, cr], cq}: the gates' context terms, computed once per forward.
struct ConvGRUImpl : torch::nn::Module {
  ConvGRUImpl(int64_t hidden_dim, int64_t input_dim);
  torch::Tensor forward(const torch::Tensor& h, const std::vector<torch::Tensor>& czrq,
                        const std::vector<torch::Tensor>& inputs);
  torch::nn::Conv2d convz{nullptr}, convr{nullptr}, convq{nullptr};

 private:
  // [convz; convr] stacked: z and r read the same input, so they run as one convolution.
  std::pair<torch::Tensor, torch::Tensor> zr_weight_and_bias();
  // The stacked weight is kept while convz and convr are unchanged: the same storage at the
  // same version (loading, optimizer steps, layout or dtype changes all change one of them), and
  // the same grad mode. With autograd, one concatenation serves all the forward's iterations
  // (not one copy each, saved for each backward), and the Winograd filter transform of it is
  // computed once (winograd_conv.cpp). Not a parameter: the state dict keeps convz and convr.
  torch::Tensor zr_weight_, zr_bias_;
  std::array<const void*, 4> zr_ptrs_{};
  std::array<int64_t, 4> zr_versions_{};
  bool zr_autograd_ = false;
};
TORCH_MODULE(ConvGRU);

struct BasicMotionEncoderImpl : torch::nn::Module {
  explicit BasicMotionEncoderImpl(int64_t cor_planes);
  torch::Tensor forward(const torch::Tensor& disp, const torch::Tensor& corr);
  torch::nn::Conv2d convc1{nullptr}, convc2{nullptr}, convd1{nullptr}, convd2{nullptr},
      conv{nullptr};
};
TORCH_MODULE(BasicMotionEncoder);

struct UpdateOutput {
  torch::Tensor mask;  // 0.25 * mask head: convex-upsampling logits (B, 9*f*f, H, W); undefined
                       // when not asked for
  torch::Tensor head;  // raw disparity-head output (B, 1, H, W)
};

struct MultiUpdateBlockImpl : torch::nn::Module {
  MultiUpdateBlockImpl(int64_t cor_planes, const std::vector<int>& hidden_dims, int n_gru_layers,
                       int n_downsample);
  // net: hidden states [1/4, 1/8, 1/16] (updated in place); inp: per level {[cz, cr], cq}.
  UpdateOutput forward(std::vector<torch::Tensor>& net,
                       const std::vector<std::vector<torch::Tensor>>& inp,
                       const torch::Tensor& corr, const torch::Tensor& disp, bool want_mask = true);
  int n_gru_layers;
  BasicMotionEncoder encoder{nullptr};
  ConvGRU gru08{nullptr}, gru16{nullptr}, gru32{nullptr};
  DispHead disp_head{nullptr};
  torch::nn::Sequential mask{nullptr};
};
TORCH_MODULE(MultiUpdateBlock);

}  // namespace defom::models
