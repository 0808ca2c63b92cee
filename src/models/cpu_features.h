// What this CPU can run, in the instruction-set levels that oneDNN and our kernels dispatch on,
// and the one switch that forces a hand-written kernel's variant (DEFOM_KERNELS, KernelsScope).
// Every dispatch decision and every test that depends on the CPU asks this module.
#pragma once

#include <string>

namespace defom::models {

// Instruction-set levels, each a superset of the one before.
enum class Isa {
  kBaseline,        // x86-64 without AVX2 + FMA
  kAvx2,            // AVX2 + FMA: oneDNN's avx2 convolution kernels
  kAvx512Core,      // + AVX-512 F, BW, VL, DQ: oneDNN's avx512_core kernels, LibTorch 1.13's
                    //   oneDNN bf16 path (mkldnn_bf16_device_check), our AVX-512 softmax
  kAvx512CoreBf16,  // + AVX512_BF16: oneDNN's native bf16 dot products (avx512_core_bf16)
};

// "baseline", "avx2", "avx512_core", "avx512_core_bf16".
const char* isa_name(Isa isa);

// The highest level this CPU has (detected once).
Isa cpu_isa();

// The level this process runs at: cpu_isa(), or lower where oneDNN is held lower
// (ONEDNN_MAX_CPU_ISA=AVX2 or DNNL_MAX_CPU_ISA, which oneDNN reads; dnnl_get_effective_cpu_isa).
// Every decision follows it, so that a process held to AVX2 on an AVX-512 CPU runs what an AVX2
// host runs: oneDNN's AVX2 kernels, NCHW as the faster layout, our kernels' AVX2 variants, ATen
// where ours need AVX-512 (docs/performance.md measures an AVX2 host's ratios this way).
Isa host_isa();
inline bool host_has(Isa level) { return host_isa() >= level; }

// Which variant of our hand-written kernels (models/kernels/) may run:
// - kAuto: each kernel's fastest variant that this CPU runs (the default);
// - kAten: none of them: every kernel runs its ATen fallback (Winograd: the direct convolution);
// - kGeneric: our kernels, but none of their ISA-specific paths (the AVX-512 softmax falls
//   back to ATen, which is its generic path);
// - kAvx512: our kernels with their AVX-512 paths required (refused on a CPU without them).
enum class KernelChoice { kAuto, kAten, kGeneric, kAvx512 };

// "auto", "aten", "generic", "avx512"; parse throws std::invalid_argument naming the value.
const char* kernel_choice_name(KernelChoice c);
KernelChoice parse_kernel_choice(const std::string& s);

// Whether this CPU can run `c` (kAvx512 needs Isa::kAvx512Core; the others run anywhere).
bool can_run(KernelChoice c);

// The choice in force: the innermost KernelsScope, else the environment variable DEFOM_KERNELS
// (read once; unset = auto), else kAuto. A DEFOM_KERNELS this CPU cannot run, or cannot parse,
// throws std::invalid_argument on first use, naming the variable.
KernelChoice kernel_choice();

// What one call of a hand-written kernel runs, as decided from kernel_choice() and its inputs.
enum class KernelPath { kAten, kGeneric, kAvx2, kAvx512 };
const char* kernel_path_name(KernelPath p);

// Forces a kernel choice process-wide while it exists (tests; not thread-scoped, since kernels
// run on LibTorch's worker threads). Throws std::invalid_argument where !can_run(c).
class KernelsScope {
 public:
  explicit KernelsScope(KernelChoice c);
  ~KernelsScope();
  KernelsScope(const KernelsScope&) = delete;
  KernelsScope& operator=(const KernelsScope&) = delete;

 private:
  int previous_;
};

// The memory format the model's convolutions run fastest in on this CPU: channels-last with
// avx512_core (oneDNN's fast channels-last kernels), NCHW otherwise (on AVX2 its channels-last
// kernels are the slower ones).
enum class Layout { kNchw, kChannelsLast };
Layout preferred_layout();

// Forces preferred_layout() process-wide while it exists (tests, benchmarks).
class PreferredLayoutScope {
 public:
  explicit PreferredLayoutScope(Layout layout);
  ~PreferredLayoutScope();
  PreferredLayoutScope(const PreferredLayoutScope&) = delete;
  PreferredLayoutScope& operator=(const PreferredLayoutScope&) = delete;

 private:
  int previous_;
};

// One line for logs and test output: "avx512_core_bf16 (kernels auto, layout channels-last)".
std::string cpu_summary();

}  // namespace defom::models
