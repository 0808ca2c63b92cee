// defom_bench --train / --loader (train/bench_train.h): the phases of a timed step are timed
// within it, FLOPs are counted, and the loader benchmark delivers what it says. What is checked
// is what the benchmarks compute and print, never how fast anything ran.
#include <gtest/gtest.h>

#include <sstream>

#include "run/bench_train.h"
#include "synth_util.h"
#include "test_util.h"

using namespace defom;

namespace {

// The smallest step: the baseline with one 32-channel GRU, batch 1, 32x64, two iterations.
ModelConfig tiny_model() {
  ModelConfig cfg;
  cfg.use_defom_context = cfg.use_defom_feature = cfg.depth_init = cfg.scale_update = false;
  cfg.hidden_dims = {32, 32, 32};
  cfg.n_gru_layers = 1;
  return cfg;
}

run::TrainBenchOptions tiny_step() {
  run::TrainBenchOptions o;
  o.batch = 1;
  o.height = 32;
  o.width = 64;
  o.iters = 2;
  o.scale_iters = 0;
  o.measure_peak = false;
  return o;
}

}  // namespace

TEST(TrainBench, PhasesAccountForTheStep) {
  const auto cfg = tiny_model();
  auto o = tiny_step();
  o.warmup = 0;  // the FLOP-counting forward warms up
  o.repeats = 2;
  std::ostringstream log;
  const auto r = run::run_train_benchmark(cfg, o, log);
  for (double t : {r.forward, r.loss, r.backward, r.optimizer}) EXPECT_GT(t, 0.0) << log.str();
  const double phases = r.forward + r.loss + r.backward + r.optimizer;
  // The phases follow one another inside each timed step: at most the step's time (exact on any
  // machine; how much of it they cover, 99.9 % measured idle, is the machine's matter).
  EXPECT_LE(phases, r.seconds * 1.0001) << log.str();
  EXPECT_GT(r.forward_gflop, 0.0);
  EXPECT_GT(r.peak_rss_gib, 0.0);
  EXPECT_NE(log.str().find("s per step (mean of 2)"), std::string::npos) << log.str();
  EXPECT_NE(log.str().find("clip+AdamW"), std::string::npos) << log.str();
}

TEST(TrainBench, OperatorProfileShowsTheBackwardByShape) {
  const auto cfg = tiny_model();
  auto o = tiny_step();
  o.warmup = 0;
  o.repeats = 1;
  o.top_ops = 1000;
  std::ostringstream log;
  run::run_train_benchmark(cfg, o, log);
  const auto text = log.str();
  ASSERT_NE(text.find("top operators (outermost ATen calls, one profiled step"), std::string::npos)
      << text;
  // The backward's convolutions are listed with their shapes (fnet's first convolution: the
  // 64-channel gradient of its output, the 3-channel image batch of both views), not as one
  // anonymous autograd node.
  EXPECT_NE(text.find("aten::convolution_backward  [2, 64, 32, 64] [2, 3, 32, 64]"),
            std::string::npos)
      << text;
  EXPECT_EQ(text.find("evaluate_function"), std::string::npos) << text;
}

TEST(TrainBench, LoaderDeliversTheBatchesItTimes) {
  defom::testing::TempDir tmp("bench_loader");
  const auto s = defom::testing::small_synth(tmp.file("Synthetic"), 4, 1, 16);
  synth::generate_synthetic(s);
  Config cfg;
  cfg.data.roots["sceneflow"] = s.out;
  cfg.train.batch_size = 2;
  cfg.train.image_size = {32, 64};
  cfg.train.num_workers = 1;
  std::ostringstream log;
  const auto r = run::run_loader_benchmark(cfg, 3, log);
  EXPECT_EQ(r.samples, 6) << log.str();
  EXPECT_GT(r.samples_per_s(), 0.0);
  EXPECT_NE(log.str().find("6 samples in"), std::string::npos) << log.str();
}
