#include "models/cpu_features.h"

#include <algorithm>
#include <atomic>
#include <cstdlib>
#include <stdexcept>

#if DEFOM_HAVE_DNNL_SGEMM
// oneDNN's C API (the libdnnl LibTorch runs its convolutions on): dnnl_cpu_isa_t, an int.
extern "C" int dnnl_get_effective_cpu_isa(void);
#endif

namespace defom::models {

namespace {

Isa detect_cpu_isa() {
  __builtin_cpu_init();
  if (!(__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma"))) return Isa::kBaseline;
  if (!(__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
        __builtin_cpu_supports("avx512vl") && __builtin_cpu_supports("avx512dq")))
    return Isa::kAvx2;
  if (!__builtin_cpu_supports("avx512bf16")) return Isa::kAvx512Core;
  return Isa::kAvx512CoreBf16;
}

// The level oneDNN dispatches to at most (its dnnl_cpu_isa_t: ONEDNN_MAX_CPU_ISA or
// DNNL_MAX_CPU_ISA, read by oneDNN itself, capped by the CPU), as an Isa; kAvx512CoreBf16 where
// nothing holds it lower, or without oneDNN.
Isa onednn_isa() {
#if DEFOM_HAVE_DNNL_SGEMM
  const int isa = dnnl_get_effective_cpu_isa();
  if (isa == 0) return Isa::kAvx512CoreBf16;                // dnnl_cpu_isa_all
  if (isa < 0x7) return Isa::kBaseline;                     // sse41, avx
  if (isa == 0x27 || isa == 0x67) return Isa::kAvx512Core;  // avx512_core, its vnni
  // avx512_core_bf16 (0xe7) and what contains it (amx: 0x3e7): the top level; avx2 (0x7),
  // avx2_vnni (0x407) and the Xeon Phi subsets (0xf, 0x1f: AVX-512 without BW/VL/DQ): AVX2.
  return (isa & 0xe7) == 0xe7 ? Isa::kAvx512CoreBf16 : Isa::kAvx2;
#else
  return Isa::kAvx512CoreBf16;
#endif
}

// Refuses a kernel choice this CPU cannot run; `what` names where the choice came from.
void require_runnable(KernelChoice c, const std::string& what) {
  if (!can_run(c))
    throw std::invalid_argument(what + ": this process runs at " + isa_name(host_isa()) +
                                " and cannot run it");
}

// -1: no scope; otherwise the forced enum value.
std::atomic<int> forced_kernels{-1};
std::atomic<int> forced_layout{-1};

KernelChoice env_kernel_choice() {
  static const KernelChoice choice = [] {
    const char* env = std::getenv("DEFOM_KERNELS");
    if (!env || !*env) return KernelChoice::kAuto;
    KernelChoice c;
    try {
      c = parse_kernel_choice(env);
    } catch (const std::invalid_argument& e) {
      throw std::invalid_argument(std::string("DEFOM_KERNELS: ") + e.what());
    }
    require_runnable(c, std::string("DEFOM_KERNELS=") + env);
    return c;
  }();
  return choice;
}

}  // namespace

const char* isa_name(Isa isa) {
  switch (isa) {
    case Isa::kBaseline:
      return "baseline";
    case Isa::kAvx2:
      return "avx2";
    case Isa::kAvx512Core:
      return "avx512_core";
    case Isa::kAvx512CoreBf16:
      return "avx512_core_bf16";
  }
  return "?";
}

Isa cpu_isa() {
  static const Isa isa = detect_cpu_isa();
  return isa;
}

Isa host_isa() {
  static const Isa isa = std::min(cpu_isa(), onednn_isa());
  return isa;
}

const char* kernel_choice_name(KernelChoice c) {
  switch (c) {
    case KernelChoice::kAuto:
      return "auto";
    case KernelChoice::kAten:
      return "aten";
    case KernelChoice::kGeneric:
      return "generic";
    case KernelChoice::kAvx512:
      return "avx512";
  }
  return "?";
}

KernelChoice parse_kernel_choice(const std::string& s) {
  for (auto c :
       {KernelChoice::kAuto, KernelChoice::kAten, KernelChoice::kGeneric, KernelChoice::kAvx512})
    if (s == kernel_choice_name(c)) return c;
  throw std::invalid_argument("unknown kernel choice '" + s +
                              "' (use auto, aten, generic or avx512)");
}

bool can_run(KernelChoice c) { return c != KernelChoice::kAvx512 || host_has(Isa::kAvx512Core); }

KernelChoice kernel_choice() {
  const int f = forced_kernels.load();
  return f >= 0 ? static_cast<KernelChoice>(f) : env_kernel_choice();
}

const char* kernel_path_name(KernelPath p) {
  switch (p) {
    case KernelPath::kAten:
      return "aten";
    case KernelPath::kGeneric:
      return "generic";
    case KernelPath::kAvx2:
      return "avx2";
    case KernelPath::kAvx512:
      return "avx512";
  }
  return "?";
}

KernelsScope::KernelsScope(KernelChoice c) : previous_(forced_kernels.load()) {
  require_runnable(c, std::string("kernel choice ") + kernel_choice_name(c));
  forced_kernels.store(static_cast<int>(c));
}
KernelsScope::~KernelsScope() { forced_kernels.store(previous_); }

Layout preferred_layout() {
  const int f = forced_layout.load();
  if (f >= 0) return static_cast<Layout>(f);
  return host_has(Isa::kAvx512Core) ? Layout::kChannelsLast : Layout::kNchw;
}

PreferredLayoutScope::PreferredLayoutScope(Layout layout) : previous_(forced_layout.load()) {
  forced_layout.store(static_cast<int>(layout));
}
PreferredLayoutScope::~PreferredLayoutScope() { forced_layout.store(previous_); }

std::string cpu_summary() {
  std::string held;
  if (host_isa() != cpu_isa())
    held =
        std::string(" (oneDNN held there by ONEDNN_MAX_CPU_ISA or DNNL_MAX_CPU_ISA; the CPU is ") +
        isa_name(cpu_isa()) + ")";
  return std::string(isa_name(host_isa())) + held + " (kernels " +
         kernel_choice_name(kernel_choice()) + ", layout " +
         (preferred_layout() == Layout::kChannelsLast ? "channels-last" : "NCHW") + ")";
}

}  // namespace defom::models
