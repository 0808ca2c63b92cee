// defom_bench's work: time the forward per stage, count its FLOPs, compare with the machine's
// practical convolution peak measured in the same run, and report the peak RSS.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <ostream>
#include <string>
#include <vector>

#include "io/config.h"

namespace defom::run {

struct BenchOptions {
  std::vector<std::pair<int64_t, int64_t>> sizes = {{544, 960}};  // H, W
  // The binaries take these from eval.valid_iters / eval.scale_iters (add_iteration_options).
  int iters = EvalConfig().valid_iters;
  int scale_iters = EvalConfig().scale_iters;
  int warmup = 1;
  int repeats = 1;
  int batch = 1;
  bool measure_peak = true;
  bool channels_last = true;  // the model's memory format (defom_bench: the faster one here)
  int top_ops = 0;            // > 0: print the top operators by time (outermost ATen calls)
  // Also time the direct fp32 forward (no Winograd, no bf16; in its faster layout here, as the
  // Predictor would run it), alternating with this one's, and print the speed-up: a ratio
  // measured in one run.
  bool vs_direct = false;
};

// --vs-direct: a variant's times and the direct fp32 path's, taken in alternation in one run so
// that both see the same machine (shared virtual machines drift from minute to minute).
struct VersusDirect {
  int pairs = 0;
  double variant_total = 0, direct_total = 0;
  double ratio_min = 0, ratio_max = 0;  // direct / variant over the pairs
  void add(double variant_s, double direct_s);
  double direct_mean() const { return direct_total / pairs; }
  // "<what> of this run: D s per <unit> (mean of N); speed-up Rx (per pair a-bx)".
  std::string report(const std::string& what, const std::string& unit) const;
};

struct BenchResult {
  int64_t height = 0, width = 0;
  double seconds = 0;  // mean per forward
  double gflop = 0;    // per forward (convolutions + matrix products)
  std::vector<std::pair<std::string, double>> stages;  // mean seconds per forward
  double direct_seconds = 0;  // --vs-direct: mean direct fp32 forward (0 when not measured)
};

// Counts the FLOPs of convolutions and matrix products run by `fn` (ATen RecordFunction).
double count_gflop(const std::function<void()>& fn);

// Runs `fn` once under a per-operator profile (outermost ATen calls, keyed by operator, input
// shapes, layout and dtype; the backward's operators too, as autograd runs them on this thread)
// and prints the `n` slowest to `log` under the heading "top operators (..., `what`, ...)".
void print_top_operators(const std::function<void()>& fn, int n, const std::string& what,
                         std::ostream& log);

// GFLOP/s of a 3x3 convolution 384 -> 128 at 136x240 (batch 1), NCHW and channels-last.
std::pair<double, double> conv_peak_gflops();

// One 3x3 convolution shape timed forward + backward (input, weight and bias gradients), direct
// (oneDNN through ATen) and by Winograd F(4x4, 3x3), and what winograd_is_faster chooses for it.
struct Conv3x3Timing {
  int64_t N, C, Co, H, W;
  double direct_s = 0, winograd_s = 0;  // best forward + backward of the repeats
  double direct_backward_s = 0;         // of which the direct backward
  bool chosen = false;                  // winograd_is_faster
};

// The shapes (N, C, Co, H, W) of the model's 3x3 convolutions in the reference training step
// (batch 2, 256x512; the encoders see both views at once).
std::vector<std::array<int64_t, 5>> training_step_conv3x3_shapes();

// Each shape timed `repeats` times after a warm-up; prints a table to `log`.
std::vector<Conv3x3Timing> run_conv3x3_benchmark(const std::vector<std::array<int64_t, 5>>& shapes,
                                                 int repeats, std::ostream& log);

// Peak resident set size of this process, GiB.
double peak_rss_gib();

std::vector<BenchResult> run_benchmark(const ModelConfig& cfg, const BenchOptions& opts,
                                       std::ostream& log);

}  // namespace defom::run
