#include "models/kernels/onednn_gemm.h"

#include <stdexcept>
#include <string>

#if DEFOM_HAVE_DNNL_SGEMM
// oneDNN's C API: dnnl_status_t dnnl_sgemm(...), 0 for success.
extern "C" int dnnl_sgemm(char transa, char transb, int64_t M, int64_t N, int64_t K, float alpha,
                          const float* A, int64_t lda, const float* B, int64_t ldb, float beta,
                          float* C, int64_t ldc);
#endif

namespace defom::models {

bool have_onednn_sgemm() {
#if DEFOM_HAVE_DNNL_SGEMM
  return true;
#else
  return false;
#endif
}

void onednn_sgemm(char transa, char transb, int64_t M, int64_t N, int64_t K, float alpha,
                  const float* A, int64_t lda, const float* B, int64_t ldb, float beta, float* C,
                  int64_t ldc) {
#if DEFOM_HAVE_DNNL_SGEMM
  const int status = dnnl_sgemm(transa, transb, M, N, K, alpha, A, lda, B, ldb, beta, C, ldc);
  if (status != 0)
    throw std::runtime_error("dnnl_sgemm failed with status " + std::to_string(status));
#else
  (void)transa, (void)transb, (void)M, (void)N, (void)K, (void)alpha, (void)A, (void)lda, (void)B;
  (void)ldb, (void)beta, (void)C, (void)ldc;
  throw std::logic_error("onednn_sgemm: this build has no oneDNN (libdnnl not found by CMake)");
#endif
}

}  // namespace defom::models
