// defom_bench's forward timing (run/bench.h): the model's stages, LibTorch RecordFunction
// ranges, are timed within the forward and reported; stages a variant does not have stay at zero.
// What is checked is what the benchmark computes and prints, never how fast anything ran (a
// ratio of measured times changes with the machine and its load).
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <algorithm>
#include <array>
#include <map>
#include <sstream>

#include "models/kernels/winograd_conv.h"
#include "run/bench.h"
#include "test_util.h"

using namespace defom;

namespace {
bool winograd_takes(int64_t N, int64_t C, int64_t Co, int64_t H, int64_t W) {
  return models::winograd_is_faster(torch::empty({N, C, H, W}), torch::empty({Co, C, 3, 3}));
}
}  // namespace

TEST(Bench, StageRangesAccountForTheForward) {
  for (const bool full : {false, true}) {
    SCOPED_TRACE(full ? "DEFOM-Stereo ViT-S" : "baseline");
    ModelConfig cfg;
    if (!full) cfg.use_defom_context = cfg.use_defom_feature = cfg.depth_init = false;
    cfg.scale_update = full;
    cfg.hidden_dims = {32, 32, 32};
    cfg.n_gru_layers = 1;
    run::BenchOptions o;
    o.sizes = {{64, 96}};
    o.iters = 3;
    o.scale_iters = full ? 1 : 0;
    o.warmup = 1;
    o.repeats = 2;
    o.measure_peak = false;
    std::ostringstream log;
    const auto results = run::run_benchmark(cfg, o, log);
    ASSERT_EQ(results.size(), 1u);
    const auto& r = results[0];
    std::map<std::string, double> stage(r.stages.begin(), r.stages.end());
    ASSERT_EQ(stage.size(), 7u) << log.str();
    EXPECT_GT(r.seconds, 0.0);
    EXPECT_GT(r.gflop, 0.0);
    for (const char* s : {"encoders", "corr_volume", "lookups", "delta_updates", "upsampling"})
      EXPECT_GT(stage[s], 0.0) << s << "\n" << log.str();
    // Without DAv2 its range holds only the check that skips it (timed, so >= 0); without the
    // scale update block the scale-update range never opens.
    EXPECT_GE(stage["dav2"], 0.0) << log.str();
    if (full) {
      EXPECT_GT(stage["dav2"], 0.0) << log.str();
      EXPECT_GT(stage["scale_updates"], 0.0) << log.str();
    } else {
      EXPECT_EQ(stage["scale_updates"], 0.0) << log.str();
    }
    // The ranges follow one another inside each timed forward: their times add up to at most
    // the forward's (exact on any machine; how much of it they cover is the machine's matter).
    double sum = 0;
    for (const auto& [name, t] : r.stages) sum += t;
    EXPECT_LE(sum, r.seconds * 1.0001) << log.str();
    // The report: the forward's line, then one line per stage.
    const std::string text = log.str();
    EXPECT_NE(text.find("64x96 (batch 1): "), std::string::npos) << text;
    EXPECT_NE(text.find(" s per forward, "), std::string::npos) << text;
    for (const auto& [name, t] : r.stages)
      EXPECT_NE(text.find("\n  " + name + " "), std::string::npos) << name << "\n" << text;
  }
}

// defom_bench --conv3x3: every shape timed both ways, its backward part of its total, and the
// "chosen" column is what model.winograd takes for the shape (winograd_is_faster). Small shapes
// here; the benchmark's own list is checked for the layers it must hold.
TEST(Bench, Conv3x3TableNamesWhatWinogradTakes) {
  const std::vector<std::array<int64_t, 5>> shapes = {
      {1, 16, 16, 32, 64}, {1, 128, 128, 32, 64}, {1, 96, 96, 4, 8}};
  std::ostringstream log;
  const auto rows = run::run_conv3x3_benchmark(shapes, 1, log);
  const std::string text = log.str();
  ASSERT_EQ(rows.size(), shapes.size()) << text;
  for (const auto& t : rows) {
    EXPECT_GT(t.direct_s, 0.0);
    EXPECT_GT(t.winograd_s, 0.0);
    EXPECT_GT(t.direct_backward_s, 0.0);
    EXPECT_LT(t.direct_backward_s, t.direct_s);
    EXPECT_EQ(t.chosen, winograd_takes(t.N, t.C, t.Co, t.H, t.W))
        << t.C << "->" << t.Co << " at " << t.H << "x" << t.W;
    const std::string row = "| " + std::to_string(t.N) + " | " + std::to_string(t.C) + " | " +
                            std::to_string(t.Co) + " | " + std::to_string(t.H) + "x" +
                            std::to_string(t.W) + " | ";
    EXPECT_NE(text.find(row), std::string::npos) << row << "\n" << text;
  }
  EXPECT_FALSE(rows[0].chosen);  // 16 channels stay direct on every CPU kind
  EXPECT_TRUE(rows[1].chosen);   // 128 channels, 128 tiles: Winograd on every CPU kind
  EXPECT_FALSE(rows[2].chosen);  // 2 tiles
  // The training step's shapes: the full-resolution 64-channel encoder layer and a GRU's.
  const auto step = run::training_step_conv3x3_shapes();
  const auto has = [&](std::array<int64_t, 5> s) {
    return std::find(step.begin(), step.end(), s) != step.end();
  };
  EXPECT_TRUE(has({4, 64, 64, 256, 512}));
  EXPECT_TRUE(has({2, 384, 128, 64, 128}));
}

// --ops lists the Winograd convolution and its backward by shape, as the ATen operators are
// (their own ranges, models/kernels/winograd_conv.cpp): without them a Winograd step's time
// would be missing from the profile.
TEST(Bench, OperatorProfileListsTheWinogradConvolution) {
  const auto x = torch::randn({1, 8, 8, 12}).requires_grad_();
  const auto w = torch::randn({8, 8, 3, 3}).requires_grad_();
  std::ostringstream log;
  run::print_top_operators(
      [&] {
        const auto y = models::conv3x3_winograd(x, w, torch::Tensor());
        y.sum().backward();
      },
      10, "test", log);
  const std::string text = log.str();
  EXPECT_NE(text.find("defom::winograd_conv3x3  [1, 8, 8, 12] [8, 8, 3, 3]"), std::string::npos)
      << text;
  EXPECT_NE(text.find("defom::winograd_conv3x3_backward  [1, 8, 8, 12] [1, 8, 8, 12]"),
            std::string::npos)
      << text;
}

// A Winograd convolution counts as the direct convolution it computes (plus the small product
// that transforms its filters), so GFLOP/s compare across the two paths.
TEST(Bench, CountsAWinogradConvolutionAsItsDirectEquivalent) {
  torch::NoGradGuard ng;
  const auto x = torch::randn({1, 64, 16, 32});
  const auto w = torch::randn({48, 64, 3, 3});
  const double direct = run::count_gflop([&] { torch::conv2d(x, w, {}, 1, 1); });
  EXPECT_DOUBLE_EQ(direct, 2.0 * 48 * 16 * 32 * 64 * 9 / 1e9);
  const double filter_transform = 2.0 * 36 * 9 * 48 * 64 / 1e9;  // (36 x 9) (9 x Co C)
  const double winograd = run::count_gflop([&] { models::conv3x3_winograd(x, w, {}); });
  EXPECT_NEAR(winograd, direct + filter_transform, 1e-12);
}
