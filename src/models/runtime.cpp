#include "models/runtime.h"

#include <malloc.h>
#include <torch/torch.h>

#include <cstdlib>
#include <iostream>
#include <stdexcept>
#include <thread>

#include "util/huge_pages.h"

namespace defom::models {

bool winograd_applies(const ModelConfig& m, bool channels_last) {
  return m.winograd != WinogradMode::off && m.precision == Precision::fp32 && !channels_last;
}

bool bf16_winograd_applies(const ModelConfig& m) {
  return m.winograd == WinogradMode::automatic && m.precision == Precision::bf16;
}

std::string winograd_note(const ModelConfig& m, bool channels_last) {
  if (winograd_applies(m, channels_last)) return " (Winograd 3x3 convolutions)";
  return bf16_winograd_applies(m) ? " (training's wide 3x3 convolutions by fp32 Winograd)" : "";
}

bool use_channels_last(MemoryFormat setting, const ModelConfig& m) {
  if (setting != MemoryFormat::automatic) return setting == MemoryFormat::channels_last;
  return channels_last_is_faster() && !winograd_applies(m, /*channels_last=*/false);
}

std::string precision_warning(Precision precision) {
  if (precision != Precision::bf16 || cpu_has_bf16_kernels()) return "";
  return "warning: model.precision bf16 on a CPU without AVX-512 (BW/VL/DQ): LibTorch has no "
         "fast bfloat16 convolutions here and falls back to its reference kernels, about 30x "
         "slower than fp32 (the results are still bf16's); use model.precision fp32 on this "
         "machine";
}

void check_precision_runs(Precision precision) {
  if (precision != Precision::bf16 || !bf16_held_out()) return;
  throw std::invalid_argument(
      std::string("model.precision bf16 with oneDNN held to ") + isa_name(host_isa()) +
      " by ONEDNN_MAX_CPU_ISA (or DNNL_MAX_CPU_ISA) on this " + isa_name(cpu_isa()) +
      " CPU: LibTorch sends bf16 convolutions to oneDNN here, and oneDNN has no bf16 kernels "
      "at that level; use model.precision fp32, or unset that variable");
}

void check_precision(Precision precision) {
  check_precision_runs(precision);
  if (const auto w = precision_warning(precision); !w.empty()) std::cerr << w << "\n";
}

std::string configure_runtime(int threads, Precision precision) {
  const std::string cpu = cpu_summary();  // throws for a DEFOM_KERNELS this CPU cannot run
  check_precision(precision);
  std::string malloc_note = "system malloc";
  if (!util::system_malloc_requested()) {
    mallopt(M_MMAP_MAX, 0);
    mallopt(M_TRIM_THRESHOLD, 1 << 30);
    mallopt(M_TOP_PAD, 64 << 20);
    malloc_note = util::heap_uses_transparent_huge_pages()
                      ? "malloc without mmap/trim, transparent huge pages"
                      : "malloc without mmap/trim";
  }
  int n = threads;
  if (n <= 0) {
    if (const char* env = std::getenv("OMP_NUM_THREADS")) n = std::atoi(env);
  }
  if (n <= 0) n = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  torch::set_num_threads(n);
  return std::to_string(n) + " threads, " + malloc_note + ", " + cpu;
}

}  // namespace defom::models
