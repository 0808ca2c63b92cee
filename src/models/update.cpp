#include "models/update.h"

#include <algorithm>
#include <optional>

#include "models/kernels/gru_gates.h"
#include "models/kernels/tanh.h"
#include "models/kernels/winograd_conv.h"
#include "models/ops.h"

namespace defom::models {

namespace nn = torch::nn;

// torch::cat keeps channels-last only when every input suggests it, and a one-channel tensor
// (the disparity) is ambiguous; bring the inputs to `fmt` so the result stays in the working
// layout instead of falling back to NCHW (which made the GRU convolutions reorder their input).
// Likewise the dtype: with model.precision bf16 an fp32 part (an interpolated hidden state) would
// promote the whole concatenation to fp32, on ATen's slow mixed-type path.
static torch::Tensor cat_channels(std::vector<torch::Tensor> parts, at::MemoryFormat fmt) {
  const auto dtype = parts.front().scalar_type();
  for (auto& p : parts) p = p.to(dtype).contiguous(fmt);
  return torch::cat(parts, 1);
}

static nn::Conv2d make_conv(int64_t in, int64_t out, int64_t k) {
  return nn::Conv2d(nn::Conv2dOptions(in, out, k).padding(k / 2));
}

DispHeadImpl::DispHeadImpl(int64_t input_dim, int64_t hidden_dim) {
  conv1 = register_module("conv1", make_conv(input_dim, hidden_dim, 3));
  conv2 = register_module("conv2", make_conv(hidden_dim, 1, 3));
}

// The update blocks' convolutions run every iteration at 1/4 resolution and down: most of a
// training step's time. Their 3x3 ones go through conv_forward (and the fused z/r gates through
// conv3x3), which take Winograd F(4x4, 3x3) under model.winograd.
torch::Tensor DispHeadImpl::forward(const torch::Tensor& x) {
  return conv_forward(*conv2, conv_forward(*conv1, x).relu_());
}

ConvGRUImpl::ConvGRUImpl(int64_t hidden_dim, int64_t input_dim) {
  convz = register_module("convz", make_conv(hidden_dim + input_dim, hidden_dim, 3));
  convr = register_module("convr", make_conv(hidden_dim + input_dim, hidden_dim, 3));
  convq = register_module("convq", make_conv(hidden_dim + input_dim, hidden_dim, 3));
}

std::pair<torch::Tensor, torch::Tensor> ConvGRUImpl::zr_weight_and_bias() {
  const std::array<const torch::Tensor*, 4> parts{&convz->weight, &convr->weight, &convz->bias,
                                                  &convr->bias};
  const bool autograd = torch::GradMode::is_enabled() &&
                        std::any_of(parts.begin(), parts.end(),
                                    [](const torch::Tensor* t) { return t->requires_grad(); });
  std::array<const void*, 4> ptrs{};
  std::array<int64_t, 4> versions{};
  for (size_t i = 0; i < parts.size(); ++i) {
    ptrs[i] = parts[i]->data_ptr();
    versions[i] = parts[i]->_version();
  }
  if (!zr_weight_.defined() || ptrs != zr_ptrs_ || versions != zr_versions_ ||
      autograd != zr_autograd_) {
    // With autograd the concatenation is a node of the graph: every iteration's gradient reaches
    // convz and convr through it (autograd sums them before its one backward).
    std::optional<torch::NoGradGuard> no_grad;
    if (!autograd) no_grad.emplace();
    zr_weight_ = torch::cat({convz->weight, convr->weight}, 0);
    zr_bias_ = torch::cat({convz->bias, convr->bias}, 0);
    zr_ptrs_ = ptrs;
    zr_versions_ = versions;
    zr_autograd_ = autograd;
  }
  return {zr_weight_, zr_bias_};
}

torch::Tensor ConvGRUImpl::forward(const torch::Tensor& h, const std::vector<torch::Tensor>& c,
                                   const std::vector<torch::Tensor>& inputs) {
  std::vector<torch::Tensor> parts{h};
  parts.insert(parts.end(), inputs.begin(), inputs.end());
  const auto fmt = h.suggest_memory_format();
  auto hx = cat_channels(parts, fmt);
  // z and r read the same input: one convolution with both weights (the state dict keeps convz
  // and convr). c[0] is the context term of both gates, c[1] that of q (added once per forward).
  const auto [w, b] = zr_weight_and_bias();
  auto zr = conv3x3(hx, w, b);
  const bool inplace = !zr.requires_grad();
  const int64_t hd = h.size(1);
  if (!inplace && gru_gates_path(zr, c[0], hx, h, c[1]) == KernelPath::kGeneric) {
    // Training in NCHW fp32: the gates as two autograd functions (kernels/gru_gates.cpp), the
    // ATen expression below otherwise.
    const auto [z, hxq] = gru_reset_gate(zr, c[0], hx, hd);
    return gru_update(conv_forward(*convq, hxq), c[1], h, z);
  }
  zr = inplace ? zr.add_(c[0]).sigmoid_() : torch::sigmoid(zr + c[0]);
  // split, not narrow (the same views): narrow's backward scatters into a fresh NCHW zero
  // tensor, which turned the gate convolution's output gradient NCHW in channels-last training
  // (oneDNN then reordered it); split's backward concatenates in the gradients' own layout.
  const auto zr_parts = zr.split(hd, 1);
  const auto& z = zr_parts[0];
  const auto& r = zr_parts[1];
  // q's input is [r*h, x]: overwrite the h part of hx (no second concatenation).
  if (inplace) {
    auto rh = hx.narrow(1, 0, hd);
    at::mul_out(rh, r, h);
  } else {
    // From the parts, not a slice of hx (whose backward would scatter like narrow's).
    parts[0] = r * h;
    hx = cat_channels(parts, fmt);
  }
  auto q = conv_forward(*convq, hx);
  if (inplace) {
    tanh_inplace(q.add_(c[1]));
  } else {
    q = torch::tanh(q + c[1]);
  }
  // (1 - z) * h + z * q as one pass, written in q's (working) layout: with z a channel slice
  // TensorIterator could otherwise pick NCHW and the next concatenation would reorder h.
  if (!inplace) return torch::lerp(h, q, z);
  auto out = torch::empty_like(q);
  return at::lerp_out(out, h, q, z);
}

BasicMotionEncoderImpl::BasicMotionEncoderImpl(int64_t cor_planes) {
  convc1 = register_module("convc1", make_conv(cor_planes, 64, 1));
  convc2 = register_module("convc2", make_conv(64, 64, 3));
  convd1 = register_module("convd1", make_conv(1, 64, 7));
  convd2 = register_module("convd2", make_conv(64, 64, 3));
  conv = register_module("conv", make_conv(128, 127, 3));
}

torch::Tensor BasicMotionEncoderImpl::forward(const torch::Tensor& disp,
                                              const torch::Tensor& corr) {
  const auto fmt = corr.suggest_memory_format();
  auto cor = conv_forward(*convc2, convc1(corr).relu_()).relu_();
  // A one-channel input leaves mkldnn free to answer in NCHW; follow the correlation's layout.
  auto dis = convd1(disp).relu_().contiguous(fmt);
  dis = conv_forward(*convd2, dis).relu_();
  // In-place ReLUs on fresh convolution outputs: autograd-safe (the convolution's backward
  // does not need its output) and one allocation fewer each.
  auto out = conv_forward(*conv, cat_channels({cor, dis}, fmt)).relu_();
  // disp is fp32 while `out` may be bf16 (model.precision): the next convolution would cast it.
  return cat_channels({out, disp}, fmt);
}

MultiUpdateBlockImpl::MultiUpdateBlockImpl(int64_t cor_planes, const std::vector<int>& hd,
                                           int layers, int n_downsample)
    : n_gru_layers(layers) {
  encoder = register_module("encoder", BasicMotionEncoder(cor_planes));
  gru08 = register_module("gru08", ConvGRU(hd[2], 128 + hd[1] * (layers > 1)));
  gru16 = register_module("gru16", ConvGRU(hd[1], hd[0] * (layers == 3) + hd[2]));
  gru32 = register_module("gru32", ConvGRU(hd[0], hd[1]));
  disp_head = register_module("disp_head", DispHead(hd[2], 256));
  const int64_t factor = int64_t{1} << n_downsample;
  mask = register_module(
      "mask", nn::Sequential(make_conv(hd[2], 256, 3), nn::ReLU(),
                             nn::Conv2d(nn::Conv2dOptions(256, factor * factor * 9, 1))));
}

static torch::Tensor interp(const torch::Tensor& x, const torch::Tensor& dest) {
  return resize_bilinear_ac(x, dest.size(2), dest.size(3));
}

UpdateOutput MultiUpdateBlockImpl::forward(std::vector<torch::Tensor>& net,
                                           const std::vector<std::vector<torch::Tensor>>& inp,
                                           const torch::Tensor& corr, const torch::Tensor& disp,
                                           bool want_mask) {
  if (n_gru_layers == 3) net[2] = gru32->forward(net[2], inp[2], {pool2x(net[1])});
  if (n_gru_layers >= 2) {
    if (n_gru_layers > 2) {
      net[1] = gru16->forward(net[1], inp[1], {pool2x(net[0]), interp(net[2], net[1])});
    } else {
      net[1] = gru16->forward(net[1], inp[1], {pool2x(net[0])});
    }
  }
  auto motion = encoder(disp, corr);
  if (n_gru_layers > 1) {
    net[0] = gru08->forward(net[0], inp[0], {motion, interp(net[1], net[0])});
  } else {
    net[0] = gru08->forward(net[0], inp[0], {motion});
  }
  // The mask is scaled by 0.25 to balance gradients (reference).
  if (!want_mask) return {torch::Tensor(), disp_head(net[0])};
  // mask = [3x3 conv, ReLU, 1x1 conv] (the reference's nn.Sequential and its state-dict keys).
  const auto hidden = conv_forward(*mask->ptr<nn::Conv2dImpl>(0), net[0]).relu_();
  return {0.25 * mask->ptr<nn::Conv2dImpl>(2)->forward(hidden), disp_head(net[0])};
}

}  // namespace defom::models
