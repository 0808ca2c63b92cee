// The Winograd tile transforms for the x86-64 baseline (SSE2): see winograd_transforms.h.
#define DEFOM_WINOGRAD_LEVEL generic
#include "models/kernels/winograd_transforms_impl.h"

namespace defom::models::winograd {
const Transforms& generic_transforms() { return generic::kTable; }
}  // namespace defom::models::winograd

// The dispatch (compiled for the baseline like the code above).
#include <stdexcept>
#include <string>

namespace defom::models::winograd {

namespace {
thread_local int t_forced = -1;

Isa isa_of(KernelPath path) {
  switch (path) {
    case KernelPath::kAvx2:
      return Isa::kAvx2;
    case KernelPath::kAvx512:
      return Isa::kAvx512Core;
    default:
      return Isa::kBaseline;
  }
}

void check_runs(KernelPath path) {
  if (path == KernelPath::kAten)
    throw std::invalid_argument("the Winograd transforms have no ATen variant");
  if (!host_has(isa_of(path)))
    throw std::invalid_argument(std::string("the Winograd transforms' ") + kernel_path_name(path) +
                                " variant needs " + isa_name(isa_of(path)) +
                                ", which this CPU does not have (" + isa_name(host_isa()) + ")");
}
}  // namespace

const Transforms& transforms(KernelPath path) {
  check_runs(path);
  switch (path) {
    case KernelPath::kAvx512:
      return avx512_transforms();
    case KernelPath::kAvx2:
      return avx2_transforms();
    default:
      return generic_transforms();
  }
}

KernelPath transforms_path() {
  if (t_forced >= 0) return static_cast<KernelPath>(t_forced);
  switch (kernel_choice()) {
    case KernelChoice::kGeneric:
      return KernelPath::kGeneric;
    case KernelChoice::kAvx512:
      return KernelPath::kAvx512;
    default:
      return host_has(Isa::kAvx512Core) ? KernelPath::kAvx512
             : host_has(Isa::kAvx2)     ? KernelPath::kAvx2
                                        : KernelPath::kGeneric;
  }
}

TransformsScope::TransformsScope(KernelPath path) : previous_(t_forced) {
  check_runs(path);
  t_forced = static_cast<int>(path);
}
TransformsScope::~TransformsScope() { t_forced = previous_; }

}  // namespace defom::models::winograd
