// Process settings the model runs best with on CPU; every binary calls configure_runtime() first.
#pragma once

#include <string>

#include "io/config.h"
#include "models/cpu_features.h"

namespace defom::models {

// - Intra-op threads: `threads` if > 0, else OMP_NUM_THREADS if set, else every core (the
//   OpenMP default here can be 1 under some affinity setups).
// - glibc malloc keeps freed memory for reuse (no mmap per large tensor, the heap trimmed only
//   where more than 1 GiB is free at its top): every activation would otherwise be freshly
//   mapped, a page fault per page, which memory-bound ops pay for on machines where faults are
//   expensive. Set DEFOM_SYSTEM_MALLOC=1 to skip.
// - model.precision bf16 on a CPU without cpu_has_bf16_kernels(): a warning on stderr (it runs,
//   correctly, but far slower than fp32; see precision_warning); where bf16_held_out(), an
//   error (check_precision_runs).
// - DEFOM_KERNELS (models/cpu_features.h) is read and checked here, so that a value this CPU
//   cannot run stops the binary at start.
// Returns a one-line description for logs.
std::string configure_runtime(int threads = 0, Precision precision = Precision::fp32);

// Whether LibTorch runs bfloat16 convolutions and matrix products through oneDNN on this CPU:
// LibTorch 1.13 does so only with AVX-512 BW, VL and DQ (its mkldnn_bf16_device_check, our
// Isa::kAvx512Core). Without them model.precision bf16 falls to ATen's reference kernels, an
// order of magnitude slower than fp32.
inline bool cpu_has_bf16_kernels() { return host_has(Isa::kAvx512Core); }

// Whether oneDNN is held below avx512_core (ONEDNN_MAX_CPU_ISA, DNNL_MAX_CPU_ISA) on a CPU that
// has it: LibTorch 1.13 decides from the CPU alone to send bf16 convolutions to oneDNN, which
// then has no kernel for them ("could not create a primitive descriptor iterator"). bf16 cannot
// run in such a process.
inline bool bf16_held_out() {
  return cpu_isa() >= Isa::kAvx512Core && host_isa() < Isa::kAvx512Core;
}

// Whether channels-last is the memory format the model's convolutions run fastest in here
// (preferred_layout(), which a PreferredLayoutScope can force).
inline bool channels_last_is_faster() { return preferred_layout() == Layout::kChannelsLast; }

// Whether model.winograd (false | true | auto) runs in a model of config `m`, in channels-last
// (`channels_last`) or NCHW: Winograd F(4x4, 3x3) is an fp32 algorithm on NCHW tensors.
bool winograd_applies(const ModelConfig& m, bool channels_last);
// Whether a bf16 model (model.precision bf16) trains its wide 3x3 convolutions by fp32 Winograd
// where that beats oneDNN's bf16 direct kernel (winograd_beats_bf16, in either layout; a forward
// without autograd keeps bf16: conv3x3): under model.winograd auto; false keeps every
// convolution bf16, true is refused for bf16.
bool bf16_winograd_applies(const ModelConfig& m);
// " (Winograd 3x3 convolutions)" where winograd_applies, " (training's wide 3x3 convolutions by
// fp32 Winograd)" where bf16_winograd_applies, else "": what the logs and reports add after the
// precision.
std::string winograd_note(const ModelConfig& m, bool channels_last);

// A layout setting (train.channels_last: false | true | auto) resolved on this CPU for a model
// of config `m`. auto takes channels-last where its direct convolutions are the faster ones
// (channels_last_is_faster) unless the model would run Winograd in NCHW, which beats them
// (docs/performance.md). Inference (infer::Predictor, defom_bench) resolves auto.
bool use_channels_last(MemoryFormat setting, const ModelConfig& m);

// The warning configure_runtime prints for `precision` on this CPU ("" when there is none).
std::string precision_warning(Precision precision);

// Throws std::invalid_argument for model.precision bf16 where bf16_held_out(), naming the
// variable and what to do.
void check_precision_runs(Precision precision);

// What a binary does once it knows the precision: check_precision_runs, then precision_warning
// on stderr (configure_runtime calls it; defom_eval again once it has read its config).
void check_precision(Precision precision);

}  // namespace defom::models
