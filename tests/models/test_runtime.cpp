// models/runtime.h: the process settings, and the warning for bf16 on a CPU whose LibTorch
// kernels for it are the slow reference ones.
#include <gtest/gtest.h>

#include <iostream>
#include <stdexcept>
#include <string>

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

// bf16 is refused, naming the variable, exactly where oneDNN is held below the level whose bf16
// kernels LibTorch expects (CTest runs this test once more with ONEDNN_MAX_CPU_ISA=AVX2); fp32
// always runs.
TEST(Runtime, RefusesBf16WhereOneDnnIsHeldBelowIt) {
  EXPECT_EQ(models::bf16_held_out(), models::cpu_isa() >= models::Isa::kAvx512Core &&
                                         models::host_isa() < models::Isa::kAvx512Core);
  EXPECT_NO_THROW(models::check_precision_runs(Precision::fp32));
  if (!models::bf16_held_out()) {
    EXPECT_NO_THROW(models::check_precision_runs(Precision::bf16));
    return;
  }
  try {
    models::check_precision_runs(Precision::bf16);
    ADD_FAILURE() << "bf16 accepted with oneDNN held to " << models::isa_name(models::host_isa());
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("ONEDNN_MAX_CPU_ISA"), std::string::npos) << e.what();
    std::cout << "refused: " << e.what() << "\n";
  }
}

// auto follows the preferred layout, forced both ways so that both answers are seen here,
// except that a model running Winograd stays NCHW (its NCHW convolutions beat channels-last
// direct ones where channels-last is the faster direct layout).
TEST(Runtime, ResolvesTheLayout) {
  ModelConfig direct;
  direct.winograd = WinogradMode::off;
  ModelConfig winograd;  // model.winograd auto, fp32
  ModelConfig bf16;
  bf16.precision = Precision::bf16;  // auto Winograd does not run in bf16
  for (const auto layout : {models::Layout::kNchw, models::Layout::kChannelsLast}) {
    models::PreferredLayoutScope forced(layout);
    const bool cl = layout == models::Layout::kChannelsLast;
    EXPECT_EQ(models::channels_last_is_faster(), cl);
    EXPECT_EQ(models::use_channels_last(MemoryFormat::automatic, direct), cl);
    EXPECT_EQ(models::use_channels_last(MemoryFormat::automatic, bf16), cl);
    EXPECT_FALSE(models::use_channels_last(MemoryFormat::automatic, winograd));
    for (const auto& m : {direct, winograd, bf16}) {
      EXPECT_FALSE(models::use_channels_last(MemoryFormat::nchw, m));
      EXPECT_TRUE(models::use_channels_last(MemoryFormat::channels_last, m));
    }
  }
}

// model.winograd runs in fp32 NCHW models only, under true and auto alike.
TEST(Runtime, ResolvesWinograd) {
  for (const auto mode : {WinogradMode::off, WinogradMode::on, WinogradMode::automatic}) {
    ModelConfig m;
    m.winograd = mode;
    EXPECT_EQ(models::winograd_applies(m, /*channels_last=*/false), mode != WinogradMode::off)
        << to_string(mode);
    EXPECT_FALSE(models::winograd_applies(m, /*channels_last=*/true)) << to_string(mode);
    EXPECT_FALSE(models::bf16_winograd_applies(m)) << to_string(mode);
    m.precision = Precision::bf16;
    EXPECT_FALSE(models::winograd_applies(m, /*channels_last=*/false)) << to_string(mode);
    // a bf16 model: its wide convolutions by fp32 Winograd under auto only, in either layout
    EXPECT_EQ(models::bf16_winograd_applies(m), mode == WinogradMode::automatic) << to_string(mode);
    EXPECT_EQ(models::winograd_note(m, /*channels_last=*/true),
              mode == WinogradMode::automatic
                  ? " (training's wide 3x3 convolutions by fp32 Winograd)"
                  : "")
        << to_string(mode);
  }
  EXPECT_EQ(ModelConfig{}.winograd, WinogradMode::automatic);
}

TEST(Runtime, DescribesTheCpu) {
  const auto line = models::configure_runtime(2);
  EXPECT_NE(line.find(models::isa_name(models::host_isa())), std::string::npos) << line;
}
