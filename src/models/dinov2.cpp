#include "models/dinov2.h"

#include <ATen/Parallel.h>
#include <immintrin.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <vector>

namespace defom::models {

namespace F = torch::nn::functional;

namespace {

// The attention softmax over 2 x 6 x 2041^2 scores is ~0.4 s of a 544x960 forward with ATen's
// kernel (about 5 cycles per score); this one takes a fraction. Compiled for AVX-512 only in
// these functions and chosen at run time, so the binary still runs on any x86-64.
// GCC 12's AVX-512 reduction intrinsics start from _mm512_undefined_ps(), which its own
// uninitialised-use analysis flags once inlined here (a known false positive in the headers).
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#define DEFOM_AVX512 __attribute__((target("avx512f,avx512bw,avx512vl")))

// e^x for x <= 0: x = n ln2 + r with |r| <= ln2/2 (Cody-Waite), e^r by its degree-6 Taylor
// polynomial (error < 2e-7 relative), times 2^n. Below -87 the result underflows to ~0.
DEFOM_AVX512 inline __m512 exp_nonpositive(__m512 x) {
  x = _mm512_max_ps(x, _mm512_set1_ps(-87.0f));
  const __m512 n = _mm512_roundscale_ps(_mm512_mul_ps(x, _mm512_set1_ps(1.44269504088896341f)),
                                        _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m512 r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693145751953125f), x);
  r = _mm512_fnmadd_ps(n, _mm512_set1_ps(1.428606765330187045e-06f), r);
  __m512 p = _mm512_set1_ps(1.f / 720);
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.f / 120));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.f / 24));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.f / 6));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(0.5f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.f));
  return _mm512_scalef_ps(p, n);
}

DEFOM_AVX512 inline __m512 load16(const float* p, __mmask16 m) {
  return _mm512_maskz_loadu_ps(m, p);
}
DEFOM_AVX512 inline __m512 load16(const at::BFloat16* p, __mmask16 m) {
  const __m256i h = _mm256_maskz_loadu_epi16(m, p);
  return _mm512_castsi512_ps(_mm512_slli_epi32(_mm512_cvtepu16_epi32(h), 16));
}
DEFOM_AVX512 inline void store16(float* p, __m512 v, __mmask16 m) {
  _mm512_mask_storeu_ps(p, m, v);
}
// Round to nearest even, as c10::BFloat16's conversion (inputs here are finite).
DEFOM_AVX512 inline void store16(at::BFloat16* p, __m512 v, __mmask16 m) {
  __m512i u = _mm512_castps_si512(v);
  const __m512i lsb = _mm512_and_si512(_mm512_srli_epi32(u, 16), _mm512_set1_epi32(1));
  u = _mm512_add_epi32(u, _mm512_add_epi32(lsb, _mm512_set1_epi32(0x7FFF)));
  _mm256_mask_storeu_epi16(p, m, _mm512_cvtepi32_epi16(_mm512_srli_epi32(u, 16)));
}

// A row with an infinite or NaN score, as ATen computes it (NaN or +inf anywhere: all NaN).
template <typename T>
void softmax_row_scalar(T* row, int64_t n) {
  float mx = -INFINITY;
  bool nan = false;
  for (int64_t i = 0; i < n; ++i) {
    const float v = static_cast<float>(row[i]);
    nan = nan || std::isnan(v);
    mx = std::max(mx, v);
  }
  double sum = 0;
  std::vector<float> e(static_cast<size_t>(n));
  for (int64_t i = 0; i < n; ++i) {
    e[i] = nan ? NAN : std::exp(static_cast<float>(row[i]) - mx);
    sum += e[i];
  }
  for (int64_t i = 0; i < n; ++i) row[i] = static_cast<T>(e[i] / static_cast<float>(sum));
}

// One row in three passes: max (and a non-finite check), e = exp(x - max) into `e` with its
// sum, then e / sum rounded once to T.
template <typename T>
DEFOM_AVX512 void softmax_row_avx512(T* row, int64_t n, float* e) {
  auto mask = [n](int64_t i) {
    return i + 16 <= n ? static_cast<__mmask16>(0xFFFF)
                       : static_cast<__mmask16>((1u << (n - i)) - 1);
  };
  __m512 mx = _mm512_set1_ps(-INFINITY);
  __m512 nonfinite = _mm512_setzero_ps();  // v - v: 0, or NaN for an infinite or NaN score
  for (int64_t i = 0; i < n; i += 16) {
    const __mmask16 m = mask(i);
    const __m512 v = load16(row + i, m);
    mx = _mm512_mask_max_ps(mx, m, mx, v);
    nonfinite = _mm512_add_ps(nonfinite, _mm512_sub_ps(v, v));
  }
  if (_mm512_reduce_add_ps(nonfinite) != 0.f) {
    softmax_row_scalar(row, n);
    return;
  }
  const __m512 vmax = _mm512_set1_ps(_mm512_reduce_max_ps(mx));
  __m512 sum = _mm512_setzero_ps();
  for (int64_t i = 0; i < n; i += 16) {
    const __mmask16 m = mask(i);
    const __m512 v = exp_nonpositive(_mm512_sub_ps(load16(row + i, m), vmax));
    sum = _mm512_mask_add_ps(sum, m, sum, v);
    _mm512_mask_storeu_ps(e + i, m, v);
  }
  const __m512 inv = _mm512_set1_ps(1.f / _mm512_reduce_add_ps(sum));
  for (int64_t i = 0; i < n; i += 16) {
    const __mmask16 m = mask(i);
    store16(row + i, _mm512_mul_ps(_mm512_maskz_loadu_ps(m, e + i), inv), m);
  }
}

template <typename T>
void softmax_rows_avx512(T* x, int64_t rows, int64_t n) {
  at::parallel_for(0, rows, 16, [&](int64_t begin, int64_t end) {
    std::vector<float> e(static_cast<size_t>(n));
    for (int64_t r = begin; r < end; ++r) softmax_row_avx512(x + r * n, n, e.data());
  });
}

#pragma GCC diagnostic pop

bool cpu_has_avx512() {
  static const bool has = __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
                          __builtin_cpu_supports("avx512vl");
  return has;
}

}  // namespace

torch::Tensor& softmax_lastdim_(torch::Tensor& x) {
  const bool fast = cpu_has_avx512() && x.is_contiguous() && x.dim() > 0 &&
                    (x.scalar_type() == torch::kFloat32 || x.scalar_type() == torch::kBFloat16) &&
                    !(torch::GradMode::is_enabled() && x.requires_grad());
  if (!fast) {
    x = x.softmax(-1);
    return x;
  }
  const int64_t n = x.size(-1), rows = n == 0 ? 0 : x.numel() / n;
  if (x.scalar_type() == torch::kFloat32) {
    softmax_rows_avx512(x.data_ptr<float>(), rows, n);
  } else {
    softmax_rows_avx512(x.data_ptr<at::BFloat16>(), rows, n);
  }
  return x;
}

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
  const int64_t B = x.size(0), N = x.size(1), C = x.size(2);
  auto qkv_ = qkv(x).reshape({B, N, 3, num_heads, C / num_heads}).permute({2, 0, 3, 1, 4});
  // Reference order: q is scaled before the product.
  auto q = qkv_[0] * scale;
  auto k = qkv_[1];
  auto v = qkv_[2];
  const auto kt = k.transpose(-2, -1);
  // The attention matrix is B*heads*N^2: 24 GB for both views of a full-resolution Middlebury
  // pair (22,320 tokens). Without autograd, rows of queries are taken in blocks that keep it
  // under ~256 MB; softmax is per row, so the result is the same.
  const int64_t bytes_per_row = B * num_heads * N * static_cast<int64_t>(q.element_size());
  const int64_t rows = std::max<int64_t>(1, (int64_t{256} << 20) / bytes_per_row);
  torch::Tensor out;
  if (torch::GradMode::is_enabled()) {
    out = torch::matmul(torch::matmul(q, kt).softmax(-1), v);
  } else if (rows >= N) {  // one block: no output buffer to copy into
    auto attn = torch::matmul(q, kt);
    out = torch::matmul(softmax_lastdim_(attn), v);
  } else {
    out = torch::empty({B, num_heads, N, C / num_heads}, v.options());
    for (int64_t i0 = 0; i0 < N; i0 += rows) {
      const int64_t n = std::min(rows, N - i0);
      auto attn = torch::matmul(q.narrow(2, i0, n), kt);
      out.narrow(2, i0, n).copy_(torch::matmul(softmax_lastdim_(attn), v));
    }
  }
  return proj(out.transpose(1, 2).reshape({B, N, C}));
}

MlpImpl::MlpImpl(int64_t dim, int64_t hidden) {
  fc1 = register_module("fc1", torch::nn::Linear(dim, hidden));
  fc2 = register_module("fc2", torch::nn::Linear(hidden, dim));
}

torch::Tensor MlpImpl::forward(const torch::Tensor& x) { return fc2(torch::gelu(fc1(x))); }

SwiGLUImpl::SwiGLUImpl(int64_t dim, int64_t hidden) {
  // DINOv2's SwiGLUFFNFused: hidden = (int(hidden * 2 / 3) + 7) // 8 * 8.
  const int64_t h = (static_cast<int64_t>(static_cast<double>(hidden) * 2.0 / 3.0) + 7) / 8 * 8;
  w12 = register_module("w12", torch::nn::Linear(dim, 2 * h));
  w3 = register_module("w3", torch::nn::Linear(h, dim));
}

torch::Tensor SwiGLUImpl::forward(const torch::Tensor& x) {
  auto x12 = w12(x).chunk(2, -1);
  return w3(torch::silu(x12[0]) * x12[1]);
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
