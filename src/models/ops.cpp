#include "models/ops.h"

namespace defom::models {

torch::Tensor resize_bilinear_ac(const torch::Tensor& x, int64_t h, int64_t w) {
  return at::upsample_bilinear2d(x, {h, w}, /*align_corners=*/true);
}

}  // namespace defom::models
