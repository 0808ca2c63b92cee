#include "models/dinov2.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <vector>

#include "models/kernels/attention_softmax.h"
#include "models/kernels/dense_products.h"

namespace defom::models {

namespace F = torch::nn::functional;

DinoSpec dino_spec(const std::string& encoder) {
  if (encoder == "vits") return {384, 12, 6, false, {2, 5, 8, 11}};
  if (encoder == "vitb") return {768, 12, 12, false, {2, 5, 8, 11}};
  if (encoder == "vitl") return {1024, 24, 16, false, {4, 11, 17, 23}};
  if (encoder == "vitg") return {1536, 40, 24, true, {9, 19, 29, 39}};
  throw std::invalid_argument("unknown dinov2_encoder '" + encoder +
                              "' (expected vits, vitb, vitl or vitg)");
}

LayerScaleImpl::LayerScaleImpl(int64_t dim) {
  gamma = register_parameter("gamma", torch::ones({dim}));
}

AttentionImpl::AttentionImpl(int64_t dim, int64_t heads)
    : num_heads(heads), scale(std::pow(static_cast<double>(dim / heads), -0.5)) {
  qkv =
      register_module("qkv", torch::nn::Linear(torch::nn::LinearOptions(dim, dim * 3).bias(true)));
  proj = register_module("proj", torch::nn::Linear(dim, dim));
}

torch::Tensor AttentionImpl::forward(const torch::Tensor& x) {
  const int64_t B = x.size(0), N = x.size(1), C = x.size(2), H = num_heads, D = C / H;
  auto qkv_ = linear_forward(*qkv, x).reshape({B, N, 3, H, D}).permute({2, 0, 3, 1, 4});
  // Reference order: q is scaled before the product.
  auto q = qkv_[0] * scale;
  auto k = qkv_[1];
  auto v = qkv_[2];
  const auto kt = k.transpose(-2, -1);
  // With autograd on and the products not on oneDNN (bf16 under autocast), the plain products.
  if (!dense_products_on_onednn({q, k, v}) && torch::GradMode::is_enabled()) {
    const auto out = torch::matmul(torch::matmul(q, kt).softmax(-1), v);
    return linear_forward(*proj, out.transpose(1, 2).reshape({B, N, C}));
  }
  // No graph to record (the frozen encoder): the attention matrix is B*heads*N^2, 24 GB for both
  // views of a full-resolution Middlebury pair (22,320 tokens), so rows of queries are taken in
  // blocks that keep it under ~256 MB (softmax is per row: the same result), and each block's
  // output is written into its rows of the (B, N, heads, D) result that proj reads.
  const int64_t bytes_per_row = B * H * N * static_cast<int64_t>(q.element_size());
  const int64_t rows = std::max<int64_t>(1, (int64_t{256} << 20) / bytes_per_row);
  auto out = torch::empty({B, N, H, D}, v.options());
  const auto out_heads = out.permute({0, 2, 1, 3});  // (B, heads, N, D) view
  for (int64_t i0 = 0; i0 < N; i0 += rows) {
    const int64_t n = std::min(rows, N - i0);
    auto attn = torch::empty({B, H, n, N}, q.options());
    batched_matmul_out(attn, q.narrow(2, i0, n), kt);
    batched_matmul_out(out_heads.narrow(2, i0, n), softmax_lastdim_(attn), v);
  }
  return linear_forward(*proj, out.view({B, N, C}));
}

MlpImpl::MlpImpl(int64_t dim, int64_t hidden) {
  fc1 = register_module("fc1", torch::nn::Linear(dim, hidden));
  fc2 = register_module("fc2", torch::nn::Linear(hidden, dim));
}

torch::Tensor MlpImpl::forward(const torch::Tensor& x) {
  return linear_forward(*fc2, torch::gelu(linear_forward(*fc1, x)));
}

SwiGLUImpl::SwiGLUImpl(int64_t dim, int64_t hidden) {
  // DINOv2's SwiGLUFFNFused: hidden = (int(hidden * 2 / 3) + 7) // 8 * 8.
  const int64_t h = (static_cast<int64_t>(static_cast<double>(hidden) * 2.0 / 3.0) + 7) / 8 * 8;
  w12 = register_module("w12", torch::nn::Linear(dim, 2 * h));
  w3 = register_module("w3", torch::nn::Linear(h, dim));
}

torch::Tensor SwiGLUImpl::forward(const torch::Tensor& x) {
  auto x12 = linear_forward(*w12, x).chunk(2, -1);
  return linear_forward(*w3, torch::silu(x12[0]) * x12[1]);
}

BlockImpl::BlockImpl(int64_t dim, int64_t num_heads, bool swiglu) {
  auto ln = torch::nn::LayerNormOptions({dim}).eps(1e-6);
  norm1 = register_module("norm1", torch::nn::LayerNorm(ln));
  attn = register_module("attn", Attention(dim, num_heads));
  ls1 = register_module("ls1", LayerScale(dim));
  norm2 = register_module("norm2", torch::nn::LayerNorm(ln));
  if (swiglu) {
    mlp = torch::nn::AnyModule(SwiGLU(dim, 4 * dim));
  } else {
    mlp = torch::nn::AnyModule(Mlp(dim, 4 * dim));
  }
  register_module("mlp", mlp.ptr());
  ls2 = register_module("ls2", LayerScale(dim));
}

torch::Tensor BlockImpl::forward(torch::Tensor x) {
  x = x + ls1(attn(norm1(x)));
  return x + ls2(mlp.forward(norm2(x)));
}

PatchEmbedImpl::PatchEmbedImpl(int64_t dim) {
  proj =
      register_module("proj", torch::nn::Conv2d(torch::nn::Conv2dOptions(3, dim, 14).stride(14)));
}

torch::Tensor PatchEmbedImpl::forward(const torch::Tensor& x) {
  return proj(x).flatten(2).transpose(1, 2);
}

// timm's trunc_normal_ (LibTorch 1.13 has none): inverse-CDF sampling clamped to [a, b].
static void trunc_normal(torch::Tensor& t, double mean, double std, double a = -2.0,
                         double b = 2.0) {
  auto cdf = [](double x) { return (1.0 + std::erf(x / std::sqrt(2.0))) / 2.0; };
  const double l = cdf((a - mean) / std), u = cdf((b - mean) / std);
  t.uniform_(2 * l - 1, 2 * u - 1).erfinv_().mul_(std * std::sqrt(2.0)).add_(mean).clamp_(a, b);
}

DinoVisionTransformerImpl::DinoVisionTransformerImpl(const DinoSpec& s) : spec(s) {
  const int64_t dim = spec.embed_dim;
  // Registration order reproduces the reference state dict:
  // cls_token, pos_embed, mask_token, patch_embed, blocks, norm.
  cls_token = register_parameter("cls_token", torch::zeros({1, 1, dim}));
  pos_embed = register_parameter("pos_embed", torch::zeros({1, 37 * 37 + 1, dim}));
  mask_token = register_parameter("mask_token", torch::zeros({1, dim}));
  patch_embed = register_module("patch_embed", PatchEmbed(dim));
  blocks = register_module("blocks", torch::nn::ModuleList());
  for (int64_t i = 0; i < spec.depth; ++i)
    blocks->push_back(Block(dim, spec.num_heads, spec.swiglu));
  norm =
      register_module("norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({dim}).eps(1e-6)));
  // DINOv2 initialisation: truncated normal (std 0.02) for pos_embed and linear weights,
  // cls_token normal(1e-6), zero biases. Real runs overwrite these from the DAv2 checkpoint.
  torch::NoGradGuard ng;
  trunc_normal(pos_embed, 0.0, 0.02);
  torch::nn::init::normal_(cls_token, 0.0, 1e-6);
  for (auto& m : modules(/*include_self=*/false)) {
    if (auto* lin = m->as<torch::nn::Linear>()) {
      trunc_normal(lin->weight, 0.0, 0.02);
      if (lin->bias.defined()) lin->bias.zero_();
    }
  }
}

torch::Tensor DinoVisionTransformerImpl::interpolate_pos_encoding(int64_t h, int64_t w) const {
  const int64_t n = pos_embed.size(1) - 1;
  const int64_t h0 = h / kPatch, w0 = w / kPatch;
  if (h0 * w0 == n && h == w) return pos_embed;
  const int64_t dim = pos_embed.size(2);
  const int64_t side = static_cast<int64_t>(std::sqrt(static_cast<double>(n)));
  auto cls_pos = pos_embed.index({torch::indexing::Slice(), 0});
  auto patch_pos = pos_embed.index({torch::indexing::Slice(), torch::indexing::Slice(1)});
  // DINOv2 adds interpolate_offset 0.1 and passes the factors themselves to the kernel.
  const double sh = (static_cast<double>(h0) + 0.1) / std::sqrt(static_cast<double>(n));
  const double sw = (static_cast<double>(w0) + 0.1) / std::sqrt(static_cast<double>(n));
  auto grid = patch_pos.reshape({1, side, side, dim}).permute({0, 3, 1, 2});
  const int64_t oh = static_cast<int64_t>(std::floor(static_cast<double>(side) * sh));
  const int64_t ow = static_cast<int64_t>(std::floor(static_cast<double>(side) * sw));
  TORCH_CHECK(oh == h0 && ow == w0, "pos_embed interpolation size mismatch");
  auto resized = at::upsample_bicubic2d(grid, {oh, ow}, /*align_corners=*/false, sh, sw);
  resized = resized.permute({0, 2, 3, 1}).reshape({1, -1, dim});
  return torch::cat({cls_pos.unsqueeze(0), resized}, 1);
}

std::vector<std::pair<torch::Tensor, torch::Tensor>>
DinoVisionTransformerImpl::get_intermediate_layers(const torch::Tensor& image) {
  TORCH_CHECK(image.size(2) % kPatch == 0 && image.size(3) % kPatch == 0,
              "DINOv2 input must be a multiple of 14, got ", image.sizes());
  auto x = patch_embed(image);
  x = torch::cat({cls_token.expand({x.size(0), -1, -1}), x}, 1);
  x = x + interpolate_pos_encoding(image.size(2), image.size(3));
  std::vector<std::pair<torch::Tensor, torch::Tensor>> out;
  size_t next = 0;
  for (size_t i = 0; i < blocks->size() && next < spec.taps.size(); ++i) {
    x = blocks[i]->as<Block>()->forward(x);
    if (static_cast<int64_t>(i) == spec.taps[next]) {
      auto normed = norm(x);
      out.emplace_back(normed.index({torch::indexing::Slice(), torch::indexing::Slice(1)}),
                       normed.index({torch::indexing::Slice(), 0}));
      ++next;
    }
  }
  return out;
}

}  // namespace defom::models
