// defom_bench's forward timing (tools/bench.h): the model's stages, LibTorch RecordFunction
// ranges, are timed and account for the forward; stages a variant does not have stay at zero.
#include <gtest/gtest.h>

#include <map>
#include <sstream>

#include "test_util.h"
#include "tools/bench.h"

using namespace defom;

TEST(Bench, StageRangesAccountForTheForward) {
  for (const bool full : {false, true}) {
    SCOPED_TRACE(full ? "DEFOM-Stereo ViT-S" : "baseline");
    ModelConfig cfg;
    if (!full) cfg.use_defom_context = cfg.use_defom_feature = cfg.depth_init = false;
    cfg.scale_update = full;
    cfg.hidden_dims = {32, 32, 32};
    cfg.n_gru_layers = 1;
    tools::BenchOptions o;
    o.sizes = {{64, 96}};
    o.iters = 3;
    o.scale_iters = full ? 1 : 0;
    o.warmup = 1;
    o.repeats = 2;
    o.measure_peak = false;
    std::ostringstream log;
    const auto results = tools::run_benchmark(cfg, o, log);
    ASSERT_EQ(results.size(), 1u);
    const auto& r = results[0];
    std::map<std::string, double> stage(r.stages.begin(), r.stages.end());
    ASSERT_EQ(stage.size(), 7u) << log.str();
    for (const char* s : {"encoders", "corr_volume", "lookups", "delta_updates", "upsampling"})
      EXPECT_GT(stage[s], 0.0) << s << "\n" << log.str();
    // Without DAv2 its range holds only the check that skips it; without the scale update block
    // the scale-update range never opens.
    if (full) {
      EXPECT_GT(stage["dav2"], 0.05 * r.seconds) << log.str();
      EXPECT_GT(stage["scale_updates"], 0.0) << log.str();
    } else {
      EXPECT_LT(stage["dav2"], 0.01 * r.seconds) << log.str();
      EXPECT_EQ(stage["scale_updates"], 0.0) << log.str();
    }
    double sum = 0;
    for (const auto& [name, t] : r.stages) sum += t;
    // The stages cover the forward but for the input normalisation and the loop around them.
    EXPECT_LE(sum, r.seconds * 1.0001) << log.str();
    EXPECT_GE(sum, r.seconds * 0.8) << log.str();
  }
}
