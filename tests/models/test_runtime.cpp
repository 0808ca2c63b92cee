// models/runtime.h: the process settings, and the warning for bf16 on a CPU whose LibTorch
// kernels for it are the slow reference ones.
#include <gtest/gtest.h>

#include <stdexcept>

#include "models/runtime.h"

using namespace defom;

TEST(Runtime, WarnsOfBf16OnlyWithoutItsKernels) {
  EXPECT_EQ(models::precision_warning(Precision::fp32), "");
  const auto w = models::precision_warning(Precision::bf16);
  EXPECT_EQ(w.empty(), models::cpu_has_bf16_kernels()) << w;
  if (!w.empty()) {
    EXPECT_NE(w.find("model.precision bf16"), std::string::npos) << w;
    EXPECT_NE(w.find("fp32"), std::string::npos) << w;
  }
}

// auto follows the preferred layout, forced both ways so that both answers are seen here.
TEST(Runtime, ResolvesTheTrainingLayout) {
  for (const auto layout : {models::Layout::kNchw, models::Layout::kChannelsLast}) {
    models::PreferredLayoutScope forced(layout);
    const bool cl = layout == models::Layout::kChannelsLast;
    EXPECT_EQ(models::channels_last_is_faster(), cl);
    EXPECT_EQ(models::use_channels_last(MemoryFormat::automatic), cl);
    EXPECT_FALSE(models::use_channels_last(MemoryFormat::nchw));
    EXPECT_TRUE(models::use_channels_last(MemoryFormat::channels_last));
  }
}

TEST(Runtime, DescribesTheCpu) {
  const auto line = models::configure_runtime(2);
  EXPECT_NE(line.find(models::isa_name(models::host_isa())), std::string::npos) << line;
}
