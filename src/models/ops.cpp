#include "models/ops.h"

namespace defom::models {

torch::Tensor resize_bilinear_ac(const torch::Tensor& x, int64_t h, int64_t w) {
  return at::upsample_bilinear2d(x, {h, w}, /*align_corners=*/true);
}

bool is_plain_conv(const torch::nn::Conv2dImpl& m, int64_t k) {
  const auto& o = m.options;
  const auto* pad = c10::get_if<torch::ExpandingArray<2>>(&o.padding());
  return pad && (**pad)[0] == k / 2 && (**pad)[1] == k / 2 && (*o.kernel_size())[0] == k &&
         (*o.kernel_size())[1] == k && (*o.stride())[0] == 1 && (*o.stride())[1] == 1 &&
         (*o.dilation())[0] == 1 && (*o.dilation())[1] == 1 && o.groups() == 1 &&
         c10::holds_alternative<torch::enumtype::kZeros>(o.padding_mode());
}

}  // namespace defom::models
