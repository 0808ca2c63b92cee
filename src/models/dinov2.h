// DINOv2 ViT as Depth Anything V2 builds it (patch 14, LayerScale, no registers, qkv bias,
// LayerNorm eps 1e-6; vitg uses the fused SwiGLU FFN). State-dict names follow the reference
// (`pretrained.patch_embed.proj`, `pretrained.blocks.N.attn.qkv`, `pretrained.blocks.N.ls1.gamma`
// ...).
#pragma once

#include <torch/torch.h>

#include <string>
#include <utility>
#include <vector>

namespace defom::models {

struct DinoSpec {
  int64_t embed_dim;
  int64_t depth;
  int64_t num_heads;
  bool swiglu;
  std::vector<int64_t> taps;  // blocks whose outputs get_intermediate_layers returns
};

// vits | vitb | vitl | vitg; throws std::invalid_argument for anything else.
DinoSpec dino_spec(const std::string& encoder);

struct LayerScaleImpl : torch::nn::Module {
  explicit LayerScaleImpl(int64_t dim);
  torch::Tensor forward(const torch::Tensor& x) { return x * gamma; }
  torch::Tensor gamma;
};
TORCH_MODULE(LayerScale);

struct AttentionImpl : torch::nn::Module {
  AttentionImpl(int64_t dim, int64_t num_heads);
  torch::Tensor forward(const torch::Tensor& x);
  int64_t num_heads;
  double scale;
  torch::nn::Linear qkv{nullptr}, proj{nullptr};
};
TORCH_MODULE(Attention);

struct MlpImpl : torch::nn::Module {
  MlpImpl(int64_t dim, int64_t hidden);
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::Linear fc1{nullptr}, fc2{nullptr};
};
TORCH_MODULE(Mlp);

// SwiGLUFFNFused (vitg): w12 -> (silu(x1) * x2) -> w3, hidden rounded as DINOv2 does.
struct SwiGLUImpl : torch::nn::Module {
  SwiGLUImpl(int64_t dim, int64_t hidden);
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::Linear w12{nullptr}, w3{nullptr};
};
TORCH_MODULE(SwiGLU);

struct BlockImpl : torch::nn::Module {
  BlockImpl(int64_t dim, int64_t num_heads, bool swiglu);
  torch::Tensor forward(torch::Tensor x);
  torch::nn::LayerNorm norm1{nullptr}, norm2{nullptr};
  Attention attn{nullptr};
  LayerScale ls1{nullptr}, ls2{nullptr};
  torch::nn::AnyModule mlp;
};
TORCH_MODULE(Block);

struct PatchEmbedImpl : torch::nn::Module {
  explicit PatchEmbedImpl(int64_t dim);
  torch::Tensor forward(const torch::Tensor& x);  // (B,3,H,W) -> (B, H/14*W/14, dim)
  torch::nn::Conv2d proj{nullptr};
};
TORCH_MODULE(PatchEmbed);

struct DinoVisionTransformerImpl : torch::nn::Module {
  explicit DinoVisionTransformerImpl(const DinoSpec& spec);

  // Position embeddings of the 37x37 grid resized bicubically to (h/14, w/14) with the
  // reference's scale factors (h/14 + 0.1)/37, (w/14 + 0.1)/37 (REFERENCE.md step 3).
  torch::Tensor interpolate_pos_encoding(int64_t h, int64_t w) const;

  // Normalised (tokens without the class token, class token) of each tapped block.
  std::vector<std::pair<torch::Tensor, torch::Tensor>> get_intermediate_layers(
      const torch::Tensor& x);

  DinoSpec spec;
  static constexpr int64_t kPatch = 14;
  torch::Tensor cls_token, pos_embed, mask_token;
  PatchEmbed patch_embed{nullptr};
  torch::nn::ModuleList blocks{nullptr};
  torch::nn::LayerNorm norm{nullptr};
};
TORCH_MODULE(DinoVisionTransformer);

}  // namespace defom::models
