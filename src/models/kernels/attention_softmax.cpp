#include "models/kernels/attention_softmax.h"

#include <ATen/Parallel.h>
#include <immintrin.h>

#include <cmath>
#include <vector>

#include "models/kernels/avx512_math.h"

namespace defom::models {

namespace {

// The attention softmax over 2 x 6 x 2041^2 scores is ~0.4 s of a 544x960 forward with ATen's
// kernel (about 5 cycles per score); this one takes a fraction. Compiled for AVX-512 only in
// these functions and chosen at run time, so the binary still runs on any x86-64.
// GCC 12's AVX-512 reduction intrinsics start from _mm512_undefined_ps(), which its own
// uninitialised-use analysis flags once inlined here (a known false positive in the headers).
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
using avx512::exp_nonpositive;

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

}  // namespace

KernelPath softmax_lastdim_path(const torch::Tensor& x) {
  const auto choice = kernel_choice();
  const bool fast = (choice == KernelChoice::kAuto || choice == KernelChoice::kAvx512) &&
                    host_has(Isa::kAvx512Core) && x.is_contiguous() && x.dim() > 0 &&
                    (x.scalar_type() == torch::kFloat32 || x.scalar_type() == torch::kBFloat16) &&
                    !(torch::GradMode::is_enabled() && x.requires_grad());
  return fast ? KernelPath::kAvx512 : KernelPath::kAten;
}

torch::Tensor& softmax_lastdim_(torch::Tensor& x) {
  if (softmax_lastdim_path(x) == KernelPath::kAten) {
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

}  // namespace defom::models
