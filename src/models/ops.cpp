#include "models/ops.h"

#include "models/kernels/avg_pool.h"

namespace defom::models {

namespace {
// f(x), a bf16 x through fp32 (models/ops.h).
template <typename F>
torch::Tensor with_fp32_accumulation(const torch::Tensor& x, const F& f) {
  if (x.scalar_type() != torch::kBFloat16) return f(x);
  return f(x.to(torch::kFloat32)).to(torch::kBFloat16);
}
}  // namespace

torch::Tensor resize_bilinear_ac(const torch::Tensor& x, int64_t h, int64_t w) {
  return with_fp32_accumulation(x, [&](const torch::Tensor& t) {
    return at::upsample_bilinear2d(t, {h, w}, /*align_corners=*/true);
  });
}

torch::Tensor pool2x(const torch::Tensor& x) {
  return with_fp32_accumulation(x, [](const torch::Tensor& t) { return avg_pool3x3s2(t); });
}

}  // namespace defom::models
