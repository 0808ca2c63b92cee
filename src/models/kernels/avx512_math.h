// Vectorised elementary functions for the AVX-512 kernels (attention_softmax.cpp, tanh.cpp):
// functions with a target attribute, inlined into callers with the same attribute, so that a
// binary built for baseline x86-64 runs them only where the CPU has AVX-512 (the callers check
// host_has(Isa::kAvx512Core)).
#pragma once

#include <immintrin.h>

#define DEFOM_AVX512 __attribute__((target("avx512f,avx512bw,avx512vl")))

namespace defom::models::avx512 {

// e^x for x <= 0: x = n ln2 + r with |r| <= ln2/2 (Cody-Waite), e^r by its degree-7 Taylor
// polynomial (truncation 5e-9 relative, below float's rounding), times 2^n. Below -87 the result
// underflows to ~0; NaN comes out as e^-87 (callers that can see NaN handle it).
DEFOM_AVX512 inline __m512 exp_nonpositive(__m512 x) {
  x = _mm512_max_ps(x, _mm512_set1_ps(-87.0f));
  const __m512 n = _mm512_roundscale_ps(_mm512_mul_ps(x, _mm512_set1_ps(1.44269504088896341f)),
                                        _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m512 r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693145751953125f), x);
  r = _mm512_fnmadd_ps(n, _mm512_set1_ps(1.428606765330187045e-06f), r);
  __m512 p = _mm512_set1_ps(1.f / 5040);
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.f / 720));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.f / 120));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.f / 24));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.f / 6));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(0.5f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.f));
  return _mm512_scalef_ps(p, n);
}

// tanh(x): for |x| < 1/2 the odd Taylor series to x^17 (the next term is below 1e-9 of x there),
// else (1 - e) / (1 + e) with e = e^(-2|x|) <= e^-1 (no cancellation); the sign of x; NaN kept.
DEFOM_AVX512 inline __m512 tanh(__m512 x) {
  const __m512 a = _mm512_abs_ps(x);
  const __m512 a2 = _mm512_mul_ps(a, a);
  // Coefficients of x^17, x^15, ..., x^3 (2^2k (2^2k - 1) B_2k / (2k)!).
  __m512 p = _mm512_set1_ps(6404582.f / 10854718875.f);
  p = _mm512_fmadd_ps(p, a2, _mm512_set1_ps(-929569.f / 638512875.f));
  p = _mm512_fmadd_ps(p, a2, _mm512_set1_ps(21844.f / 6081075.f));
  p = _mm512_fmadd_ps(p, a2, _mm512_set1_ps(-1382.f / 155925.f));
  p = _mm512_fmadd_ps(p, a2, _mm512_set1_ps(62.f / 2835.f));
  p = _mm512_fmadd_ps(p, a2, _mm512_set1_ps(-17.f / 315.f));
  p = _mm512_fmadd_ps(p, a2, _mm512_set1_ps(2.f / 15.f));
  p = _mm512_fmadd_ps(p, a2, _mm512_set1_ps(-1.f / 3.f));
  const __m512 small = _mm512_fmadd_ps(_mm512_mul_ps(a, a2), p, a);
  const __m512 one = _mm512_set1_ps(1.f);
  const __m512 e = exp_nonpositive(_mm512_mul_ps(a, _mm512_set1_ps(-2.f)));
  const __m512 large = _mm512_div_ps(_mm512_sub_ps(one, e), _mm512_add_ps(one, e));
  const __mmask16 is_small = _mm512_cmp_ps_mask(a, _mm512_set1_ps(0.5f), _CMP_LT_OQ);
  const __m512 t = _mm512_mask_blend_ps(is_small, large, small);
  const __m512i sign = _mm512_and_si512(_mm512_castps_si512(x), _mm512_set1_epi32(INT32_MIN));
  const __m512 signed_t = _mm512_castsi512_ps(_mm512_or_si512(_mm512_castps_si512(t), sign));
  return _mm512_mask_mov_ps(signed_t, _mm512_cmp_ps_mask(x, x, _CMP_UNORD_Q), x);
}

}  // namespace defom::models::avx512
