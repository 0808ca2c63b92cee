// defom_bench as a process, on the RAFT-Stereo baseline at tiny sizes with one iteration and no
// peak measurement (each run takes seconds): the forward report (a line per size with its
// GFLOP, the stages, the peak RSS; the counted FLOPs grow with the size and double with the
// batch), --train (the step's phases), --loader (batches of the shared synthetic set), and the
// refusals. No timing is checked, only that the report is there and its counts are consistent.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <regex>
#include <string>
#include <vector>

#include "apps/apps_test_util.h"

using namespace defom::testing;
using Args = std::vector<std::string>;

namespace {

// The baseline model (no DAv2 parts, no scale update) by --set, without a config file.
Args baseline() {
  return {"--set",         "model.use_defom_context=false",
          "--set",         "model.use_defom_feature=false",
          "--set",         "model.depth_init=false",
          "--set",         "model.scale_update=false",
          "--set",         "train.scale_iters=0",
          "--iters",       "1",
          "--scale-iters", "0",
          "--no-peak",     "--nchw"};
}

// The same for --train: the training iterations are train.train_iters / train.scale_iters.
Args train_baseline() {
  return {"--set",     "model.use_defom_context=false",
          "--set",     "model.use_defom_feature=false",
          "--set",     "model.depth_init=false",
          "--set",     "model.scale_update=false",
          "--set",     "train.scale_iters=0",
          "--set",     "train.train_iters=1",
          "--set",     "eval.scale_iters=0",
          "--no-peak", "--nchw"};
}

// The GFLOP of the "<H>x<W> (batch B): ... s per forward, G GFLOP, ..." line; -1 when absent.
double gflop_of(const std::string& out, const std::string& size, int batch) {
  const std::regex re(size + " \\(batch " + std::to_string(batch) +
                      "\\): [0-9.]+ s per forward, ([0-9.]+) GFLOP, [0-9.]+ GFLOP/s\n");
  std::smatch m;
  if (!std::regex_search(out, m, re)) return -1;
  return std::stod(m[1]);
}

// A --vs-direct report in `r`: `own` matches this run's mean (group 1), `direct` the direct
// path's line "...: D s per <unit> (mean of 2); speed-up Rx (per pair a-bx)" (groups 1-4).
// The speed-up printed is the ratio of the two means printed and lies within the pairs' range.
void expect_speedup_of_the_means(const ProcResult& r, const std::string& own_re,
                                 const std::string& direct_re) {
  std::smatch own, direct;
  ASSERT_TRUE(std::regex_search(r.out, own, std::regex(own_re))) << r.describe();
  ASSERT_TRUE(std::regex_search(r.out, direct, std::regex(direct_re))) << r.describe();
  const double t = std::stod(own[1]), d = std::stod(direct[1]), ratio = std::stod(direct[2]);
  ASSERT_GT(t, 0.0);
  // The means are printed to 0.0005 s and the ratio to 0.005: their rounding bounds the gap.
  EXPECT_NEAR(ratio, d / t, 0.005 + d / t * 0.0005 * (1 / t + 1 / d)) << r.describe();
  EXPECT_LE(std::stod(direct[3]), std::stod(direct[4])) << r.describe();
  // A ratio of sums lies between the pairs' ratios (to the printed 0.005).
  EXPECT_GE(ratio, std::stod(direct[3]) - 0.005) << r.describe();
  EXPECT_LE(ratio, std::stod(direct[4]) + 0.005) << r.describe();
}

}  // namespace

TEST(CliBench, ForwardReportsEverySizeAndStage) {
  // Two sizes in one run; beside it the smaller size at batch 2.
  const auto runs = run_binaries(
      {{"defom_bench",
        baseline() + Args{"--size", "32x64", "--size", "64x96", "--warmup", "1", "--repeats", "1"}},
       {"defom_bench",
        baseline() + Args{"--size", "32x64", "--batch", "2", "--warmup", "1", "--repeats", "1"}}});
  ProcResult r = runs[0];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(r.out,
                       "model: vits, 11.11M trainable parameters; 1 iterations (0 scale "
                       "updates)"))
      << r.describe();
  const double small = gflop_of(r.out, "32x64", 1), large = gflop_of(r.out, "64x96", 1);
  ASSERT_GT(small, 0) << r.describe();
  ASSERT_GT(large, 0) << r.describe();
  // 3x the pixels: about 3x the convolution work (the 1/4-resolution correlation grows faster).
  EXPECT_GT(large / small, 2.5) << r.describe();
  EXPECT_LT(large / small, 4.0) << r.describe();
  // A line per stage of the forward (models::kForwardStages, without "defom::"), in order.
  size_t at = r.out.find("64x96 (batch 1): ");
  for (const char* stage : {"dav2", "encoders", "corr_volume", "lookups", "scale_updates",
                            "delta_updates", "upsampling"}) {
    const size_t next = r.out.find(std::string("\n  ") + stage + " ", at);
    EXPECT_NE(next, std::string::npos) << stage << "\n" << r.describe();
    at = next == std::string::npos ? at : next;
  }
  EXPECT_TRUE(Contains(r.out, "peak RSS: ")) << r.describe();
  EXPECT_FALSE(Contains(r.out, "practical peak")) << "--no-peak\n" << r.describe();
  // The binary ran itself again with transparent huge pages for its heap where the kernel
  // offers them and nothing in the environment decides otherwise (util/huge_pages.h).
  std::ifstream thp("/sys/kernel/mm/transparent_hugepage/enabled");
  const std::string thp_mode((std::istreambuf_iterator<char>(thp)), {});
  const char* tunables = std::getenv("GLIBC_TUNABLES");
  if (!std::getenv("DEFOM_SYSTEM_MALLOC") &&
      !(tunables && std::string(tunables).find("glibc.malloc.hugetlb") != std::string::npos)) {
    const bool offered = !thp_mode.empty() && thp_mode.find("[never]") == std::string::npos;
    EXPECT_EQ(Contains(r.out, "transparent huge pages"), offered)
        << "the kernel's setting: " << thp_mode << r.describe();
  }

  // Batch 2 counts twice the FLOPs of batch 1.
  r = runs[1];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  const double batch2 = gflop_of(r.out, "32x64", 2);
  EXPECT_NEAR(batch2, 2 * small, 0.05 * small + 0.1) << r.describe();
}

TEST(CliBench, TrainingStepReportsItsPhases) {
  const Args step = train_baseline() + Args{"--train",  "--size", "32x64",     "--batch", "1",
                                            "--warmup", "1",      "--repeats", "1"};
  const auto runs =
      run_binaries({{"defom_bench", step + Args{"--set", "train.bn_mode=frozen"}},
                    {"defom_bench", step + Args{"--set", "train.bn_mode=until_validation"}}});
  // until_validation: the steps timed are a run's first ones, before its first validation.
  EXPECT_EQ(runs[1].exit_code, 0) << runs[1].describe();
  EXPECT_TRUE(Contains(runs[1].out, "; BatchNorm trains; NCHW;")) << runs[1].describe();
  const ProcResult& r = runs[0];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  // The training step runs train.train_iters / train.scale_iters.
  EXPECT_TRUE(Contains(r.out,
                       "training step: vits, 11.11M trainable parameters; batch 1, crop "
                       "32x64, 1 iterations (0 scale updates); BatchNorm frozen; NCHW;"))
      << r.describe();
  EXPECT_TRUE(Contains(r.out, "warm-up step 1: ")) << r.describe();
  EXPECT_TRUE(std::regex_search(r.out, std::regex("[0-9.]+ s per step \\(mean of 1\\), [0-9.]+ "
                                                  "GFLOP per forward")))
      << r.describe();
  for (const char* phase : {"data", "forward", "loss", "backward", "clip+AdamW"})
    EXPECT_TRUE(Contains(r.out, std::string("  ") + phase + " ")) << phase << "\n" << r.describe();
  EXPECT_TRUE(Contains(r.out, "peak RSS: ")) << r.describe();
}

// --vs-direct: the same step with direct NCHW fp32 convolutions alternates with this one's in
// the same process; the speed-up printed is the ratio of the two means printed.
TEST(CliBench, TrainingStepAgainstTheDirectStepOfTheSameRun) {
  const Args tiny = train_baseline() + Args{"--train", "--size",    "32x64",      "--batch",
                                            "1",       "--warmup",  "1",          "--repeats",
                                            "2",       "--no-peak", "--vs-direct"};
  const auto runs =
      run_binaries({{"defom_bench", tiny + Args{"--channels-last"}},
                    {"defom_bench", tiny + Args{"--nchw", "--set", "model.winograd=false"}}});
  const ProcResult& r = runs[0];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(r.out, "; channels-last; fp32; ")) << r.describe();
  EXPECT_TRUE(Contains(r.out, "; alternating with the direct NCHW fp32 step\n")) << r.describe();
  EXPECT_TRUE(std::regex_search(r.out, std::regex("warm-up step 1: [0-9.]+ s, direct [0-9.]+ s")))
      << r.describe();
  expect_speedup_of_the_means(
      r, "\n([0-9.]+) s per step \\(mean of 2\\)",
      "direct NCHW fp32 step of this run: ([0-9.]+) s per step \\(mean of 2\\); speed-up "
      "([0-9.]+)x \\(per pair ([0-9.]+)-([0-9.]+)x\\)");
  // The direct step itself is not timed twice.
  const ProcResult& n = runs[1];
  ASSERT_EQ(n.exit_code, 0) << n.describe();
  EXPECT_TRUE(Contains(n.out, "--vs-direct: this step is the direct NCHW fp32 one"))
      << n.describe();
  EXPECT_FALSE(Contains(n.out, "alternating")) << n.describe();
}

// The forward's --vs-direct: the direct fp32 forward, in the layout the Predictor gives it here,
// alternates with this one's (Winograd, by model.winograd's default, in NCHW); the speed-up is
// the ratio of the two means printed. The direct forward itself is not timed twice. (At this
// size the two take about the same time, so an inverted ratio would pass here; the report is
// VersusDirect's, whose arithmetic the training step's test above checks.)
TEST(CliBench, ForwardAgainstTheDirectForwardOfTheSameRun) {
  Args tiny =
      baseline() + Args{"--size", "32x64", "--warmup", "1", "--repeats", "2", "--vs-direct"};
  tiny.erase(std::remove(tiny.begin(), tiny.end(), "--nchw"), tiny.end());  // the default layout
  const auto runs = run_binaries({{"defom_bench", tiny + Args{"--nchw"}},
                                  {"defom_bench", tiny + Args{"--set", "model.winograd=false"}}});
  const ProcResult& r = runs[0];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  std::smatch layout;
  ASSERT_TRUE(std::regex_search(
      r.out, layout,
      std::regex("; NCHW, fp32 \\(Winograd 3x3 convolutions\\); alternating with the direct fp32 "
                 "forward \\((NCHW|channels-last)\\)\n")))
      << r.describe();
  const std::string direct_layout = layout[1];
  expect_speedup_of_the_means(
      r, "\\): ([0-9.]+) s per forward, ",
      "direct fp32 forward \\([a-zA-Z-]+\\) of this run: ([0-9.]+) s per forward \\(mean of "
      "2\\); speed-up ([0-9.]+)x \\(per pair ([0-9.]+)-([0-9.]+)x\\)");
  const ProcResult& n = runs[1];
  ASSERT_EQ(n.exit_code, 0) << n.describe();
  // Without Winograd the default layout is the direct forward's.
  EXPECT_TRUE(Contains(n.out, " threads; " + direct_layout + ", fp32\n")) << n.describe();
  EXPECT_TRUE(Contains(
      n.out, "--vs-direct: this forward is the direct fp32 forward (" + direct_layout + ") one"))
      << n.describe();
  EXPECT_FALSE(Contains(n.out, "alternating")) << n.describe();
}

TEST(CliBench, LoaderTimesBatchesOfTheTrainingSet) {
  REQUIRE_SHARED_SET();
  const ProcResult r =
      run_binary("defom_bench", {"--config", shared_set().config, "--loader", "3"});
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  // The shared set's training split: 3 pairs x clean + final pass = 6 samples (the mix's
  // sceneflow), batch 1 at the config's 32x64 crop, no workers.
  EXPECT_TRUE(Contains(r.out, " (6 samples), batch 1, crop 32x64, 0 workers, augmentation on\n"))
      << r.describe();
  EXPECT_TRUE(Contains(r.out, "3 samples in ")) << r.describe();
  EXPECT_TRUE(Contains(r.out, " samples/s (")) << r.describe();
  EXPECT_FALSE(Contains(r.out, "s per forward")) << "--loader alone runs no forward\n"
                                                 << r.describe();
}

TEST(CliBench, RefusalsNameTheProblem) {
  TempDir tmp("cli_bench_bad");
  const std::string b = "defom_bench";
  expect_refusals({
      {b, baseline() + Args{"--size", "64"}, "defom_bench: error: --size 64: expected HxW"},
      // Not a multiple of 16 (the forward's 2^(n_downsample+2)): the size is named.
      {b, baseline() + Args{"--size", "40x72"}, "40"},
      {b, baseline() + Args{"--loader", "2", "--set", "data.roots.sceneflow=" + tmp.file("no")},
       "dataset root not found: " + tmp.file("no")},
      {b, baseline() + Args{"--sizes", "32x32"}, "--sizes"},
      // --iters is eval.valid_iters: the training step's iterations are train.* keys.
      {b, baseline() + Args{"--train"}, "use --set train.train_iters=N"},
  });
}

// A size that is not a number is named as such, not by the C++ library's parser.
TEST(CliBench, SizeThatIsNotANumberIsNamed) {
  const ProcResult r = run_binary("defom_bench", baseline() + Args{"--size", "64xabc"});
  EXPECT_EQ(r.exit_code, 1) << r.describe();
  EXPECT_TRUE(Contains(r.err, "--size 64xabc")) << r.describe();
}

// --loader takes a count of at least 1: 0 (or less) is refused, not taken as "no --loader".
TEST(CliBench, LoaderCountBelowOneIsRefused) {
  const ProcResult r =
      run_binary("defom_bench", baseline() + Args{"--loader", "0", "--size", "32x32"});
  EXPECT_NE(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(r.err, "--loader")) << r.describe();
}
