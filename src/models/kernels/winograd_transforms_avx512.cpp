// The Winograd tile transforms compiled with -mavx512f -mavx512bw -mavx512vl -mavx512dq -mavx2
// -mfma (CMakeLists.txt): see winograd_transforms.h. Without those flags (a compiler not targeting
// x86-64) this level is the generic code.
#include "models/kernels/winograd_transforms.h"

#if defined(__AVX512F__)
#define DEFOM_WINOGRAD_LEVEL avx512
#include "models/kernels/winograd_transforms_impl.h"
#endif

namespace defom::models::winograd {
#if defined(__AVX512F__)
const Transforms& avx512_transforms() { return avx512::kTable; }
#else
const Transforms& avx512_transforms() { return generic_transforms(); }
#endif
}  // namespace defom::models::winograd
