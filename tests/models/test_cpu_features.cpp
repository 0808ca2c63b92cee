// models/cpu_features.h: the ISA levels against the kernel's own account of the CPU
// (/proc/cpuinfo), the forced kernel choice and layout, and DEFOM_KERNELS.
#include <gtest/gtest.h>

#include <algorithm>
#include <cctype>
#include <cstdlib>
#include <fstream>
#include <set>
#include <sstream>
#include <stdexcept>
#include <string>

#include "models/cpu_features.h"
#include "models/kernels/onednn_gemm.h"
#include "models/kernels/winograd_transforms.h"

using namespace defom::models;

namespace {

// The flags of the first processor in /proc/cpuinfo (empty when there is none).
std::set<std::string> proc_cpu_flags() {
  std::ifstream in("/proc/cpuinfo");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("flags", 0) != 0) continue;
    std::istringstream words(line.substr(line.find(':') + 1));
    std::set<std::string> flags;
    for (std::string w; words >> w;) flags.insert(w);
    return flags;
  }
  return {};
}

// The level ONEDNN_MAX_CPU_ISA (else DNNL_MAX_CPU_ISA) holds oneDNN to, read here from the
// variable's documented values (oneDNN's CPU dispatcher control), independently of the library's
// own answer; kAvx512CoreBf16 (no hold) when unset or not one of them.
Isa onednn_hold_from_environment() {
  const char* env = std::getenv("ONEDNN_MAX_CPU_ISA");
  if (!env || !*env) env = std::getenv("DNNL_MAX_CPU_ISA");
  std::string v = env ? env : "";
  for (auto& ch : v) ch = static_cast<char>(std::toupper(static_cast<unsigned char>(ch)));
  if (v == "SSE41" || v == "AVX") return Isa::kBaseline;
  if (v == "AVX2" || v == "AVX2_VNNI" || v == "AVX512_MIC" || v == "AVX512_MIC_4OPS")
    return Isa::kAvx2;
  if (v == "AVX512_CORE" || v == "AVX512_CORE_VNNI") return Isa::kAvx512Core;
  return Isa::kAvx512CoreBf16;
}

}  // namespace

// An independent reading of the CPU (the kernel's, not the compiler's cpuid builtins) gives the
// same level.
TEST(CpuFeatures, HostLevelMatchesProcCpuinfo) {
  const auto flags = proc_cpu_flags();
  if (flags.empty()) GTEST_SKIP() << "no flags line in /proc/cpuinfo";
  const auto has = [&](const char* f) { return flags.count(f) > 0; };
  Isa want = Isa::kBaseline;
  if (has("avx2") && has("fma")) want = Isa::kAvx2;
  if (want == Isa::kAvx2 && has("avx512f") && has("avx512bw") && has("avx512vl") && has("avx512dq"))
    want = Isa::kAvx512Core;
  if (want == Isa::kAvx512Core && has("avx512_bf16")) want = Isa::kAvx512CoreBf16;
  EXPECT_EQ(isa_name(cpu_isa()), std::string(isa_name(want)));
  // A process whose oneDNN is held lower runs at that level (CTest runs this test once more with
  // ONEDNN_MAX_CPU_ISA=AVX2: tests/CMakeLists.txt).
  if (have_onednn_sgemm()) want = std::min(want, onednn_hold_from_environment());
  std::cout << "host: " << cpu_summary() << "\n";
  EXPECT_EQ(isa_name(host_isa()), std::string(isa_name(want)));
  EXPECT_EQ(cpu_summary().find("held there") != std::string::npos, host_isa() != cpu_isa());
  EXPECT_TRUE(host_has(Isa::kBaseline));
  EXPECT_EQ(host_has(Isa::kAvx512Core), want >= Isa::kAvx512Core);
  EXPECT_EQ(can_run(KernelChoice::kAvx512), want >= Isa::kAvx512Core);
  // The preferred layout and our kernels' variant follow the level (unforced).
  EXPECT_EQ(preferred_layout() == Layout::kChannelsLast, want >= Isa::kAvx512Core);
  if (kernel_choice() == KernelChoice::kAuto) {
    const KernelPath path = want >= Isa::kAvx512Core ? KernelPath::kAvx512
                            : want >= Isa::kAvx2     ? KernelPath::kAvx2
                                                     : KernelPath::kGeneric;
    EXPECT_EQ(kernel_path_name(winograd::transforms_path()), std::string(kernel_path_name(path)));
  }
}

TEST(CpuFeatures, ChoicesParseAndName) {
  for (auto c :
       {KernelChoice::kAuto, KernelChoice::kAten, KernelChoice::kGeneric, KernelChoice::kAvx512})
    EXPECT_EQ(parse_kernel_choice(kernel_choice_name(c)), c);
  try {
    parse_kernel_choice("avx1024");
    FAIL() << "parsed";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("'avx1024'"), std::string::npos) << e.what();
  }
}

// Scopes force the choice and the layout, nest, and restore what was there before.
TEST(CpuFeatures, ScopesForceAndRestore) {
  const auto outer_choice = kernel_choice();
  const auto outer_layout = preferred_layout();
  {
    KernelsScope aten(KernelChoice::kAten);
    EXPECT_EQ(kernel_choice(), KernelChoice::kAten);
    {
      KernelsScope generic(KernelChoice::kGeneric);
      EXPECT_EQ(kernel_choice(), KernelChoice::kGeneric);
    }
    EXPECT_EQ(kernel_choice(), KernelChoice::kAten);
    for (auto l : {Layout::kNchw, Layout::kChannelsLast}) {
      PreferredLayoutScope layout(l);
      EXPECT_EQ(preferred_layout(), l);
    }
  }
  EXPECT_EQ(kernel_choice(), outer_choice);
  EXPECT_EQ(preferred_layout(), outer_layout);
  if (can_run(KernelChoice::kAvx512)) {
    KernelsScope avx512(KernelChoice::kAvx512);
    EXPECT_EQ(kernel_choice(), KernelChoice::kAvx512);
  } else {
    EXPECT_THROW(KernelsScope(KernelChoice::kAvx512), std::invalid_argument);
    EXPECT_EQ(kernel_choice(), outer_choice);
  }
}

// DEFOM_KERNELS sets the choice when no scope does. CTest runs this test with DEFOM_KERNELS set
// to aten, to avx512 and to an unknown value (tests/CMakeLists.txt); unset, the choice is auto.
TEST(CpuFeatures, EnvironmentSetsTheChoice) {
  const char* env = std::getenv("DEFOM_KERNELS");
  const std::string value = env ? env : "";
  std::cout << "DEFOM_KERNELS='" << value << "'\n";
  if (value.empty()) {
    EXPECT_EQ(kernel_choice(), KernelChoice::kAuto);
    return;
  }
  KernelChoice want;
  try {
    want = parse_kernel_choice(value);
  } catch (const std::invalid_argument&) {
    try {
      kernel_choice();
      FAIL() << "DEFOM_KERNELS=" << value << " accepted";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("DEFOM_KERNELS"), std::string::npos) << e.what();
    }
    return;
  }
  if (!can_run(want)) {
    EXPECT_THROW(kernel_choice(), std::invalid_argument) << "this CPU cannot run " << value;
    return;
  }
  EXPECT_EQ(kernel_choice(), want);
  KernelsScope scoped(KernelChoice::kGeneric);  // a scope still overrides it
  EXPECT_EQ(kernel_choice(), KernelChoice::kGeneric);
}
