#include "models/extractor.h"

#include <cmath>
#include <stdexcept>

#include "models/kernels/norm_act.h"
#include "models/kernels/winograd_conv.h"
#include "models/ops.h"
#include "models/sync_batchnorm.h"

namespace defom::models {

namespace nn = torch::nn;

Norm make_norm(const std::string& norm_fn, int64_t c) {
  // SyncBatchNorm2d is BatchNorm2d until a process group is attached (distributed training).
  if (norm_fn == "batch") return Norm(nn::AnyModule(SyncBatchNorm2d(c)));
  if (norm_fn == "instance") return Norm(nn::AnyModule(nn::InstanceNorm2d(c)));
  if (norm_fn == "group") return Norm(nn::AnyModule(nn::GroupNorm(nn::GroupNormOptions(c / 8, c))));
  if (norm_fn == "none") return Norm(nn::AnyModule(nn::Identity()));
  throw std::invalid_argument("unknown norm_fn '" + norm_fn + "' (batch, group, instance, none)");
}

static nn::Conv2d conv(int64_t in, int64_t out, int64_t k, int64_t stride = 1, int64_t pad = 0) {
  return nn::Conv2d(nn::Conv2dOptions(in, out, k).stride(stride).padding(pad));
}

// Kaiming-normal (fan_out, relu) for convs, weight 1 / bias 0 for norms: the reference's
// initialisation of both CNN encoders.
static void init_encoder(nn::Module& m) {
  torch::NoGradGuard ng;
  for (auto& sub : m.modules(/*include_self=*/false)) {
    if (auto* c = sub->as<nn::Conv2d>()) {
      nn::init::kaiming_normal_(c->weight, 0.0, torch::kFanOut, torch::kReLU);
    } else if (auto* bn = sub->as<SyncBatchNorm2d>()) {
      if (bn->weight.defined()) bn->weight.fill_(1.0);
      if (bn->bias.defined()) bn->bias.zero_();
    } else if (auto* gn = sub->as<nn::GroupNorm>()) {
      if (gn->weight.defined()) gn->weight.fill_(1.0);
      if (gn->bias.defined()) gn->bias.zero_();
    }
  }
}

// A block's norm1 and norm2, and norm3 when it changes shape (the skip path's norm), chosen once
// here from norm_fn and registered under the reference's names after the block's convolutions.
template <class Block>
void register_norms(Block& block, const std::string& norm_fn, int64_t channels, bool with_norm3) {
  block.norm1 = make_norm(norm_fn, channels);
  block.register_module("norm1", block.norm1.ptr());
  block.norm2 = make_norm(norm_fn, channels);
  block.register_module("norm2", block.norm2.ptr());
  if (with_norm3) {
    block.norm3 = make_norm(norm_fn, channels);
    block.register_module("norm3", block.norm3.ptr());
  }
}

ConvBlockImpl::ConvBlockImpl(int64_t in, int64_t out, const std::string& norm_fn, int64_t stride) {
  conv =
      register_module("conv", nn::Conv2d(nn::Conv2dOptions(in, out, 3).padding(1).stride(stride)));
  register_norms(*this, norm_fn, out, !(stride == 1 && in == out));
}

torch::Tensor ConvBlockImpl::forward(const torch::Tensor& x) {
  return norm_act(norm1, conv_forward(*conv, x), true);
}

ResidualBlockImpl::ResidualBlockImpl(int64_t in, int64_t planes, const std::string& norm_fn,
                                     int64_t stride) {
  conv1 = register_module("conv1",
                          nn::Conv2d(nn::Conv2dOptions(in, planes, 3).padding(1).stride(stride)));
  conv2 = register_module("conv2", nn::Conv2d(nn::Conv2dOptions(planes, planes, 3).padding(1)));
  const bool reshapes = !(stride == 1 && in == planes);
  register_norms(*this, norm_fn, planes, reshapes);
  if (reshapes) {
    // The reference registers norm3 itself and again as downsample.1 (one module, two keys).
    downsample = nn::Sequential();
    downsample->push_back(nn::Conv2d(nn::Conv2dOptions(in, planes, 1).stride(stride)));
    downsample->push_back(norm3.module());
    register_module("downsample", downsample);
  }
}

torch::Tensor ResidualBlockImpl::forward(const torch::Tensor& x) {
  // The 3x3 stride-1 convolutions take Winograd under model.winograd where it is measured
  // faster (conv_forward: winograd_is_faster).
  auto y = norm_act(norm1, conv_forward(*conv1, x), true);
  y = norm_act(norm2, conv_forward(*conv2, y), true);
  // downsample = Sequential(conv 1x1, norm3): the same computation through norm_act.
  auto skip = downsample ? norm_act(norm3, downsample[0]->as<nn::Conv2d>()->forward(x), false) : x;
  if (!torch::GradMode::is_enabled()) return y.add_(skip).relu_();
  return torch::relu(skip + y);
}

static nn::Sequential make_layer(int64_t& in_planes, int64_t dim, const std::string& norm_fn,
                                 int64_t stride) {
  nn::Sequential layer(ResidualBlock(in_planes, dim, norm_fn, stride),
                       ResidualBlock(dim, dim, norm_fn, 1));
  in_planes = dim;
  return layer;
}

// The stem both encoders share (the reference's BasicEncoder / MultiBasicEncoder __init__):
// norm1, conv1 (7x7, stride 2 when downsample > 2), layer1-3 (64, 96, 128 channels, strided when
// downsample > 1 / > 0), registered in this order (the state dict's). Returns in_planes (128).
template <class Encoder>
int64_t register_stem(Encoder& e, const std::string& norm_fn, int64_t downsample) {
  e.norm1 = make_norm(norm_fn, 64);
  e.register_module("norm1", e.norm1.ptr());
  e.conv1 = e.register_module("conv1", conv(3, 64, 7, 1 + (downsample > 2), 3));
  int64_t in_planes = 64;
  e.layer1 = e.register_module("layer1", make_layer(in_planes, 64, norm_fn, 1));
  e.layer2 = e.register_module("layer2", make_layer(in_planes, 96, norm_fn, 1 + (downsample > 1)));
  e.layer3 = e.register_module("layer3", make_layer(in_planes, 128, norm_fn, 1 + (downsample > 0)));
  return in_planes;
}

BasicEncoderImpl::BasicEncoderImpl(int64_t d_dim, int64_t output_dim, const std::string& norm_fn,
                                   int64_t downsample) {
  register_stem(*this, norm_fn, downsample);
  if (d_dim > 0) convd = register_module("convd", ConvBlock(d_dim, 128, norm_fn));
  conv2 = register_module("conv2", conv(128, output_dim, 1));
  init_encoder(*this);
}

torch::Tensor BasicEncoderImpl::forward(const torch::Tensor& x, const torch::Tensor& dfeat) {
  auto y = norm_act(norm1, conv1(x), true);
  y = layer3->forward(layer2->forward(layer1->forward(y)));
  if (convd) y = y + convd(dfeat);  // CFE
  return conv2(y);
}

MultiBasicEncoderImpl::MultiBasicEncoderImpl(int64_t d_dim, const std::vector<int>& hidden_dims,
                                             const std::string& norm_fn, int64_t downsample,
                                             double drop_path)
    : drop_path_rate(drop_path) {
  int64_t in_planes = register_stem(*this, norm_fn, downsample);
  layer4 = register_module("layer4", make_layer(in_planes, 128, norm_fn, 2));
  layer5 = register_module("layer5", make_layer(in_planes, 128, norm_fn, 2));
  // output_dim = [hidden_dims, context_dims] with context_dims = hidden_dims; the reference
  // indexes dim[2] at 1/4, dim[1] at 1/8, dim[0] at 1/16.
  auto heads = [&](int idx, bool residual) {
    nn::ModuleList list;
    for (int k = 0; k < 2; ++k) {
      if (residual) {
        list->push_back(
            nn::Sequential(ResidualBlock(128, 128, norm_fn, 1),
                           nn::Conv2d(nn::Conv2dOptions(128, hidden_dims[idx], 3).padding(1))));
      } else {
        list->push_back(nn::Conv2d(nn::Conv2dOptions(128, hidden_dims[idx], 3).padding(1)));
      }
    }
    return list;
  };
  if (d_dim > 0) conv08 = register_module("conv08", ConvBlock(d_dim, 128, norm_fn));
  outputs08 = register_module("outputs08", heads(2, true));
  if (d_dim > 0) conv16 = register_module("conv16", ConvBlock(d_dim, 128, norm_fn));
  outputs16 = register_module("outputs16", heads(1, true));
  if (d_dim > 0) conv32 = register_module("conv32", ConvBlock(d_dim, 128, norm_fn));
  outputs32 = register_module("outputs32", heads(0, false));
  init_encoder(*this);
}

torch::Tensor MultiBasicEncoderImpl::drop_path(const torch::Tensor& x) const {
  // timm DropPath: per-sample Bernoulli(keep) mask scaled by 1/keep, training only.
  if (!is_training() || drop_path_rate <= 0.0) return x;
  const double keep = 1.0 - drop_path_rate;
  auto mask = torch::empty({x.size(0), 1, 1, 1}, x.options()).bernoulli_(keep).div_(keep);
  return x * mask;
}

std::vector<std::vector<torch::Tensor>> MultiBasicEncoderImpl::forward(
    const torch::Tensor& image, const std::vector<torch::Tensor>& dfeats, int num_layers) {
  auto apply_heads = [](nn::ModuleList& list, const torch::Tensor& f) {
    std::vector<torch::Tensor> out;
    for (size_t k = 0; k < list->size(); ++k) {
      // A head is Sequential(ResidualBlock, Conv2d 3x3) or a Conv2d 3x3.
      if (auto* seq = list[k]->as<nn::Sequential>()) {
        auto y = seq->ptr<ResidualBlockImpl>(0)->forward(f);
        out.push_back(conv_forward(*seq->ptr<nn::Conv2dImpl>(1), y));
      } else {
        out.push_back(conv_forward(*list[k]->as<nn::Conv2d>(), f));
      }
    }
    return out;
  };
  auto x = norm_act(norm1, conv1(image), true);
  x = layer3->forward(layer2->forward(layer1->forward(x)));
  std::vector<std::vector<torch::Tensor>> outputs;
  // CCE: the DPT context map enters each level's heads but not the next layer's input.
  auto feat = conv08 ? x + drop_path(conv08(dfeats[0])) : x;
  outputs.push_back(apply_heads(outputs08, feat));
  if (num_layers == 1) return outputs;
  auto y = layer4->forward(x);
  feat = conv16 ? y + drop_path(conv16(dfeats[1])) : y;
  outputs.push_back(apply_heads(outputs16, feat));
  if (num_layers == 2) return outputs;
  auto z = layer5->forward(y);
  feat = conv32 ? z + drop_path(conv32(dfeats[2])) : z;
  outputs.push_back(apply_heads(outputs32, feat));
  return outputs;
}

DepthAnythingV2Impl::DepthAnythingV2Impl(const std::string& encoder, bool with_depth_head,
                                         bool with_depth_feat) {
  const auto spec = dino_spec(encoder);
  const auto dspec = dpt_spec(encoder);
  pretrained = register_module("pretrained", DinoVisionTransformer(spec));
  if (with_depth_head)
    depth_head = register_module("depth_head", DptDepthHead(spec.embed_dim, dspec));
  if (with_depth_feat) depth_feat = register_module("depth_feat", DptFeat(spec.embed_dim, dspec));
}

DefomEncoderImpl::DefomEncoderImpl(const std::string& encoder, double scale, bool with_depth_head,
                                   bool with_depth_feat)
    : idepth_scale(scale), feature_dim(dpt_spec(encoder).features) {
  depth_anything =
      register_module("depth_anything", DepthAnythingV2(encoder, with_depth_head, with_depth_feat));
}

DefomEncoderOutput DefomEncoderImpl::forward(const torch::Tensor& left, const torch::Tensor& right,
                                             const std::vector<int64_t>& sizes,
                                             std::map<std::string, torch::Tensor>* trace) {
  const int64_t ih = sizes[0], iw = sizes[1], oh = sizes[2], ow = sizes[3];
  auto x = resize_bilinear_ac(torch::cat({left, right}, 0), ih, iw);
  if (trace) (*trace)["dav2.input"] = x;
  auto& da = *depth_anything;
  const int64_t ph = ih / DinoVisionTransformerImpl::kPatch,
                pw = iw / DinoVisionTransformerImpl::kPatch;
  auto feats = da.pretrained->get_intermediate_layers(x);
  if (trace) {
    for (size_t i = 0; i < feats.size(); ++i) {
      (*trace)["dino.layer" + std::to_string(i) + ".tokens"] = feats[i].first;
      (*trace)["dino.layer" + std::to_string(i) + ".cls"] = feats[i].second;
    }
  }
  DefomEncoderOutput out;
  if (da.depth_feat) {
    auto f = da.depth_feat(feats, ph, pw, oh, ow);
    out.context = std::move(f.context);
    out.left_feat = f.left_feat;
    out.right_feat = f.right_feat;
    if (trace) {
      for (size_t i = 0; i < out.context.size(); ++i)
        (*trace)["dav2.feat" + std::to_string(i)] = out.context[i];
      (*trace)["dav2.left_feat"] = out.left_feat;
      (*trace)["dav2.right_feat"] = out.right_feat;
    }
  }
  if (da.depth_head) {
    out.idepth = da.depth_head(feats, ph, pw, oh, ow);
    // Depth initialisation: idepth / (detached per-image max + 1e-8) * idepth_scale * ow + 0.01.
    const int64_t b = out.idepth.size(0);
    auto max_idepth =
        std::get<0>(out.idepth.view({b, -1}).max(1)).detach().view({b, 1, 1, 1}) + 1e-8;
    out.init_disp = out.idepth / max_idepth * idepth_scale * static_cast<double>(ow) + 0.01;
    if (trace) {
      (*trace)["dav2.idepth"] = out.idepth;
      (*trace)["init.disp"] = out.init_disp;
    }
  }
  return out;
}

std::vector<int64_t> danv2_io_size(int64_t h, int64_t w, int64_t n_downsample) {
  const int64_t oh = h >> n_downsample, ow = w >> n_downsample;
  int64_t ih = static_cast<int64_t>(std::ceil(3.5 * static_cast<double>(oh) / 14.0)) * 14;
  int64_t iw = static_cast<int64_t>(std::ceil(3.5 * static_cast<double>(ow) / 14.0)) * 14;
  const int64_t limit = 2688 / 14 * 14;
  if (ih > limit || iw > limit) {
    // The larger side becomes the limit; the other is scaled by the same factor, rounded up to 14.
    if (ih >= iw) {
      const double s = static_cast<double>(limit) / static_cast<double>(ih);
      iw = static_cast<int64_t>(std::ceil(static_cast<double>(iw) * s / 14.0)) * 14;
      ih = limit;
    } else {
      const double s = static_cast<double>(limit) / static_cast<double>(iw);
      ih = static_cast<int64_t>(std::ceil(static_cast<double>(ih) * s / 14.0)) * 14;
      iw = limit;
    }
  }
  return {ih, iw, oh, ow};
}

}  // namespace defom::models
