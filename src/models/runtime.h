// Process settings the model runs best with on CPU; every binary calls configure_runtime() first.
#pragma once

#include <string>

namespace defom::models {

// - Intra-op threads: `threads` if > 0, else OMP_NUM_THREADS if set, else every core (the
//   OpenMP default here can be 1 under some affinity setups).
// - glibc malloc keeps freed memory for reuse (no mmap per large tensor, no trimming): on
//   machines where page faults are expensive this halves the time of memory-bound ops, as
//   every activation would otherwise be freshly mapped. Set DEFOM_SYSTEM_MALLOC=1 to skip.
// - model.precision bf16 on a CPU without cpu_has_bf16_kernels(): a warning on stderr (it runs,
//   correctly, but far slower than fp32; see precision_warning).
// Returns a one-line description for logs.
std::string configure_runtime(int threads = 0, const std::string& precision = "fp32");

// Whether LibTorch runs bfloat16 convolutions and matrix products through oneDNN on this CPU:
// LibTorch 1.13 does so only with AVX-512 BW, VL and DQ (its mkldnn_bf16_device_check). Without
// them model.precision bf16 falls to ATen's reference kernels: measured on a 2-core AVX2 host,
// a quickstart training step took 52 s in bf16 against 1.6 s in fp32.
bool cpu_has_bf16_kernels();

// Whether channels-last convolutions are the faster memory format on this CPU: with AVX-512
// (F, BW, VL, DQ: oneDNN's avx512_core kernels). Measured on a 2-core AVX2-only host, NCHW is
// the faster one there: a 544x960 forward 32.3 s NCHW against 39.6 s channels-last, a
// quickstart training step 1.6-1.7 s against 1.9 s; on a 2-core AVX-512 host channels-last was
// about 3x faster in training and the inference default.
bool channels_last_is_faster();

// train.channels_last ("false" | "true" | "auto") resolved on this CPU.
bool use_channels_last(const std::string& setting);

// The warning configure_runtime prints for `precision` on this CPU ("" when there is none).
std::string precision_warning(const std::string& precision);

}  // namespace defom::models
