// The CNN encoders of RAFT-Stereo with DEFOM's additions, and the DAv2 wrapper:
//   fnet  = BasicEncoder (instance norm, 256 out) + `convd` of the DPT fused map (CFE)
//   cnet  = MultiBasicEncoder (batch norm) + `conv08/16/32` of the DPT context maps (CCE)
//   defomencoder = Depth Anything V2 (`depth_anything.pretrained/depth_head/depth_feat`)
#pragma once

#include <torch/torch.h>

#include <map>
#include <string>
#include <vector>

#include "models/dinov2.h"
#include "models/dpt.h"
#include "models/kernels/norm_act.h"

namespace defom::models {

// batch | group | instance | none, as the reference's norm_fn.
Norm make_norm(const std::string& norm_fn, int64_t channels);

// conv3x3 -> norm1 -> ReLU. norm2 (and norm3 when in != out) exist in the reference but are
// unused; they are kept so state dicts match.
struct ConvBlockImpl : torch::nn::Module {
  ConvBlockImpl(int64_t in, int64_t out, const std::string& norm_fn, int64_t stride = 1);
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::Conv2d conv{nullptr};
  Norm norm1, norm2, norm3;
};
TORCH_MODULE(ConvBlock);

struct ResidualBlockImpl : torch::nn::Module {
  ResidualBlockImpl(int64_t in, int64_t planes, const std::string& norm_fn, int64_t stride = 1);
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::Conv2d conv1{nullptr}, conv2{nullptr};
  Norm norm1, norm2, norm3;
  torch::nn::Sequential downsample{nullptr};  // 1x1 conv + norm3 (the same module) when needed
};
TORCH_MODULE(ResidualBlock);

// fnet. `d_dim` > 0 builds `convd` (CFE): the DPT fused map is added before the 1x1 output conv.
struct BasicEncoderImpl : torch::nn::Module {
  BasicEncoderImpl(int64_t d_dim, int64_t output_dim, const std::string& norm_fn,
                   int64_t downsample);
  // x: both images batch-concatenated; dfeat: their fused DPT maps (undefined without CFE).
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& dfeat);
  torch::nn::Conv2d conv1{nullptr}, conv2{nullptr};
  Norm norm1;
  torch::nn::Sequential layer1{nullptr}, layer2{nullptr}, layer3{nullptr};
  ConvBlock convd{nullptr};
};
TORCH_MODULE(BasicEncoder);

// cnet: hidden and context maps at 1/4, 1/8, 1/16. `d_dim` > 0 builds conv08/16/32 (CCE).
struct MultiBasicEncoderImpl : torch::nn::Module {
  MultiBasicEncoderImpl(int64_t d_dim, const std::vector<int>& hidden_dims,
                        const std::string& norm_fn, int64_t downsample, double drop_path_rate);
  // outputs[level][0] = hidden-state pre-activation, [1] = context pre-activation.
  std::vector<std::vector<torch::Tensor>> forward(const torch::Tensor& x,
                                                  const std::vector<torch::Tensor>& dfeats,
                                                  int num_layers);
  torch::Tensor drop_path(const torch::Tensor& x) const;
  double drop_path_rate;
  Norm norm1;
  torch::nn::Conv2d conv1{nullptr};
  torch::nn::Sequential layer1{nullptr}, layer2{nullptr}, layer3{nullptr}, layer4{nullptr},
      layer5{nullptr};
  ConvBlock conv08{nullptr}, conv16{nullptr}, conv32{nullptr};
  torch::nn::ModuleList outputs08{nullptr}, outputs16{nullptr}, outputs32{nullptr};
};
TORCH_MODULE(MultiBasicEncoder);

// defomencoder.depth_anything: DINOv2 + the heads a variant uses.
struct DepthAnythingV2Impl : torch::nn::Module {
  DepthAnythingV2Impl(const std::string& encoder, bool with_depth_head, bool with_depth_feat);
  DinoVisionTransformer pretrained{nullptr};
  DptDepthHead depth_head{nullptr};
  DptFeat depth_feat{nullptr};
};
TORCH_MODULE(DepthAnythingV2);

struct DefomEncoderOutput {
  std::vector<torch::Tensor> context;   // CCE maps (left) at 1/4, 1/8, 1/16
  torch::Tensor left_feat, right_feat;  // CFE maps
  torch::Tensor idepth;                 // raw DAv2 inverse depth (left), (B,1,oh,ow)
  torch::Tensor init_disp;              // depth initialisation (paper Eq. 1 with the code's 0.01)
};

struct DefomEncoderImpl : torch::nn::Module {
  DefomEncoderImpl(const std::string& encoder, double idepth_scale, bool with_depth_head,
                   bool with_depth_feat);
  // left/right: normalised images; sizes: {ih, iw, oh, ow} from danv2_io_size.
  // `trace` (optional) receives the reference's named intermediates.
  DefomEncoderOutput forward(const torch::Tensor& left, const torch::Tensor& right,
                             const std::vector<int64_t>& sizes,
                             std::map<std::string, torch::Tensor>* trace);
  int64_t out_dim() const { return feature_dim; }
  double idepth_scale;
  int64_t feature_dim;
  DepthAnythingV2 depth_anything{nullptr};
};
TORCH_MODULE(DefomEncoder);

// REFERENCE.md step 2: {ih, iw, oh, ow}.
std::vector<int64_t> danv2_io_size(int64_t h, int64_t w, int64_t n_downsample);

}  // namespace defom::models
