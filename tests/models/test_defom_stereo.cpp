// models/defom_stereo.h beyond the golden parity: how the forward lays out what it hands on.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <optional>

#include "models/cpu_features.h"
#include "models/defom_stereo.h"
#include "models/kernels/winograd_conv.h"

using namespace defom;

namespace {

// The baseline (no DAv2) with the scale update block: both lookups, small and quick.
ModelConfig small_model() {
  ModelConfig cfg;
  cfg.use_defom_context = cfg.use_defom_feature = cfg.depth_init = false;
  cfg.hidden_dims = {32, 32, 32};
  return cfg;
}

}  // namespace

// The lookups' windows are channels-last views (CorrBlock1D::gather); the motion encoder
// receives them in the layout its convolutions run fastest in on this CPU
// (models::preferred_layout): NCHW in an NCHW model where NCHW is the faster layout (AVX2) or
// where its 3x3 convolutions run Winograd (NCHW), channels-last otherwise. Both preferences are
// forced, so every path runs on every host; at 32x64 no convolution is large enough for Winograd
// to be faster (models::winograd_is_faster) unless it is forced everywhere.
TEST(DEFOMStereo, MotionEncoderGetsTheCorrelationInTheFasterLayout) {
  const auto left = torch::rand({1, 3, 32, 64}) * 255;
  const auto right = torch::rand({1, 3, 32, 64}) * 255;
  struct Case {
    WinogradMode winograd;
    bool everywhere;
  };
  for (const auto [winograd, everywhere] :
       {Case{WinogradMode::off, false}, Case{WinogradMode::automatic, false},
        Case{WinogradMode::automatic, true}}) {
    std::optional<models::WinogradEverywhereScope> forced;
    if (everywhere) forced.emplace();
    for (const auto preferred : {models::Layout::kNchw, models::Layout::kChannelsLast}) {
      models::PreferredLayoutScope layout(preferred);
      torch::manual_seed(0);
      auto cfg = small_model();
      cfg.winograd = winograd;
      models::DEFOMStereo model(cfg);
      model->eval();
      torch::NoGradGuard no_grad;
      for (const bool cl_model : {false, true}) {
        if (cl_model) model->to_channels_last();
        models::Trace trace;
        model->forward(left, right, 2, 1, /*test_mode=*/true, &trace);
        // DEFOM_KERNELS=aten turns Winograd off (models/cpu_features.h).
        const bool runs_winograd = !cl_model && winograd != WinogradMode::off && everywhere &&
                                   models::kernel_choice() != models::KernelChoice::kAten;
        const bool want_cl =
            cl_model || (preferred == models::Layout::kChannelsLast && !runs_winograd);
        const auto fmt = want_cl ? at::MemoryFormat::ChannelsLast : at::MemoryFormat::Contiguous;
        for (const char* key : {"iter0.corr", "iter1.corr"}) {  // scale lookup, pyramid lookup
          ASSERT_TRUE(trace.count(key)) << key;
          EXPECT_TRUE(trace.at(key).is_contiguous(fmt))
              << key << " of a " << (cl_model ? "channels-last" : "NCHW") << " model"
              << (runs_winograd ? " with Winograd" : "") << ", preferred "
              << (preferred == models::Layout::kChannelsLast ? "channels-last" : "NCHW")
              << ", sizes " << trace.at(key).sizes() << " strides " << trace.at(key).strides();
        }
      }
    }
  }
}
