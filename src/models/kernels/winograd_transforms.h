// The tile transforms of the Winograd convolution F(4x4, 3x3) (winograd_conv.cpp): the
// memory-bound passes between the image planes and the 36 frequency planes of the batched
// products. Compiled once per instruction-set level, each in its own file with that level's
// compiler flags (winograd_transforms_{generic,avx2,avx512}.cpp include
// winograd_transforms_impl.h), and chosen at run time from the CPU (models/cpu_features.h), so one
// binary runs its AVX-512 code on AVX-512 hosts, its AVX2 code on AVX2 hosts and SSE2 elsewhere.
// (GCC's target_clones("arch=haswell") dispatches on the CPU model, not its features: it ran the
// SSE2 clone on every CPU but an Intel Haswell, and its callees were SSE2 everywhere.)
// Torch-free: raw float planes in, raw float planes out.
#pragma once

#include <cstdint>

#include "models/cpu_features.h"

namespace defom::models::winograd {

constexpr int64_t kTile = 4;    // output tile (m)
constexpr int64_t kIn = 6;      // input tile (m + r - 1)
constexpr int64_t kFreq = 36;   // transformed tile entries
constexpr int64_t kLanes = 16;  // tiles per block of the streamed stores (64 bytes)

// The tiles: 4x4 output tiles, th x tw per image of H x W; "tile rows" r = n th + ty run over the
// batch of N.
struct Geometry {
  int64_t N, H, W, th, tw;
  int64_t rows() const { return N * th; }
};

// One tile row of one plane at a time; `fs` is the stride between frequency planes, `scratch`
// a buffer of the *_scratch(g) floats below, private to the calling thread.
struct Transforms {
  // V[f * fs + j] = (B^T d B)[f] for the 6x6 input tile d of tile j of row ty of `plane`
  // (rows and columns 4 t - 1 .. 4 t + 4, zero padding). `stream`: write V's 64-byte-aligned
  // blocks with non-temporal stores (the caller fences before V is read).
  void (*input_row)(const float* plane, const Geometry& g, int64_t ty, float* V, int64_t fs,
                    bool stream, float* scratch);
  // Row ty of the output plane: y = A^T M A + bias for the row's tiles, cropped to H x W.
  void (*output_row)(const float* M, int64_t fs, const Geometry& g, int64_t ty, float bias,
                     float* plane, float* scratch);
  // The output transform's adjoint: dM[f * fs + j] = (A gy A^T)[f] for the 4x4 tile of gy
  // (zero outside the image).
  void (*output_adjoint_row)(const float* plane, const Geometry& g, int64_t ty, float* dM,
                             int64_t fs, bool stream, float* scratch);
  // The input transform's adjoint, into the input gradient's plane: B dV B^T for the row's tiles,
  // added where neighbouring tiles overlap. Writes rows 4 ty .. 4 ty + 4 and adds to rows
  // 4 ty - 1 and 4 ty (tile row ty - 1's share): call it for a plane's tile rows in order.
  void (*input_adjoint_row)(const float* dV, int64_t fs, const Geometry& g, int64_t ty,
                            float* plane, float* scratch);
};

// (the row buffers' last block reads up to kLanes floats past them)
inline int64_t input_row_scratch(const Geometry& g) {
  return kIn * kTile * (g.tw + 1) + kIn * kIn * g.tw + kLanes;
}
inline int64_t output_row_scratch(const Geometry& g) { return (kIn + kTile) * kTile * g.tw; }
inline int64_t output_adjoint_row_scratch(const Geometry& g) {
  return kTile * kTile * g.tw + kTile * kIn * g.tw + kLanes;
}
inline int64_t input_adjoint_row_scratch(const Geometry& g) {
  return kFreq * g.tw + 1 + kIn * (g.tw + 2);
}

// The variants: kGeneric (the x86-64 baseline, SSE2), kAvx2 (AVX2 + FMA), kAvx512 (AVX-512 F, BW,
// VL, DQ). A variant this CPU cannot run is refused (std::invalid_argument).
const Transforms& transforms(KernelPath path);

// The variant in force on this thread: a TransformsScope's, else from kernel_choice() (generic:
// kGeneric; avx512: kAvx512; auto and aten: the highest level host_isa() has).
KernelPath transforms_path();

// Forces a variant on this thread (tests run every one the CPU has). The variant is read in the
// calling thread, before the work is spread over LibTorch's threads.
class TransformsScope {
 public:
  explicit TransformsScope(KernelPath path);
  ~TransformsScope();
  TransformsScope(const TransformsScope&) = delete;
  TransformsScope& operator=(const TransformsScope&) = delete;

 private:
  int previous_;
};

// Each variant's table, defined in its own file (the AVX ones fall back to the generic code
// where the compiler targets no x86-64).
const Transforms& generic_transforms();
const Transforms& avx2_transforms();
const Transforms& avx512_transforms();

}  // namespace defom::models::winograd
