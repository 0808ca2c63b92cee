// The Winograd tile transforms compiled with -mavx2 -mfma (CMakeLists.txt): see
// winograd_transforms.h. Without those flags (a compiler not targeting x86-64) this level is the
// generic code.
#include "models/kernels/winograd_transforms.h"

#if defined(__AVX2__)
#define DEFOM_WINOGRAD_LEVEL avx2
#include "models/kernels/winograd_transforms_impl.h"
#endif

namespace defom::models::winograd {
#if defined(__AVX2__)
const Transforms& avx2_transforms() { return avx2::kTable; }
#else
const Transforms& avx2_transforms() { return generic_transforms(); }
#endif
}  // namespace defom::models::winograd
