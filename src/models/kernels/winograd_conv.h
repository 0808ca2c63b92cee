// 3x3 convolutions (stride 1, padding 1) by Winograd's minimal filtering F(4x4, 3x3) (Lavin and
// Gray, "Fast Algorithms for Convolutional Neural Networks", CVPR 2016): each 4x4 output tile is
// A^T [(G g G^T) . (B^T d B)] A, 36 products per input/output channel pair instead of 144, the
// 36 "frequencies" of all tiles multiplied as one batched matrix product. Forward and backward
// (the forward's adjoint: both gradients from one transform of the output gradient, batched
// products in the transformed domain) as one autograd function.
//
// Opt-in (`model.winograd`, WinogradScope): its rounding differs from the direct
// convolution's (~3e-6 relative in fp32 against ~1e-6), which the golden parity tests measure.
#pragma once

#include <torch/torch.h>

namespace defom::models {

// Whether conv3x3_winograd takes this input and weight: float32 CPU tensors, x NCHW-contiguous
// (N, C, H, W), w (Co, C, 3, 3).
bool winograd_supports(const torch::Tensor& x, const torch::Tensor& w);

// Whether it is faster than oneDNN's direct convolution here: at least winograd_min_channels()
// input and output channels and winograd_min_tiles() 4x4 output tiles in the batch. The fewer
// products pay on wide layers with many tiles and lose to the transforms' memory traffic on
// narrow or small ones; where they break even depends on the CPU (`defom_bench --conv3x3` times
// the model's shapes both ways: docs/performance.md).
bool winograd_is_faster(const torch::Tensor& x, const torch::Tensor& w);
// The same from the shapes: a batch of `batch` inputs of `channels` x `height` x `width` and
// `out_channels` outputs.
bool winograd_is_faster(int64_t batch, int64_t channels, int64_t out_channels, int64_t height,
                        int64_t width);
// With the products on oneDNN's sgemm, on AVX2 and AVX-512 CPUs: 32 channels and 64 tiles.
// Timed with AVX-512 (forward + backward at 128x256, batch 2: 32 -> 32 1.4x, 48 -> 48 1.6x;
// 256 -> 256 at 64 tiles 1.4x) and with oneDNN held to AVX2 on the same CPU
// (ONEDNN_MAX_CPU_ISA=AVX2, even with the baseline transforms: every shape of the training
// step 2.0-2.8x, 48 -> 48 2.3x), where the direct convolution loses more than the products do.
// Otherwise (ATen's bmm, or no AVX2) 96 channels and 128 tiles, as timed on AVX2 with bmm.
int64_t winograd_min_channels();
int64_t winograd_min_tiles();

// Where the 36 batched products of each chunk run: oneDNN's sgemm (JIT-compiled for the CPU at
// hand, the default where LibTorch's libdnnl is found at build time) or ATen's bmm (LibTorch's
// BLAS). A WinogradProductsScope forces one on this thread (tests run both).
enum class WinogradProducts { kDefault, kOneDnn, kAten };
WinogradProducts winograd_products();  // what conv3x3_winograd uses here now
class WinogradProductsScope {
 public:
  explicit WinogradProductsScope(WinogradProducts p);
  ~WinogradProductsScope();
  WinogradProductsScope(const WinogradProductsScope&) = delete;
  WinogradProductsScope& operator=(const WinogradProductsScope&) = delete;

 private:
  WinogradProducts previous_;
};

// conv2d(x, w, b, stride 1, padding 1) by F(4x4, 3x3), differentiable in x, w and b (b may be
// undefined). Requires winograd_supports(x, w).
torch::Tensor conv3x3_winograd(const torch::Tensor& x, const torch::Tensor& w,
                               const torch::Tensor& b);

// conv3x3_winograd keeps the transformed filters of each weight used more than once while the
// weight is unchanged (the same tensor, version and data: winograd_conv.cpp); this empties that
// cache (DEFOMStereo's forward calls it first). winograd_filter_transforms() counts the filter
// transforms computed in this process (the rest came from the cache).
void clear_winograd_filter_cache();
int64_t winograd_filter_transforms();

// Whether conv3x3 below takes the Winograd path (where it applies) on this thread: off unless a
// WinogradScope says otherwise, and off under kernel_choice() aten (models/cpu_features.h).
// DEFOMStereo's forward opens one with model.winograd in an NCHW model (a channels-last model keeps
// oneDNN's channels-last convolutions); the choice is made in the forward, and the backward follows
// it.
bool winograd_enabled();
// Whether conv3x3 on this thread runs an fp32 input of these shapes by Winograd (enabled, and
// faster or forced everywhere): for a layout chosen before the input exists.
bool conv3x3_takes_winograd(int64_t batch, int64_t channels, int64_t out_channels, int64_t height,
                            int64_t width);
class WinogradScope {
 public:
  explicit WinogradScope(bool on);
  ~WinogradScope();
  WinogradScope(const WinogradScope&) = delete;
  WinogradScope& operator=(const WinogradScope&) = delete;

 private:
  bool previous_;
};

// For tests: while one exists on this thread, conv3x3 takes Winograd wherever it is enabled and
// supported, faster or not (the golden files' images are too small to be faster).
class WinogradEverywhereScope {
 public:
  WinogradEverywhereScope();
  ~WinogradEverywhereScope();
  WinogradEverywhereScope(const WinogradEverywhereScope&) = delete;
  WinogradEverywhereScope& operator=(const WinogradEverywhereScope&) = delete;

 private:
  bool previous_;
};

// A 3x3 convolution (stride 1, padding 1) with at most kTapsProductMaxOutputs output channels
// (the update blocks' disparity heads: 256 -> 1) as one matrix product over the channels for all
// nine taps (where the Winograd products run: winograd_products()), then the taps' shifted sum:
// about a memory pass over x, where oneDNN's direct kernel runs such a narrow output at ~15
// GFLOP/s (forward + backward of the training step's 18 heads: 0.22 s -> 0.05 s, AVX-512 host).
// Differentiable.
constexpr int64_t kTapsProductMaxOutputs = 4;
bool taps_product_applies(const torch::Tensor& x, const torch::Tensor& w);
torch::Tensor conv3x3_taps_product(const torch::Tensor& x, const torch::Tensor& w,
                                   const torch::Tensor& b);

// Whether fp32 Winograd (from a bf16 x: cast, transposed to NCHW, and its output cast back)
// beats oneDNN's bf16 direct convolution for x and w: on CPUs with AVX512_BF16 at least
// kBf16WinogradMinChannels input and output channels and kBf16WinogradMinTiles 4x4 output tiles;
// elsewhere (bf16 emulated) where fp32 Winograd beats fp32's direct convolution. Timed forward +
// backward on the AVX-512 host, bf16 channels-last against fp32 Winograd with the casts: the
// update block's 384 -> 256, 384 -> 128, 128 -> 256 and 128 -> 127 at 64x128 and 384 -> 256 at
// 32x64 (batch 2) 1.2-1.35x faster, 128 -> 128 at 64x128 (batch 4) 1.13x; 64 and 96 channels
// (the encoders) and 64 tiles (256 -> 256 at 16x32) slower.
constexpr int64_t kBf16WinogradMinChannels = 112;
constexpr int64_t kBf16WinogradMinTiles = 256;
bool winograd_beats_bf16(const torch::Tensor& x, const torch::Tensor& w);

// A 3x3, stride 1, padding 1 convolution. Under model.winograd (winograd_enabled(): the model's
// fast convolution path) a narrow output by the taps product above, else Winograd where supported
// and faster (a channels-last input is made NCHW for it); otherwise torch::conv2d. In a bf16
// model (CPU autocast to bf16 on) in training (autograd on) the same two where
// winograd_beats_bf16 (the taps product always), in fp32 with a bf16 output; the rest, and every
// convolution of a forward without autograd, bf16 as autocast runs them.
torch::Tensor conv3x3(const torch::Tensor& x, const torch::Tensor& w, const torch::Tensor& b);

// m(x), through conv3x3 when Winograd is enabled and m is a 3x3 convolution with stride 1,
// padding 1 (zeros), dilation 1 and one group; otherwise m's own forward. The encoders' and the
// update blocks' convolutions go through it.
torch::Tensor conv_forward(torch::nn::Conv2dImpl& m, const torch::Tensor& x);

}  // namespace defom::models
