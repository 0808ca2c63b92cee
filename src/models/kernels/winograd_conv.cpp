#include "models/kernels/winograd_conv.h"

#include <ATen/Parallel.h>
#include <ATen/autocast_mode.h>
#include <ATen/record_function.h>
#include <c10/core/impl/LocalDispatchKeySet.h>

#include <algorithm>
#include <atomic>
#include <iterator>
#include <mutex>
#include <unordered_map>
#include <utility>
#include <vector>
#if defined(__SSE2__)
#include <immintrin.h>
#endif

#include "models/cpu_features.h"
#include "models/kernels/onednn_gemm.h"
#include "models/kernels/winograd_transforms.h"

namespace defom::models {

namespace {

thread_local WinogradProducts t_products = WinogradProducts::kDefault;

bool products_on_onednn() { return have_onednn_sgemm() && t_products != WinogradProducts::kAten; }

using winograd::Geometry;
using winograd::kFreq;
using winograd::kIn;
using winograd::kTile;

// The frequency (1, 1) of A gy A^T: the sum of a 4x4 tile of gy.
constexpr int64_t kTileSumFreq = 1 * kIn + 1;

// A chunk is a range of tile rows [r0, r1): its tiles are the columns of the batched product.
struct Chunk {
  int64_t r0, r1;
  int64_t tiles(const Geometry& g) const { return (r1 - r0) * g.tw; }
};

// About this many tiles per chunk: the product's columns (~512 keeps sgemm at its rate) and the
// workspace's size (36 x channels x tiles floats), whatever the image size.
constexpr int64_t kChunkTiles = 512;

// Runs fn(channel, tile row, thread scratch) over channels x the chunk's tile rows in parallel.
template <typename Fn>
void for_rows(int64_t channels, const Chunk& ch, int64_t scratch, const Fn& fn) {
  const int64_t rows = ch.r1 - ch.r0;
  at::parallel_for(0, channels * rows, 1, [&](int64_t begin, int64_t end) {
    std::vector<float> buf(scratch);
    for (int64_t i = begin; i < end; ++i) fn(i / rows, ch.r0 + i % rows, buf.data());
#if defined(__SSE2__)
    _mm_sfence();  // the streamed stores are weakly ordered: complete before the products read
#endif
  });
}

// Whether a chunk's frequency planes are streamed out (winograd_transforms.h): where they are
// larger than a core's L2 (timed on the AVX-512 host with the training step's shapes: from 1 MB
// on, streaming is 1.1-1.4x faster; a 4 MB threshold left 48 -> 48 at 128x256 1.35x slower; 128
// tiles per chunk without streaming, small enough to stay in L3, was slower than both).
constexpr int64_t kStreamBytes = int64_t{1} << 20;
bool stream_planes(int64_t channels, const Chunk& ch, const Geometry& g) {
  return kFreq * channels * ch.tiles(g) * static_cast<int64_t>(sizeof(float)) > kStreamBytes;
}

// V (36, C, tiles) of chunk `ch` of x: the product's right factors.
void transform_input(const torch::Tensor& x, const Geometry& g, const Chunk& ch,
                     const torch::Tensor& V) {
  const auto& tf = winograd::transforms(winograd::transforms_path());
  const int64_t C = x.size(1), tw = g.tw, fs = V.stride(0), cs = V.stride(1);
  const float* X = x.data_ptr<float>();
  float* v = V.data_ptr<float>();
  const bool stream = stream_planes(C, ch, g);
  for_rows(C, ch, winograd::input_row_scratch(g), [&](int64_t c, int64_t r, float* buf) {
    const float* plane = X + ((r / g.th) * C + c) * g.H * g.W;
    tf.input_row(plane, g, r % g.th, v + c * cs + (r - ch.r0) * tw, fs, stream, buf);
  });
}

// dM (36, Co, tiles) of chunk `ch` of gy.
void adjoint_output(const torch::Tensor& gy, const Geometry& g, const Chunk& ch,
                    const torch::Tensor& dM) {
  const auto& tf = winograd::transforms(winograd::transforms_path());
  const int64_t Co = gy.size(1), tw = g.tw, fs = dM.stride(0), cs = dM.stride(1);
  const float* G = gy.data_ptr<float>();
  float* m = dM.data_ptr<float>();
  const bool stream = stream_planes(Co, ch, g);
  for_rows(Co, ch, winograd::output_adjoint_row_scratch(g), [&](int64_t co, int64_t r, float* buf) {
    const float* plane = G + ((r / g.th) * Co + co) * g.H * g.W;
    tf.output_adjoint_row(plane, g, r % g.th, m + co * cs + (r - ch.r0) * tw, fs, stream, buf);
  });
}

// Chunk `ch` of the input gradient gx from dV (36, C, tiles), the gradient of V. Parallel over
// the channels only: neighbouring tile rows overlap in two image rows, so each plane's rows run
// in order on one thread (and the chunks, in order, continue them).
void adjoint_input(const torch::Tensor& dV, const Geometry& g, const Chunk& ch,
                   const torch::Tensor& gx) {
  const auto& tf = winograd::transforms(winograd::transforms_path());
  const int64_t C = gx.size(1), tw = g.tw, fs = dV.stride(0), cs = dV.stride(1);
  const float* v = dV.data_ptr<float>();
  float* X = gx.data_ptr<float>();
  const int64_t scratch = winograd::input_adjoint_row_scratch(g);
  at::parallel_for(0, C, 1, [&](int64_t begin, int64_t end) {
    std::vector<float> buf(scratch);
    for (int64_t c = begin; c < end; ++c) {
      for (int64_t r = ch.r0; r < ch.r1; ++r) {
        float* plane = X + ((r / g.th) * C + c) * g.H * g.W;
        tf.input_adjoint_row(v + c * cs + (r - ch.r0) * tw, fs, g, r % g.th, plane, buf.data());
      }
    }
  });
}

// Chunk `ch` of y from M (36, Co, tiles), plus the bias (Co).
void transform_output(const torch::Tensor& M, const Geometry& g, const Chunk& ch, const float* bias,
                      const torch::Tensor& y) {
  const auto& tf = winograd::transforms(winograd::transforms_path());
  const int64_t Co = y.size(1), tw = g.tw, fs = M.stride(0), cs = M.stride(1);
  const float* m = M.data_ptr<float>();
  float* Y = y.data_ptr<float>();
  for_rows(Co, ch, winograd::output_row_scratch(g), [&](int64_t co, int64_t r, float* buf) {
    float* plane = Y + ((r / g.th) * Co + co) * g.H * g.W;
    tf.output_row(m + co * cs + (r - ch.r0) * tw, fs, g, r % g.th, bias[co], plane, buf);
  });
}

// G (6x3) for F(4x4, 3x3), and the 36x9 matrix G (x) G acting on a row-major 3x3 filter.
torch::Tensor filter_transform_matrix() {
  static const torch::Tensor kg = [] {
    const auto G =
        torch::tensor({1.0 / 4, 0.0, 0.0, -1.0 / 6, -1.0 / 6, -1.0 / 6, -1.0 / 6, 1.0 / 6, -1.0 / 6,
                       1.0 / 24, 1.0 / 12, 1.0 / 6, 1.0 / 24, -1.0 / 12, 1.0 / 6, 0.0, 0.0, 1.0},
                      torch::kFloat64)
            .view({6, 3});
    return torch::kron(G, G).to(torch::kFloat32);
  }();
  return kg;
}

// U[f] = (G w G^T)[f] as (36, Co, C): the left factors of the batched product; w in any layout.
torch::Tensor filter_transform(const torch::Tensor& w) {
  const int64_t Co = w.size(0), C = w.size(1);
  return torch::mm(filter_transform_matrix(), w.reshape({Co * C, 9}).t()).view({kFreq, Co, C});
}

// U of w, or U^T, each frequency's matrix transposed, which the input gradient's products take
// (`for_input_grad`), kept from a weight's second use while it is unchanged. The update block's
// convolutions run with the same weights in every iteration of a forward and of its backward, and
// transforming them is not free (256 x 384: ~0.7 ms on the AVX-512 host, U^T a copy more; about
// 0.17 s of a training step with 18 iterations, all but one of them repeated). An entry
// is valid for the same tensor (its TensorImpl, held by a weak reference, which keeps the address
// from being reused until the entry goes), the same version (any in-place change through the tensor
// or its detach()) and the same data pointer (set_data); DEFOMStereo's forward also empties the
// cache (clear_winograd_filter_cache), so a write that bypasses all three (.data(), raw pointers)
// lasts at most until the next forward. Inference tensors have no version counter: never cached.
class FilterCache {
 public:
  torch::Tensor get(const torch::Tensor& w, bool for_input_grad) {
    if (w.is_inference()) return transform(w, for_input_grad);
    const auto key = std::make_pair(w.unsafeGetTensorImpl(), for_input_grad);
    const uint32_t version = w._version();
    bool seen = false;
    {
      std::lock_guard<std::mutex> lock(mu_);
      auto it = entries_.find(key);
      seen =
          it != entries_.end() && it->second.version == version && it->second.data == w.data_ptr();
      if (seen && it->second.U.defined()) return it->second.U;
    }
    auto U = transform(w, for_input_grad);
    std::lock_guard<std::mutex> lock(mu_);
    // Drop the entries of weights that no longer exist (their addresses can then be reused).
    for (auto it = entries_.begin(); it != entries_.end();)
      it = it->second.tensor.expired() ? entries_.erase(it) : std::next(it);
    // Kept from the second use on: most of the model's weights are used once per forward (the
    // encoders', the DPT heads'), and their transforms would only take memory.
    entries_.insert_or_assign(
        key, Entry{Weak(w.getIntrusivePtr()), version, w.data_ptr(), seen ? U : torch::Tensor()});
    return U;
  }
  void clear() {
    std::lock_guard<std::mutex> lock(mu_);
    entries_.clear();
  }

 private:
  static torch::Tensor transform(const torch::Tensor& w, bool for_input_grad) {
    ++computed;
    return for_input_grad ? filter_transform(w).transpose(1, 2).contiguous() : filter_transform(w);
  }
  using Weak = c10::weak_intrusive_ptr<c10::TensorImpl, c10::UndefinedTensorImpl>;
  struct Entry {
    Weak tensor;
    uint32_t version;
    const void* data;
    torch::Tensor U;  // undefined until the second use
  };
  struct KeyHash {
    size_t operator()(const std::pair<const c10::TensorImpl*, bool>& k) const {
      return std::hash<const void*>()(k.first) ^ static_cast<size_t>(k.second);
    }
  };
  std::mutex mu_;
  std::unordered_map<std::pair<const c10::TensorImpl*, bool>, Entry, KeyHash> entries_;

 public:
  static inline std::atomic<int64_t> computed{0};
};

FilterCache& filter_cache() {
  static FilterCache cache;
  return cache;
}

// The weight gradient (Co, C, 3, 3) from dU (36, Co, C): dw = (G (x) G)^T dU per filter. On
// oneDNN where the products are (OpenBLAS took 4-5x longer for this skinny transposed product:
// 3.1 against 0.6 ms at 256 x 384, the GRUs' shape, once per convolution per iteration).
torch::Tensor filter_grad_to_weights(const torch::Tensor& dU) {
  const int64_t Co = dU.size(1), C = dU.size(2);
  const auto& G = filter_transform_matrix();
  if (products_on_onednn()) {
    auto gw = torch::empty({Co, C, 3, 3}, dU.options());
    const int64_t n = Co * C;
    onednn_sgemm('T', 'N', n, 9, kFreq, 1.f, dU.data_ptr<float>(), n, G.data_ptr<float>(), 9, 0.f,
                 gw.data_ptr<float>(), 9);
    return gw;
  }
  return torch::mm(dU.view({kFreq, Co * C}).t(), G).view({Co, C, 3, 3});
}

Geometry geometry_of(int64_t batch, int64_t height, int64_t width) {
  Geometry g{batch, height, width, 0, 0};
  g.th = (g.H + kTile - 1) / kTile;
  g.tw = (g.W + kTile - 1) / kTile;
  return g;
}
Geometry geometry_of(const torch::Tensor& x) {
  return geometry_of(x.size(0), x.size(2), x.size(3));
}

// The chunks' workspace, kept per thread and grown as needed: the transformed tiles are 2.25x
// the activations, and fresh memory costs a page fault per 4 KB (on this VM as much as the
// transform itself). Two sets: a set is (36, rows, tiles) frequency planes whose strides are not
// a multiple of 4 KB (the transforms touch all 36 planes at once; 4 KB-aliased streams share
// cache sets).
constexpr int64_t kPlanePad = 80;  // floats

torch::Tensor workspace(int slot, int64_t rows, int64_t tiles, const torch::TensorOptions& opt) {
  thread_local torch::Tensor ws[2];
  // A multiple of 16 floats (the transforms' 64-byte blocks, winograd_transforms.h), padded.
  const int64_t plane =
      (rows * tiles + winograd::kLanes - 1) / winograd::kLanes * winograd::kLanes + kPlanePad;
  if (!ws[slot].defined() || ws[slot].numel() < kFreq * plane) {
    ws[slot] = torch::Tensor();  // free the old one first
    // A normal tensor even under InferenceMode: an inference tensor could not be written later
    // outside it (training after a validation pass).
    c10::InferenceMode normal(false);
    ws[slot] = torch::empty({kFreq * plane}, opt);
  }
  return ws[slot].as_strided({kFreq, rows, tiles}, {plane, tiles, 1});
}

template <typename Fn>
void for_chunks(const Geometry& g, const Fn& fn) {
  const int64_t step = std::max<int64_t>(1, kChunkTiles / g.tw);
  for (int64_t r0 = 0; r0 < g.rows(); r0 += step) fn(Chunk{r0, std::min(g.rows(), r0 + step)});
}

// The 36 products of a chunk, C[f] = A[f] op(B[f]) (+ C[f] when accumulate), op(B) = B or B^T.
// Each tensor is (36, rows, cols) with unit column stride. On oneDNN: one single-threaded sgemm
// per frequency, the frequencies spread over the threads (a 2-core AVX-512 host runs 36 products
// of 128x128x512 at ~430 GFLOP/s this way, against ~200 for one threaded sgemm after another and
// ~150 for OpenBLAS's under OPENBLAS_CORETYPE=Haswell). Else ATen's bmm / baddbmm.
void frequency_products(const torch::Tensor& A, const torch::Tensor& B, bool transpose_b,
                        bool accumulate, torch::Tensor& C) {
  if (products_on_onednn()) {
    const int64_t M = A.size(1), K = A.size(2), N = C.size(2);
    const float* a = A.data_ptr<float>();
    const float* b = B.data_ptr<float>();
    float* c = C.data_ptr<float>();
    const int64_t sa = A.stride(0), sb = B.stride(0), sc = C.stride(0);
    const int64_t lda = A.stride(1), ldb = B.stride(1), ldc = C.stride(1);
    at::parallel_for(0, kFreq, 1, [&](int64_t f0, int64_t f1) {
      for (int64_t f = f0; f < f1; ++f) {
        onednn_sgemm('N', transpose_b ? 'T' : 'N', M, N, K, 1.f, a + f * sa, lda, b + f * sb, ldb,
                     accumulate ? 1.f : 0.f, c + f * sc, ldc);
      }
    });
    return;
  }
  const auto Bop = transpose_b ? B.transpose(1, 2) : B;
  if (accumulate) {
    C.baddbmm_(A, Bop);
  } else {
    torch::bmm_out(C, A, Bop);
  }
}

// y = winograd(x; U) + b with U the transformed filters (36, Co, C) and b (Co) contiguous.
torch::Tensor winograd_forward(const torch::Tensor& x, const torch::Tensor& U,
                               const torch::Tensor& b) {
  const auto g = geometry_of(x);
  const int64_t C = x.size(1), Co = U.size(1);
  TORCH_INTERNAL_ASSERT(U.is_contiguous() && b.is_contiguous() && b.numel() == Co);
  auto y = torch::empty({g.N, Co, g.H, g.W}, x.options());
  const float* bias = b.data_ptr<float>();
  for_chunks(g, [&](const Chunk& ch) {
    const auto V = workspace(0, C, ch.tiles(g), x.options());
    auto M = workspace(1, Co, ch.tiles(g), x.options());
    transform_input(x, g, ch, V);
    frequency_products(U, V, /*transpose_b=*/false, /*accumulate=*/false, M);
    transform_output(M, g, ch, bias, y);
  });
  return y;
}

// The backward from the output gradient's adjoint transform dM = A gy A^T, shared: the weight
// gradient in the transformed domain dU (36, Co, C) = sum over the tiles of dM V^T (when `dU`),
// the bias gradient from dM's frequency 7 (when `gb`), and the input gradient (when `Ut`, U with
// each frequency's matrix transposed, (36, C, Co)) as the forward's adjoint, gx = the sum of
// B (U^T dM) B^T over the overlapping tiles: the exact gradient of the Winograd forward, one
// transform of gy for both gradients.
void winograd_backward(const torch::Tensor& x, const torch::Tensor& gy, const torch::Tensor& Ut,
                       torch::Tensor* gx, torch::Tensor* dU, torch::Tensor* gb) {
  const auto g = geometry_of(gy);
  const int64_t C = x.size(1), Co = gy.size(1);
  if (gx) *gx = torch::empty({g.N, C, g.H, g.W}, gy.options());
  if (dU) *dU = torch::zeros({kFreq, Co, C}, gy.options());
  if (gb) *gb = torch::zeros({Co}, gy.options());
  for_chunks(g, [&](const Chunk& ch) {
    auto V = workspace(0, C, ch.tiles(g), gy.options());
    const auto dM = workspace(1, Co, ch.tiles(g), gy.options());
    adjoint_output(gy, g, ch, dM);
    if (dU) {
      transform_input(x, g, ch, V);
      frequency_products(dM, V, /*transpose_b=*/true, /*accumulate=*/true, *dU);
    }
    if (gb) gb->add_(dM.select(0, kTileSumFreq).sum(1));
    if (gx) {
      frequency_products(Ut, dM, /*transpose_b=*/false, /*accumulate=*/false, V);  // dV
      adjoint_input(V, g, ch, *gx);
    }
  });
}

// fp32 throughout, also when a bf16 model calls it under CPU autocast (its filter transform and
// ATen fallbacks are matrix products autocast would run in bf16).
using NoAutocast = c10::impl::ExcludeDispatchKeyGuard;
constexpr auto kAutocast = c10::DispatchKey::AutocastCPU;

struct WinogradConv3x3 : torch::autograd::Function<WinogradConv3x3> {
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& x,
                               const torch::Tensor& w, const torch::Tensor& b) {
    NoAutocast fp32(kAutocast);
    // A profiler range with the shapes (defom_bench --ops lists it like an ATen operator).
    RECORD_FUNCTION("defom::winograd_conv3x3", std::vector<c10::IValue>({x, w}));
    // x, not its transform, is kept: the transform is 2.25x its size and cheap to redo.
    ctx->save_for_backward({x, w});
    return winograd_forward(x, filter_cache().get(w, /*for_input_grad=*/false), b.contiguous());
  }

  static torch::autograd::tensor_list backward(torch::autograd::AutogradContext* ctx,
                                               torch::autograd::tensor_list grads) {
    NoAutocast fp32(kAutocast);
    const auto saved = ctx->get_saved_variables();
    const auto& x = saved[0];
    const auto& w = saved[1];
    const auto gy = grads[0].contiguous();
    RECORD_FUNCTION("defom::winograd_conv3x3_backward", std::vector<c10::IValue>({x, gy}));
    torch::Tensor gx, gw, gb;
    const bool want_gx = ctx->needs_input_grad(0), want_gw = ctx->needs_input_grad(1);
    if (!want_gx && !want_gw) {
      if (ctx->needs_input_grad(2)) gb = gy.sum({0, 2, 3});
      return {gx, gw, gb};
    }
    torch::Tensor Ut, dU;
    if (want_gx) Ut = filter_cache().get(w, /*for_input_grad=*/true);
    winograd_backward(x, gy, Ut, want_gx ? &gx : nullptr, want_gw ? &dU : nullptr,
                      ctx->needs_input_grad(2) ? &gb : nullptr);
    if (want_gw) gw = filter_grad_to_weights(dU);
    return {gx, gw, gb};
  }
};

thread_local bool t_winograd = false;
thread_local bool t_everywhere = false;

}  // namespace

bool winograd_supports(const torch::Tensor& x, const torch::Tensor& w) {
  return x.device().is_cpu() && w.device().is_cpu() && x.scalar_type() == torch::kFloat32 &&
         w.scalar_type() == torch::kFloat32 && x.dim() == 4 && w.dim() == 4 && x.is_contiguous() &&
         w.size(2) == 3 && w.size(3) == 3 && w.size(1) == x.size(1) && x.numel() > 0 &&
         w.size(0) > 0;
}

namespace {
bool onednn_products_with_avx2() { return host_has(Isa::kAvx2) && products_on_onednn(); }
}  // namespace

int64_t winograd_min_channels() { return onednn_products_with_avx2() ? 32 : 96; }
int64_t winograd_min_tiles() { return onednn_products_with_avx2() ? 64 : 128; }

bool winograd_is_faster(int64_t batch, int64_t channels, int64_t out_channels, int64_t height,
                        int64_t width) {
  const auto g = geometry_of(batch, height, width);
  const int64_t min_channels = winograd_min_channels();
  return channels >= min_channels && out_channels >= min_channels &&
         g.rows() * g.tw >= winograd_min_tiles();
}

bool winograd_is_faster(const torch::Tensor& x, const torch::Tensor& w) {
  return winograd_is_faster(x.size(0), x.size(1), w.size(0), x.size(2), x.size(3));
}

torch::Tensor conv3x3_winograd(const torch::Tensor& x, const torch::Tensor& w,
                               const torch::Tensor& b) {
  TORCH_CHECK(winograd_supports(x, w), "conv3x3_winograd: unsupported input ", x.sizes(),
              " / weight ", w.sizes());
  // An autograd function's inputs must be defined: no bias is a zero one (no gradient asked).
  // w as it is, whatever its layout (filter_transform reads any): the FilterCache keys on the
  // tensor, and a contiguous copy of a channels-last weight (a bf16 channels-last model's) would
  // be a new tensor at every call, its filters transformed every time.
  return WinogradConv3x3::apply(x, w, b.defined() ? b : torch::zeros({w.size(0)}, w.options()));
}

void clear_winograd_filter_cache() { filter_cache().clear(); }
int64_t winograd_filter_transforms() { return FilterCache::computed.load(); }

WinogradProducts winograd_products() {
  return products_on_onednn() ? WinogradProducts::kOneDnn : WinogradProducts::kAten;
}
WinogradProductsScope::WinogradProductsScope(WinogradProducts p) : previous_(t_products) {
  t_products = p;
}
WinogradProductsScope::~WinogradProductsScope() { t_products = previous_; }

bool winograd_enabled() { return t_winograd && kernel_choice() != KernelChoice::kAten; }
bool conv3x3_takes_winograd(int64_t batch, int64_t channels, int64_t out_channels, int64_t height,
                            int64_t width) {
  return winograd_enabled() &&
         (t_everywhere || winograd_is_faster(batch, channels, out_channels, height, width));
}
WinogradScope::WinogradScope(bool on) : previous_(t_winograd) { t_winograd = on; }
WinogradScope::~WinogradScope() { t_winograd = previous_; }
WinogradEverywhereScope::WinogradEverywhereScope() : previous_(t_everywhere) {
  t_everywhere = true;
}
WinogradEverywhereScope::~WinogradEverywhereScope() { t_everywhere = previous_; }

namespace {
// The taps product's shapes, whatever x's dtype (a bf16 model casts x to fp32 for it).
bool taps_product_shapes(const torch::Tensor& x, const torch::Tensor& w) {
  return x.device().is_cpu() && x.dim() == 4 && w.dim() == 4 &&
         w.size(0) <= kTapsProductMaxOutputs && w.size(1) == x.size(1) && w.size(2) == 3 &&
         w.size(3) == 3 && x.numel() > 0;
}
}  // namespace

bool taps_product_applies(const torch::Tensor& x, const torch::Tensor& w) {
  return x.scalar_type() == torch::kFloat32 && w.scalar_type() == torch::kFloat32 &&
         taps_product_shapes(x, w);
}

namespace {

// The channel products in fixed blocks, each a single-threaded sgemm (as the Winograd products)
// and the blocks spread over LibTorch's threads: the same calls whatever the number of threads,
// no reduction split between threads. Pixels (columns) for z and gx, channels for the weight
// gradient (its sum over the pixels and images stays inside one thread's calls).
constexpr int64_t kProductColumnBlock = 1024;
constexpr int64_t kProductChannelBlock = 32;

template <typename Fn>
void for_blocks(int64_t n, int64_t block, const Fn& fn) {
  at::parallel_for(0, (n + block - 1) / block, 1, [&](int64_t b0, int64_t b1) {
    for (int64_t b = b0; b < b1; ++b) fn(b * block, std::min(n, (b + 1) * block));
  });
}

// z (N, K, P) = wt (K, C) x (N, C, P): a product over the channels at every pixel (for the taps
// product K = 9 Co), differentiable in x and wt. Where the Winograd products run
// (products_on_onednn: a WinogradProductsScope forces either): oneDNN's sgemm (LibTorch's matmul
// ran the taps' 9 x 256 x 8192 product on OpenBLAS at ~10 GFLOP/s, slower than the direct
// convolution it replaces), else torch::matmul. (A 1x1 convolution this way, the mask head's 256 ->
// 144, was no faster than oneDNN's own forward and slower backward.)
struct ChannelProduct : torch::autograd::Function<ChannelProduct> {
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& x,
                               const torch::Tensor& wt) {
    NoAutocast fp32(kAutocast);
    ctx->save_for_backward({x, wt});
    RECORD_FUNCTION("defom::channel_product", std::vector<c10::IValue>({x, wt}));
    if (!products_on_onednn()) return torch::matmul(wt, x);
    const int64_t N = x.size(0), C = x.size(1), P = x.size(2), K = wt.size(0);
    auto z = torch::empty({N, K, P}, x.options());
    for (int64_t n = 0; n < N; ++n) {
      const float* xn = x.data_ptr<float>() + n * C * P;
      float* zn = z.data_ptr<float>() + n * K * P;
      for_blocks(P, kProductColumnBlock, [&](int64_t p0, int64_t p1) {
        onednn_sgemm('N', 'N', K, p1 - p0, C, 1.f, wt.data_ptr<float>(), C, xn + p0, P, 0.f,
                     zn + p0, P);
      });
    }
    return z;
  }

  static torch::autograd::tensor_list backward(torch::autograd::AutogradContext* ctx,
                                               torch::autograd::tensor_list grads) {
    NoAutocast fp32(kAutocast);
    const auto saved = ctx->get_saved_variables();
    const auto& x = saved[0];
    const auto& wt = saved[1];
    const auto gz = grads[0].contiguous();
    RECORD_FUNCTION("defom::channel_product_backward", std::vector<c10::IValue>({x, gz}));
    torch::Tensor gx, gwt;
    if (!products_on_onednn()) {
      if (ctx->needs_input_grad(0)) gx = torch::matmul(wt.t(), gz);
      if (ctx->needs_input_grad(1)) gwt = torch::matmul(gz, x.transpose(1, 2)).sum(0);
      return {gx, gwt};
    }
    const int64_t N = x.size(0), C = x.size(1), P = x.size(2), K = wt.size(0);
    const float* w = wt.data_ptr<float>();
    if (ctx->needs_input_grad(0)) {  // gx[n] = wt^T gz[n]
      gx = torch::empty_like(x);
      for (int64_t n = 0; n < N; ++n) {
        const float* gzn = gz.data_ptr<float>() + n * K * P;
        float* gxn = gx.data_ptr<float>() + n * C * P;
        for_blocks(P, kProductColumnBlock, [&](int64_t p0, int64_t p1) {
          onednn_sgemm('T', 'N', C, p1 - p0, K, 1.f, w, C, gzn + p0, P, 0.f, gxn + p0, P);
        });
      }
    }
    if (ctx->needs_input_grad(1)) {  // gwt = sum over n of gz[n] x[n]^T, images in order
      gwt = torch::empty_like(wt);
      for_blocks(C, kProductChannelBlock, [&](int64_t c0, int64_t c1) {
        for (int64_t n = 0; n < N; ++n) {
          onednn_sgemm('N', 'T', K, c1 - c0, P, 1.f, gz.data_ptr<float>() + n * K * P, P,
                       x.data_ptr<float>() + (n * C + c0) * P, P, n > 0 ? 1.f : 0.f,
                       gwt.data_ptr<float>() + c0, C);
        }
      });
    }
    return {gx, gwt};
  }
};

}  // namespace

torch::Tensor conv3x3_taps_product(const torch::Tensor& x, const torch::Tensor& w,
                                   const torch::Tensor& b) {
  TORCH_CHECK(taps_product_applies(x, w), "conv3x3_taps_product: unsupported input ", x.sizes(),
              " / weight ", w.sizes());
  const int64_t N = x.size(0), C = x.size(1), H = x.size(2), W = x.size(3), Co = w.size(0);
  // z[n, (o, tap)] = sum_c w[o, c, tap] x[n, c]: one product over the channels for all 9 taps.
  const auto wt = w.reshape({Co, C, 9}).transpose(1, 2).reshape({Co * 9, C}).contiguous();
  const auto z =
      ChannelProduct::apply(x.contiguous().view({N, C, H * W}), wt).view({N, Co, 9, H, W});
  // y[h, w] = sum over the taps (ky, kx) of z_tap[h + ky - 1, w + kx - 1], zero outside (the
  // convolution's zero padding): on z padded by one, the window starting at (ky, kx).
  const auto zp = torch::constant_pad_nd(z, {1, 1, 1, 1});
  torch::Tensor y = b.defined() ? b.view({1, Co, 1, 1}).expand({N, Co, H, W}) : torch::Tensor();
  for (int64_t tap = 0; tap < 9; ++tap) {
    const auto shifted = zp.select(2, tap).narrow(2, tap / 3, H).narrow(3, tap % 3, W);
    y = y.defined() ? y + shifted : shifted;
  }
  return y.contiguous();
}

bool winograd_beats_bf16(const torch::Tensor& x, const torch::Tensor& w) {
  if (x.dim() != 4 || w.dim() != 4 || w.size(2) != 3 || w.size(3) != 3 || w.size(1) != x.size(1))
    return false;
  // Without AVX512_BF16 oneDNN emulates bf16 (or LibTorch runs its reference kernels): fp32's own
  // rule.
  if (!host_has(Isa::kAvx512CoreBf16)) return winograd_is_faster(x, w);
  const auto g = geometry_of(x);
  return std::min(x.size(1), w.size(0)) >= kBf16WinogradMinChannels &&
         g.rows() * g.tw >= kBf16WinogradMinTiles;
}

namespace {

// conv3x3 in a bf16 model (CPU autocast to bf16): fp32 kernels where they are faster, computed
// from x in fp32 (NCHW) with the fp32 master weights, their output rounded to bf16 as autocast's
// convolution returns it (rounding once: closer to fp32 than the bf16 convolution, whose inputs
// and weights are rounded too).
torch::Tensor conv3x3_in_bf16_model(const torch::Tensor& x, const torch::Tensor& w,
                                    const torch::Tensor& b) {
  // Training only: a forward alone runs oneDNN's bf16 kernels at a better rate than their
  // backward, and fp32 Winograd (with its casts and reorders) lost there (the 544x960 test-mode
  // forward 8.51 s against 7.73 s with every convolution bf16, AVX-512 host).
  if (!torch::GradMode::is_enabled()) return torch::conv2d(x, w, b, 1, 1);
  const bool fp32_weights = w.scalar_type() == torch::kFloat32;
  const bool narrow = fp32_weights && taps_product_shapes(x, w);
  const bool wide = fp32_weights && winograd_beats_bf16(x, w);
  if (narrow || wide) {
    NoAutocast fp32(kAutocast);
    const auto xf = x.to(torch::kFloat32, /*non_blocking=*/false, /*copy=*/false,
                         torch::MemoryFormat::Contiguous);
    const auto bf = b.defined() ? b.to(torch::kFloat32) : b;
    if (narrow) return conv3x3_taps_product(xf, w, bf).to(torch::kBFloat16);
    if (winograd_supports(xf, w)) return conv3x3_winograd(xf, w, bf).to(torch::kBFloat16);
  }
  return torch::conv2d(x, w, b, 1, 1);  // under autocast: bf16
}

}  // namespace

torch::Tensor conv3x3(const torch::Tensor& x, const torch::Tensor& w, const torch::Tensor& b) {
  if (winograd_enabled() && at::autocast::is_cpu_enabled() &&
      at::autocast::get_autocast_cpu_dtype() == at::kBFloat16)
    return conv3x3_in_bf16_model(x, w, b);
  if (winograd_enabled() && taps_product_applies(x, w)) return conv3x3_taps_product(x, w, b);
  if (x.scalar_type() == torch::kFloat32 && x.dim() == 4 &&
      conv3x3_takes_winograd(x.size(0), x.size(1), w.size(0), x.size(2), x.size(3))) {
    // Under a WinogradScope the model runs NCHW; a channels-last input is the correlation
    // lookups' layout where the motion encoder's 64-channel convolutions stay direct
    // (DEFOMStereo's forward): reordering it costs a memory pass, less than the products saved.
    const auto xn = x.contiguous();
    if (winograd_supports(xn, w)) return conv3x3_winograd(xn, w, b);
  }
  return torch::conv2d(x, w, b, 1, 1);
}

torch::Tensor conv_forward(torch::nn::Conv2dImpl& m, const torch::Tensor& x) {
  if (!winograd_enabled()) return m.forward(x);
  const auto& o = m.options;
  const auto* pad = c10::get_if<torch::ExpandingArray<2>>(&o.padding());
  const bool plain_3x3 = pad && (**pad)[0] == 1 && (**pad)[1] == 1 && (*o.kernel_size())[0] == 3 &&
                         (*o.kernel_size())[1] == 3 && (*o.stride())[0] == 1 &&
                         (*o.stride())[1] == 1 && (*o.dilation())[0] == 1 &&
                         (*o.dilation())[1] == 1 && o.groups() == 1 &&
                         c10::holds_alternative<torch::enumtype::kZeros>(o.padding_mode());
  return plain_3x3 ? conv3x3(x, m.weight, m.bias) : m.forward(x);
}

}  // namespace defom::models
