// Depth Anything V2's DPT heads: `depth_head` (inverse depth, frozen) and DEFOM's `depth_feat`
// (trainable: context maps at 1/4, 1/8, 1/16 and the fused map path_1 for both images).
// Names follow the reference: projects, resize_layers, scratch.layerX_rn, scratch.refinenetX,
// scratch.output_conv1/2.
#pragma once

#include <torch/torch.h>

#include <utility>
#include <vector>

#include "models/dinov2.h"

namespace defom::models {

struct DptSpec {
  int64_t features;                   // vits 64, vitb 128, vitl 256, vitg 384
  std::vector<int64_t> out_channels;  // per tapped layer
};
DptSpec dpt_spec(const std::string& encoder);

// ReLU -> conv3x3 -> ReLU -> conv3x3, plus the input.
struct ResidualConvUnitImpl : torch::nn::Module {
  explicit ResidualConvUnitImpl(int64_t features);
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::Conv2d conv1{nullptr}, conv2{nullptr};
};
TORCH_MODULE(ResidualConvUnit);

// DPT feature fusion: (skip + resConfUnit1(x)) -> resConfUnit2 -> bilinear resize
// (align_corners=True) -> 1x1 out_conv.
struct FeatureFusionBlockImpl : torch::nn::Module {
  explicit FeatureFusionBlockImpl(int64_t features);
  // `skip` may be undefined (refinenet4). Output size `size`; empty = twice the input.
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& skip,
                        std::vector<int64_t> size);
  torch::nn::Conv2d out_conv{nullptr};
  ResidualConvUnit resConfUnit1{nullptr}, resConfUnit2{nullptr};
};
TORCH_MODULE(FeatureFusionBlock);

struct DptScratchImpl : torch::nn::Module {
  DptScratchImpl(const DptSpec& spec, bool with_output_convs);
  torch::nn::Conv2d layer1_rn{nullptr}, layer2_rn{nullptr}, layer3_rn{nullptr}, layer4_rn{nullptr};
  FeatureFusionBlock refinenet1{nullptr}, refinenet2{nullptr}, refinenet3{nullptr},
      refinenet4{nullptr};
  torch::nn::Conv2d output_conv1{nullptr};
  torch::nn::Sequential output_conv2{nullptr};
};
TORCH_MODULE(DptScratch);

using DinoFeatures = std::vector<std::pair<torch::Tensor, torch::Tensor>>;

// The shared front of both heads: tokens -> maps -> projects -> resize_layers -> layerX_rn.
struct DptBaseImpl : torch::nn::Module {
  DptBaseImpl(int64_t in_channels, const DptSpec& spec, bool with_output_convs);
  // layerX_rn outputs of the first `batch` samples of each tapped layer.
  std::vector<torch::Tensor> project(const DinoFeatures& feats, int64_t patch_h, int64_t patch_w,
                                     int64_t batch);
  torch::nn::ModuleList projects{nullptr};
  torch::nn::ModuleList resize_layers{nullptr};
  DptScratch scratch{nullptr};
};

// depth_head: inverse depth of the left images (first half of the batch) at (out_h, out_w).
struct DptDepthHeadImpl : DptBaseImpl {
  DptDepthHeadImpl(int64_t in_channels, const DptSpec& spec)
      : DptBaseImpl(in_channels, spec, true) {}
  torch::Tensor forward(const DinoFeatures& feats, int64_t patch_h, int64_t patch_w, int64_t out_h,
                        int64_t out_w);
};
TORCH_MODULE(DptDepthHead);

struct DptFeatOutput {
  std::vector<torch::Tensor> context;   // left images at (oh,ow), (oh/2,ow/2), (oh/4,ow/4)
  torch::Tensor left_feat, right_feat;  // fused path_1 at (oh, ow)
};

// depth_feat: DEFOM's trainable DPT over both images.
struct DptFeatImpl : DptBaseImpl {
  DptFeatImpl(int64_t in_channels, const DptSpec& spec) : DptBaseImpl(in_channels, spec, false) {}
  DptFeatOutput forward(const DinoFeatures& feats, int64_t patch_h, int64_t patch_w, int64_t out_h,
                        int64_t out_w);
};
TORCH_MODULE(DptFeat);

}  // namespace defom::models
