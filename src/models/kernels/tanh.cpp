#include "models/kernels/tanh.h"

#include <ATen/Parallel.h>
#include <immintrin.h>

#include "models/kernels/avx512_math.h"

namespace defom::models {

namespace {

// GCC 12 flags the AVX-512 intrinsics' _mm512_undefined_ps() starting values once inlined (a
// false positive in its headers, as in attention_softmax.cpp).
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
DEFOM_AVX512 void tanh_avx512(float* p, int64_t n) {
  int64_t i = 0;
  for (; i + 16 <= n; i += 16) _mm512_storeu_ps(p + i, avx512::tanh(_mm512_loadu_ps(p + i)));
  if (i < n) {
    const auto m = static_cast<__mmask16>((1u << (n - i)) - 1);
    _mm512_mask_storeu_ps(p + i, m, avx512::tanh(_mm512_maskz_loadu_ps(m, p + i)));
  }
}
#pragma GCC diagnostic pop

}  // namespace

KernelPath tanh_inplace_path(const torch::Tensor& t) {
  const auto choice = kernel_choice();
  const bool fast = (choice == KernelChoice::kAuto || choice == KernelChoice::kAvx512) &&
                    host_has(Isa::kAvx512Core) && t.device().is_cpu() &&
                    t.scalar_type() == torch::kFloat32 && t.is_non_overlapping_and_dense() &&
                    !(torch::GradMode::is_enabled() && t.requires_grad());
  return fast ? KernelPath::kAvx512 : KernelPath::kAten;
}

torch::Tensor& tanh_inplace(torch::Tensor& t) {
  if (tanh_inplace_path(t) == KernelPath::kAten) return t.tanh_();
  // Dense: the elements are one block of numel() floats whatever the strides' order.
  float* p = t.data_ptr<float>();
  at::parallel_for(0, t.numel(), 1 << 14,
                   [&](int64_t begin, int64_t end) { tanh_avx512(p + begin, end - begin); });
  return t;
}

}  // namespace defom::models
