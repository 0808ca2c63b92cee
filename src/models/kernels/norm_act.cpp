#include "models/kernels/norm_act.h"

#include <ATen/Parallel.h>
#include <ATen/record_function.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <utility>
#include <vector>

#include "models/sync_batchnorm.h"

namespace defom::models {

namespace nn = torch::nn;

namespace {

// y = x * scale[c] + shift[c] (then ReLU) over a channels-last (B, H, W, C) buffer, in place.
// scale/shift: (B, C) for instance norm, (1, C) broadcast over the batch for batch norm.
// T is float or BFloat16 (model.precision bf16); arithmetic is in float.
// y may be x (in place).
template <typename T>
void affine_act_cl(const T* x, T* y, int64_t B, int64_t HW, int64_t C,
                   const std::vector<float>& scale, const std::vector<float>& shift,
                   bool per_sample, bool relu) {
  at::parallel_for(0, B * HW, 2048, [&](int64_t begin, int64_t end) {
    for (int64_t p = begin; p < end; ++p) {
      const int64_t b = per_sample ? p / HW : 0;
      const float* sc = scale.data() + b * C;
      const float* sh = shift.data() + b * C;
      const T* px = x + p * C;
      T* py = y + p * C;
      if (relu) {
        for (int64_t c = 0; c < C; ++c)
          py[c] = static_cast<T>(std::max(static_cast<float>(px[c]) * sc[c] + sh[c], 0.f));
      } else {
        for (int64_t c = 0; c < C; ++c)
          py[c] = static_cast<T>(static_cast<float>(px[c]) * sc[c] + sh[c]);
      }
    }
  });
}

// scale = 1/sqrt(biased var + eps), shift = -mean * scale from the sum s and the sum of squares q
// of n values (in double: E[x^2] - E[x]^2 is exact enough at these sizes).
inline void set_normalisation(double s, double q, int64_t n, double eps, float& scale,
                              float& shift) {
  const double mean = s / static_cast<double>(n);
  const double var = std::max(q / static_cast<double>(n) - mean * mean, 0.0);
  const double rstd = 1.0 / std::sqrt(var + eps);
  scale = static_cast<float>(rstd);
  shift = static_cast<float>(-mean * rstd);
}

// Per-(sample, channel) set_normalisation of a channels-last buffer, accumulated in double in one
// pass.
template <typename T>
void instance_stats_cl(const T* x, int64_t B, int64_t HW, int64_t C, double eps,
                       std::vector<float>& scale, std::vector<float>& shift) {
  const int64_t chunks = std::max<int64_t>(1, std::min<int64_t>(HW / 4096, 64));
  std::vector<double> sums(static_cast<size_t>(B * chunks * C * 2), 0.0);
  at::parallel_for(0, B * chunks, 1, [&](int64_t begin, int64_t end) {
    for (int64_t t = begin; t < end; ++t) {
      const int64_t b = t / chunks, k = t % chunks;
      const int64_t p0 = HW * k / chunks, p1 = HW * (k + 1) / chunks;
      double* s = sums.data() + t * C * 2;
      double* q = s + C;
      for (int64_t p = p0; p < p1; ++p) {
        const T* px = x + (b * HW + p) * C;
        for (int64_t c = 0; c < C; ++c) {
          const double v = static_cast<float>(px[c]);
          s[c] += v;
          q[c] += v * v;
        }
      }
    }
  });
  scale.assign(static_cast<size_t>(B * C), 0.f);
  shift.assign(static_cast<size_t>(B * C), 0.f);
  for (int64_t b = 0; b < B; ++b) {
    for (int64_t c = 0; c < C; ++c) {
      double s = 0, q = 0;
      for (int64_t k = 0; k < chunks; ++k) {
        s += sums[((b * chunks + k) * 2) * C + c];
        q += sums[((b * chunks + k) * 2 + 1) * C + c];
      }
      set_normalisation(s, q, HW, eps, scale[b * C + c], shift[b * C + c]);
    }
  }
}

// The same two steps on an NCHW (B, C, H, W) buffer, one (sample, channel) plane at a time:
// y = x * scale + shift (then ReLU) in place, scale/shift per plane (instance norm) or per
// channel (batch norm).
template <typename T>
void affine_act_nchw(T* x, int64_t B, int64_t C, int64_t HW, const std::vector<float>& scale,
                     const std::vector<float>& shift, bool per_sample, bool relu) {
  at::parallel_for(0, B * C, 1, [&](int64_t begin, int64_t end) {
    for (int64_t bc = begin; bc < end; ++bc) {
      const int64_t k = per_sample ? bc : bc % C;
      const float sc = scale[k], sh = shift[k];
      T* px = x + bc * HW;
      if (relu) {
        for (int64_t p = 0; p < HW; ++p)
          px[p] = static_cast<T>(std::max(static_cast<float>(px[p]) * sc + sh, 0.f));
      } else {
        for (int64_t p = 0; p < HW; ++p)
          px[p] = static_cast<T>(static_cast<float>(px[p]) * sc + sh);
      }
    }
  });
}

// Per-plane set_normalisation of an NCHW buffer, accumulated as instance_stats_cl.
template <typename T>
void instance_stats_nchw(const T* x, int64_t B, int64_t C, int64_t HW, double eps,
                         std::vector<float>& scale, std::vector<float>& shift) {
  scale.assign(static_cast<size_t>(B * C), 0.f);
  shift.assign(static_cast<size_t>(B * C), 0.f);
  at::parallel_for(0, B * C, 1, [&](int64_t begin, int64_t end) {
    for (int64_t bc = begin; bc < end; ++bc) {
      const T* px = x + bc * HW;
      double s = 0, q = 0;
      for (int64_t p = 0; p < HW; ++p) {
        const double v = static_cast<float>(px[p]);
        s += v;
        q += v * v;
      }
      set_normalisation(s, q, HW, eps, scale[bc], shift[bc]);
    }
  });
}

// 16 floats in GCC's generic vectors (lowered to whatever this file is compiled for: the baseline
// ISA). Written out because GCC vectorises neither a float sum (it may not reorder it) nor a
// select whose load is conditional: the plain loops took 11.6 ns per value, these 0.74 (one core
// of the AVX-512 host).
typedef float Vec16 __attribute__((vector_size(64)));
typedef int32_t Mask16 __attribute__((vector_size(64)));
constexpr int64_t kVec = 16;

// The instance norm's backward sums over one plane: sum g and sum g x_hat with x_hat = x sc + sh
// and g = gy, or gy [y > 0] after a ReLU (y its output). In 16 float lanes added into double every
// 4096 values (as exact as one double sum at these plane sizes, <= 2^17 values).
inline void backward_sums(const float* x, const float* y, const float* gy, int64_t n, float sc,
                          float sh, bool relu, double& sum_g, double& sum_gx) {
  constexpr int64_t kBlock = 4096;
  sum_g = 0, sum_gx = 0;
  for (int64_t b0 = 0; b0 < n; b0 += kBlock) {
    const int64_t b1 = std::min(n, b0 + kBlock);
    Vec16 a = {}, b = {};
    int64_t i = b0;
    for (; i + kVec <= b1; i += kVec) {
      Vec16 xv, yv, gv;
      std::memcpy(&xv, x + i, sizeof xv);
      std::memcpy(&gv, gy + i, sizeof gv);
      Vec16 g = gv;
      if (relu) {
        std::memcpy(&yv, y + i, sizeof yv);
        g = reinterpret_cast<Vec16>(reinterpret_cast<Mask16>(gv) & (yv > 0.f));
      }
      const Vec16 xh = xv * sc + sh;
      a += g;
      b += g * xh;
    }
    for (int64_t l = 0; l < kVec; ++l) sum_g += a[l], sum_gx += b[l];
    for (; i < b1; ++i) {
      const float xh = x[i] * sc + sh, gv = gy[i];
      const float g = relu && !(y[i] > 0.f) ? 0.f : gv;
      sum_g += g;
      sum_gx += g * xh;
    }
  }
}

// What both training instance norms below save for their backward: x, y, the per-(sample,
// channel) float32 scale = rstd and shift = -mean rstd, and whether the ReLU ran. (The backwards
// name its members by references, not structured bindings: C++17 lambdas cannot capture those.)
struct SavedNorm {
  torch::Tensor x, y, scale, shift;
  bool relu;
};
void save_norm(torch::autograd::AutogradContext* ctx, const torch::Tensor& x,
               const torch::Tensor& y, const torch::Tensor& scale, const torch::Tensor& shift,
               bool relu) {
  ctx->save_for_backward({x, y});
  ctx->saved_data["scale"] = scale;
  ctx->saved_data["shift"] = shift;
  ctx->saved_data["relu"] = relu;
}
SavedNorm saved_norm(torch::autograd::AutogradContext* ctx) {
  const auto saved = ctx->get_saved_variables();
  return {saved[0], saved[1], ctx->saved_data["scale"].toTensor().contiguous(),
          ctx->saved_data["shift"].toTensor().contiguous(), ctx->saved_data["relu"].toBool()};
}

// Instance norm (no affine, no running statistics) and optionally a ReLU as one autograd function
// on NCHW float32 (training; the Winograd and direct NCHW models' encoders). The forward is ATen's
// own (native_batch_norm over the (1, N C, H, W) view, as torch::instance_norm runs it, and the
// ReLU in place): the same values as the reference's. The backward replaces ATen's
// threshold_backward and native_batch_norm_backward (eight full-resolution passes, two outputs)
// by five passes and one output; on the AVX-512 host those two were ~0.6 s of a 10.5 s training
// step. With x_hat = x * rstd - mean * rstd and the ReLU's mask from its output y (ATen's test):
//   g = dy [y > 0],  dx = rstd (g - mean(g) - x_hat mean(g x_hat))   (per plane).
// Saves x and y, which ATen keeps too (y is the next convolution's saved input).
struct InstanceNormRelu : torch::autograd::Function<InstanceNormRelu> {
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& x,
                               double eps, bool relu) {
    const int64_t B = x.size(0), C = x.size(1);
    auto [y, mean, invstd] = at::native_batch_norm(x.view({1, B * C, x.size(2), x.size(3)}), {}, {},
                                                   {}, {}, /*training=*/true, 0.0, eps);
    y = y.view(x.sizes());
    if (relu) y.relu_();
    save_norm(ctx, x, y, invstd, -mean * invstd, relu);
    return y;
  }

  static torch::autograd::tensor_list backward(torch::autograd::AutogradContext* ctx,
                                               torch::autograd::tensor_list grads) {
    const SavedNorm saved = saved_norm(ctx);
    const torch::Tensor &x = saved.x, &y = saved.y, &scale = saved.scale, &shift = saved.shift;
    const bool relu = saved.relu;
    const auto gy = grads[0].contiguous();
    const int64_t B = x.size(0), C = x.size(1), HW = x.size(2) * x.size(3);
    auto gx = torch::empty_like(x);
    const float* px = x.data_ptr<float>();
    const float* py = y.data_ptr<float>();
    const float* pg = gy.data_ptr<float>();
    const float* psc = scale.data_ptr<float>();
    const float* psh = shift.data_ptr<float>();
    float* pgx = gx.data_ptr<float>();
    at::parallel_for(0, B * C, 1, [&](int64_t begin, int64_t end) {
      for (int64_t bc = begin; bc < end; ++bc) {
        const float sc = psc[bc], sh = psh[bc];
        const float* __restrict xi = px + bc * HW;
        const float* __restrict yi = py + bc * HW;
        const float* __restrict gi = pg + bc * HW;
        float* __restrict dxi = pgx + bc * HW;
        double sum_g, sum_gx;
        backward_sums(xi, yi, gi, HW, sc, sh, relu, sum_g, sum_gx);
        const float mg = static_cast<float>(sum_g / static_cast<double>(HW));
        const float mgx = static_cast<float>(sum_gx / static_cast<double>(HW));
        if (relu) {
          // The select's loads first: GCC vectorises a select, not a conditional load.
          for (int64_t p = 0; p < HW; ++p) {
            const float xh = xi[p] * sc + sh, gv = gi[p], yv = yi[p];
            dxi[p] = sc * ((yv > 0.f ? gv : 0.f) - mg - xh * mgx);
          }
        } else {  // no mask: y is not read
          for (int64_t p = 0; p < HW; ++p) dxi[p] = sc * (gi[p] - mg - (xi[p] * sc + sh) * mgx);
        }
      }
    });
    return {gx, torch::Tensor(), torch::Tensor()};
  }
};

// The same instance norm + ReLU on a channels-last (B, H, W, C) float32 or bf16 tensor (training
// a channels-last model: the bf16 step's encoders). ATen's instance norm runs batch_norm on a
// (1, B C, H, W) view, which for channels-last input is a reshape copy to NCHW, an NCHW output
// copied back, and an NCHW input gradient, against which the channels-last convolution before it
// ran its backward at 196 against ~100 ms (4 x 64 x 256 x 512, bf16, AVX-512 host): about 1.2 s of
// the 8.6 s bf16 step. Here the statistics are summed in double from the stored values (bf16 or
// float) and each output is computed in float and rounded once; forward and backward keep the
// layout. Saves x and y, as above.
template <typename T>
void instance_norm_backward_cl(const T* x, const T* y, const T* gy, T* gx, int64_t B, int64_t HW,
                               int64_t C, const float* sc, const float* sh, bool relu) {
  const int64_t chunks = std::max<int64_t>(1, std::min<int64_t>(HW / 4096, 64));
  std::vector<double> sums(static_cast<size_t>(B * chunks * C * 2), 0.0);
  at::parallel_for(0, B * chunks, 1, [&](int64_t begin, int64_t end) {
    // Float partial sums per channel over blocks of at most 1024 pixels, added into double.
    std::vector<float> ag(C), agx(C);
    for (int64_t t = begin; t < end; ++t) {
      const int64_t b = t / chunks, k = t % chunks;
      const int64_t p0 = HW * k / chunks, p1 = HW * (k + 1) / chunks;
      double* s = sums.data() + t * C * 2;
      double* q = s + C;
      const float* __restrict scb = sc + b * C;
      const float* __restrict shb = sh + b * C;
      for (int64_t q0 = p0; q0 < p1; q0 += 1024) {
        std::fill(ag.begin(), ag.end(), 0.f);
        std::fill(agx.begin(), agx.end(), 0.f);
        float* __restrict a = ag.data();
        float* __restrict ax = agx.data();
        for (int64_t p = q0; p < std::min(p1, q0 + 1024); ++p) {
          const T* __restrict px = x + (b * HW + p) * C;
          const T* __restrict py = y + (b * HW + p) * C;
          const T* __restrict pg = gy + (b * HW + p) * C;
          for (int64_t c = 0; c < C; ++c) {
            const float gv = static_cast<float>(pg[c]);
            const float g = relu && !(static_cast<float>(py[c]) > 0.f) ? 0.f : gv;
            a[c] += g;
            ax[c] += g * (static_cast<float>(px[c]) * scb[c] + shb[c]);
          }
        }
        for (int64_t c = 0; c < C; ++c) s[c] += a[c], q[c] += ax[c];
      }
    }
  });
  // The means of g and g x_hat per (sample, channel).
  std::vector<float> mg(static_cast<size_t>(B * C)), mgx(static_cast<size_t>(B * C));
  for (int64_t b = 0; b < B; ++b) {
    for (int64_t c = 0; c < C; ++c) {
      double s = 0, q = 0;
      for (int64_t k = 0; k < chunks; ++k) {
        s += sums[((b * chunks + k) * 2) * C + c];
        q += sums[((b * chunks + k) * 2 + 1) * C + c];
      }
      mg[b * C + c] = static_cast<float>(s / static_cast<double>(HW));
      mgx[b * C + c] = static_cast<float>(q / static_cast<double>(HW));
    }
  }
  at::parallel_for(0, B * HW, 2048, [&](int64_t begin, int64_t end) {
    for (int64_t p = begin; p < end; ++p) {
      const int64_t b = p / HW;
      const float* __restrict scb = sc + b * C;
      const float* __restrict shb = sh + b * C;
      const float* __restrict mgb = mg.data() + b * C;
      const float* __restrict mgxb = mgx.data() + b * C;
      const T* __restrict px = x + p * C;
      const T* __restrict py = y + p * C;
      const T* __restrict pg = gy + p * C;
      T* __restrict pdx = gx + p * C;
      for (int64_t c = 0; c < C; ++c) {
        const float gv = static_cast<float>(pg[c]);
        const float g = relu && !(static_cast<float>(py[c]) > 0.f) ? 0.f : gv;
        const float xh = static_cast<float>(px[c]) * scb[c] + shb[c];
        pdx[c] = static_cast<T>(scb[c] * (g - mgb[c] - xh * mgxb[c]));
      }
    }
  });
}

struct InstanceNormReluCl : torch::autograd::Function<InstanceNormReluCl> {
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& x,
                               double eps, bool relu) {
    RECORD_FUNCTION("defom::instance_norm_relu_cl", std::vector<c10::IValue>({x}));
    const int64_t B = x.size(0), C = x.size(1), HW = x.size(2) * x.size(3);
    auto y = torch::empty_like(x, torch::MemoryFormat::ChannelsLast);
    std::vector<float> scale, shift;
    const auto run = [&](const auto* px, auto* py) {
      instance_stats_cl(px, B, HW, C, eps, scale, shift);
      affine_act_cl(px, py, B, HW, C, scale, shift, /*per_sample=*/true, relu);
    };
    if (x.scalar_type() == torch::kBFloat16) {
      run(x.data_ptr<at::BFloat16>(), y.data_ptr<at::BFloat16>());
    } else {
      run(x.data_ptr<float>(), y.data_ptr<float>());
    }
    save_norm(ctx, x, y, torch::tensor(scale), torch::tensor(shift), relu);
    return y;
  }

  static torch::autograd::tensor_list backward(torch::autograd::AutogradContext* ctx,
                                               torch::autograd::tensor_list grads) {
    const SavedNorm saved = saved_norm(ctx);
    const torch::Tensor &x = saved.x, &y = saved.y, &scale = saved.scale, &shift = saved.shift;
    const bool relu = saved.relu;
    const auto gy = grads[0].to(x.scalar_type()).contiguous(torch::MemoryFormat::ChannelsLast);
    RECORD_FUNCTION("defom::instance_norm_relu_cl_backward", std::vector<c10::IValue>({x, gy}));
    const int64_t B = x.size(0), C = x.size(1), HW = x.size(2) * x.size(3);
    auto gx = torch::empty_like(x, torch::MemoryFormat::ChannelsLast);
    const float* psc = scale.data_ptr<float>();
    const float* psh = shift.data_ptr<float>();
    if (x.scalar_type() == torch::kBFloat16) {
      instance_norm_backward_cl(x.data_ptr<at::BFloat16>(), y.data_ptr<at::BFloat16>(),
                                gy.data_ptr<at::BFloat16>(), gx.data_ptr<at::BFloat16>(), B, HW, C,
                                psc, psh, relu);
    } else {
      instance_norm_backward_cl(x.data_ptr<float>(), y.data_ptr<float>(), gy.data_ptr<float>(),
                                gx.data_ptr<float>(), B, HW, C, psc, psh, relu);
    }
    return {gx, torch::Tensor(), torch::Tensor()};
  }
};

// Whether `norm` is an instance norm the fused kernels compute (no affine, no running statistics).
bool plain_instance_norm(const Norm& norm) {
  auto* in = norm.instance();
  return in && !in->options.affine() && !in->options.track_running_stats();
}

// Which training kernel norm_act takes (a graph is recorded): InstanceNormRelu on NCHW float32,
// InstanceNormReluCl on channels-last float32 or bf16, else none (ATen's autograd).
enum class TrainingKernel { kNone, kNchw, kChannelsLast };
TrainingKernel training_kernel(const Norm& norm, const torch::Tensor& x) {
  if (kernel_choice() == KernelChoice::kAten || !torch::GradMode::is_enabled() ||
      !x.requires_grad() || x.dim() != 4 || !plain_instance_norm(norm))
    return TrainingKernel::kNone;
  const bool fp32 = x.scalar_type() == torch::kFloat32;
  if (fp32 && x.is_contiguous()) return TrainingKernel::kNchw;
  if ((fp32 || x.scalar_type() == torch::kBFloat16) &&
      x.is_contiguous(torch::MemoryFormat::ChannelsLast))
    return TrainingKernel::kChannelsLast;
  return TrainingKernel::kNone;
}
bool training_kernel_applies(const Norm& norm, const torch::Tensor& x) {
  return training_kernel(norm, x) != TrainingKernel::kNone;
}

}  // namespace

Norm::Norm(nn::AnyModule module)
    : module_(std::move(module)),
      instance_(module_.ptr()->as<nn::InstanceNorm2d>()),
      batch_(module_.ptr()->as<SyncBatchNorm2d>()) {}

KernelPath norm_act_path(const Norm& norm, const torch::Tensor& x) {
  if (training_kernel_applies(norm, x)) return KernelPath::kGeneric;
  const bool fast = kernel_choice() != KernelChoice::kAten && x.dim() == 4 &&
                    (x.scalar_type() == torch::kFloat32 || x.scalar_type() == torch::kBFloat16) &&
                    (x.is_contiguous(torch::MemoryFormat::ChannelsLast) || x.is_contiguous()) &&
                    !(torch::GradMode::is_enabled() && x.requires_grad());
  auto* bn = norm.batch();
  const bool fast_in = fast && plain_instance_norm(norm);
  const bool fast_bn =
      fast && bn && !bn->is_training() && bn->options.track_running_stats() && bn->options.affine();
  return fast_in || fast_bn ? KernelPath::kGeneric : KernelPath::kAten;
}

torch::Tensor norm_act(Norm& norm, torch::Tensor x, bool relu) {
  auto* in = norm.instance();
  auto* bn = norm.batch();
  const bool fast_in = in != nullptr;  // else an eval-mode batch norm (norm_act_path)
  switch (training_kernel(norm, x)) {
    case TrainingKernel::kNchw:
      return InstanceNormRelu::apply(x, in->options.eps(), relu);
    case TrainingKernel::kChannelsLast:
      return InstanceNormReluCl::apply(x, in->options.eps(), relu);
    case TrainingKernel::kNone:
      break;
  }
  if (norm_act_path(norm, x) == KernelPath::kAten) {
    // ATen's instance norm answers channels-last input in NCHW; bring it back so the next
    // convolution (and, in training, its backward) does not reorder.
    auto y = norm.forward(x).contiguous(x.suggest_memory_format());
    return relu ? torch::relu(y) : y;
  }
  const int64_t B = x.size(0), C = x.size(1), HW = x.size(2) * x.size(3);
  // A tensor that is both (H = W = 1, or C = 1) is the same buffer either way.
  const bool cl = x.is_contiguous(torch::MemoryFormat::ChannelsLast);
  std::vector<float> scale, shift;
  if (!fast_in) {
    // Eval-mode batch norm is an affine map per channel.
    auto rstd = torch::rsqrt(bn->running_var.to(torch::kFloat64) + bn->options.eps());
    auto sc = (bn->weight.to(torch::kFloat64) * rstd).to(torch::kFloat32).contiguous();
    auto sh = (bn->bias.to(torch::kFloat64) -
               bn->running_mean.to(torch::kFloat64) * rstd * bn->weight.to(torch::kFloat64))
                  .to(torch::kFloat32)
                  .contiguous();
    scale.assign(sc.data_ptr<float>(), sc.data_ptr<float>() + C);
    shift.assign(sh.data_ptr<float>(), sh.data_ptr<float>() + C);
  }
  // Instance norm: the statistics first; then the affine map (+ ReLU) in place.
  const auto fused = [&](auto* data) {
    if (fast_in) {
      const double eps = in->options.eps();
      if (cl) {
        instance_stats_cl(data, B, HW, C, eps, scale, shift);
      } else {
        instance_stats_nchw(data, B, C, HW, eps, scale, shift);
      }
    }
    if (cl) {
      affine_act_cl(data, data, B, HW, C, scale, shift, fast_in, relu);
    } else {
      affine_act_nchw(data, B, C, HW, scale, shift, fast_in, relu);
    }
  };
  if (x.scalar_type() == torch::kBFloat16) {
    fused(x.data_ptr<at::BFloat16>());
  } else {
    fused(x.data_ptr<float>());
  }
  return x;
}

}  // namespace defom::models
