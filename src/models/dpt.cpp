#include "models/dpt.h"

#include <stdexcept>

#include "models/ops.h"

namespace defom::models {

namespace nn = torch::nn;

DptSpec dpt_spec(const std::string& encoder) {
  if (encoder == "vits") return {64, {48, 96, 192, 384}};
  if (encoder == "vitb") return {128, {96, 192, 384, 768}};
  if (encoder == "vitl") return {256, {256, 512, 1024, 1024}};
  if (encoder == "vitg") return {384, {1536, 1536, 1536, 1536}};
  throw std::invalid_argument("unknown dinov2_encoder '" + encoder + "'");
}

static nn::Conv2d conv(int64_t in, int64_t out, int64_t k, int64_t stride = 1, int64_t pad = 0,
                       bool bias = true) {
  return nn::Conv2d(nn::Conv2dOptions(in, out, k).stride(stride).padding(pad).bias(bias));
}

ResidualConvUnitImpl::ResidualConvUnitImpl(int64_t f) {
  conv1 = register_module("conv1", conv(f, f, 3, 1, 1));
  conv2 = register_module("conv2", conv(f, f, 3, 1, 1));
}

torch::Tensor ResidualConvUnitImpl::forward(const torch::Tensor& x) {
  auto out = conv2(torch::relu(conv1(torch::relu(x))));
  return out + x;
}

FeatureFusionBlockImpl::FeatureFusionBlockImpl(int64_t f) {
  out_conv = register_module("out_conv", conv(f, f, 1));
  resConfUnit1 = register_module("resConfUnit1", ResidualConvUnit(f));
  resConfUnit2 = register_module("resConfUnit2", ResidualConvUnit(f));
}

torch::Tensor FeatureFusionBlockImpl::forward(const torch::Tensor& x, const torch::Tensor& skip,
                                              std::vector<int64_t> size) {
  auto out = x;
  if (skip.defined()) out = out + resConfUnit1(skip);
  out = resConfUnit2(out);
  if (size.empty()) size = {out.size(2) * 2, out.size(3) * 2};
  out = resize_bilinear_ac(out, size[0], size[1]);
  return out_conv(out);
}

DptScratchImpl::DptScratchImpl(const DptSpec& s, bool with_output_convs) {
  const int64_t f = s.features;
  layer1_rn = register_module("layer1_rn", conv(s.out_channels[0], f, 3, 1, 1, false));
  layer2_rn = register_module("layer2_rn", conv(s.out_channels[1], f, 3, 1, 1, false));
  layer3_rn = register_module("layer3_rn", conv(s.out_channels[2], f, 3, 1, 1, false));
  layer4_rn = register_module("layer4_rn", conv(s.out_channels[3], f, 3, 1, 1, false));
  refinenet1 = register_module("refinenet1", FeatureFusionBlock(f));
  refinenet2 = register_module("refinenet2", FeatureFusionBlock(f));
  refinenet3 = register_module("refinenet3", FeatureFusionBlock(f));
  refinenet4 = register_module("refinenet4", FeatureFusionBlock(f));
  if (with_output_convs) {
    output_conv1 = register_module("output_conv1", conv(f, f / 2, 3, 1, 1));
    output_conv2 = register_module(
        "output_conv2",
        nn::Sequential(conv(f / 2, 32, 3, 1, 1), nn::ReLU(), conv(32, 1, 1), nn::ReLU()));
  }
}

DptBaseImpl::DptBaseImpl(int64_t in_channels, const DptSpec& s, bool with_output_convs) {
  const auto& oc = s.out_channels;
  projects = register_module("projects", nn::ModuleList());
  for (int64_t c : oc) projects->push_back(conv(in_channels, c, 1));
  resize_layers = register_module("resize_layers", nn::ModuleList());
  resize_layers->push_back(
      nn::ConvTranspose2d(nn::ConvTranspose2dOptions(oc[0], oc[0], 4).stride(4)));
  resize_layers->push_back(
      nn::ConvTranspose2d(nn::ConvTranspose2dOptions(oc[1], oc[1], 2).stride(2)));
  resize_layers->push_back(nn::Identity());
  resize_layers->push_back(conv(oc[3], oc[3], 3, 2, 1));
  scratch = register_module("scratch", DptScratch(s, with_output_convs));
}

std::vector<torch::Tensor> DptBaseImpl::project(const DinoFeatures& feats, int64_t patch_h,
                                                int64_t patch_w, int64_t batch) {
  std::vector<torch::Tensor> layers;
  for (size_t i = 0; i < feats.size(); ++i) {
    auto x = feats[i].first.narrow(0, 0, batch);
    x = x.permute({0, 2, 1}).reshape({x.size(0), x.size(2), patch_h, patch_w});
    x = projects[i]->as<nn::Conv2d>()->forward(x);
    if (i == 0) x = resize_layers[0]->as<nn::ConvTranspose2d>()->forward(x);
    if (i == 1) x = resize_layers[1]->as<nn::ConvTranspose2d>()->forward(x);
    if (i == 3) x = resize_layers[3]->as<nn::Conv2d>()->forward(x);
    layers.push_back(x);
  }
  return {scratch->layer1_rn(layers[0]), scratch->layer2_rn(layers[1]),
          scratch->layer3_rn(layers[2]), scratch->layer4_rn(layers[3])};
}

torch::Tensor DptDepthHeadImpl::forward(const DinoFeatures& feats, int64_t patch_h, int64_t patch_w,
                                        int64_t out_h, int64_t out_w) {
  // Only the left images (first half of the batch) get a depth.
  auto rn = project(feats, patch_h, patch_w, feats[0].first.size(0) / 2);
  auto& s = *scratch;
  auto path4 = s.refinenet4->forward(rn[3], torch::Tensor(), {rn[2].size(2), rn[2].size(3)});
  auto path3 = s.refinenet3->forward(path4, rn[2], {rn[1].size(2), rn[1].size(3)});
  auto path2 = s.refinenet2->forward(path3, rn[1], {rn[0].size(2), rn[0].size(3)});
  auto path1 = s.refinenet1->forward(path2, rn[0], {rn[0].size(2), rn[0].size(3)});
  auto out = s.output_conv1(path1);
  out = resize_bilinear_ac(out, out_h, out_w);
  return s.output_conv2->forward(out);
}

DptFeatOutput DptFeatImpl::forward(const DinoFeatures& feats, int64_t patch_h, int64_t patch_w,
                                   int64_t out_h, int64_t out_w) {
  const int64_t batch = feats[0].first.size(0);
  auto rn = project(feats, patch_h, patch_w, batch);
  // DEFOM resizes the four maps to 1/4, 1/8, 1/16, 1/32 of the stereo input before fusing.
  rn[0] = resize_bilinear_ac(rn[0], out_h, out_w);
  rn[1] = resize_bilinear_ac(rn[1], out_h / 2, out_w / 2);
  rn[2] = resize_bilinear_ac(rn[2], out_h / 4, out_w / 4);
  rn[3] = resize_bilinear_ac(rn[3], out_h / 8, out_w / 8);
  DptFeatOutput out;
  for (int i = 0; i < 3; ++i) out.context.push_back(rn[i].narrow(0, 0, batch / 2));
  auto& s = *scratch;
  auto path4 = s.refinenet4->forward(rn[3], torch::Tensor(), {rn[2].size(2), rn[2].size(3)});
  auto path3 = s.refinenet3->forward(path4, rn[2], {rn[1].size(2), rn[1].size(3)});
  auto path2 = s.refinenet2->forward(path3, rn[1], {rn[0].size(2), rn[0].size(3)});
  auto path1 = s.refinenet1->forward(path2, rn[0], {rn[0].size(2), rn[0].size(3)});
  out.left_feat = path1.narrow(0, 0, batch / 2);
  out.right_feat = path1.narrow(0, batch / 2, batch - batch / 2);
  return out;
}

}  // namespace defom::models
