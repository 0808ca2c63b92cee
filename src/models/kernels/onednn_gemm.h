// oneDNN's sgemm (the libdnnl.so.2 that LibTorch itself links; Debian ships no header for it),
// JIT-compiled for the CPU at hand: the Winograd products (winograd_conv.cpp) and the frozen
// DINOv2's linear layers and attention products (dense_products.h). LibTorch's own matmul runs on
// OpenBLAS, whose kernels follow OPENBLAS_CORETYPE (set to Haswell on the build machines: its AVX2
// kernels on AVX-512 hosts too); oneDNN picks its kernels from the CPU alone.
// Torch-free.
#pragma once

#include <cstdint>

namespace defom::models {

// Whether this build has it (CMake found libdnnl).
bool have_onednn_sgemm();

// Row-major C = alpha op(A) op(B) + beta C, op = 'N' or 'T'. Called from inside a parallel
// region it runs on the calling thread alone; from outside, on LibTorch's threads. Throws
// std::runtime_error on a failed status, std::logic_error without oneDNN.
void onednn_sgemm(char transa, char transb, int64_t M, int64_t N, int64_t K, float alpha,
                  const float* A, int64_t lda, const float* B, int64_t ldb, float beta, float* C,
                  int64_t ldc);

}  // namespace defom::models
