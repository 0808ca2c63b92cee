// defom_bench --train / --loader: the training step measured like the reference's
// train_stereo.py step (random images and dense ground truth: no data time), split into its
// phases; and the real data loader's throughput with augmentation.
#pragma once

#include <cstdint>
#include <ostream>
#include <string>

#include "io/config.h"

namespace defom::run {

struct TrainBenchOptions {
  int64_t batch = 2, height = 256, width = 512;  // the reference's measurement: B=2, 256x512
  int iters = 18, scale_iters = 8;               // train_iters / scale_iters
  int warmup = 1, repeats = 3;                   // untimed, timed steps
  bool channels_last = false;                    // train.channels_last
  bool bn_frozen = false;    // BatchNorm in eval mode (train.bn_mode at a run's first step)
  bool measure_peak = true;  // time the reference convolution too
  int top_ops = 0;  // > 0: profile one more step (forward and backward) and print its top ops
  // Also time the same step with direct NCHW fp32 convolutions (no Winograd, no bf16), its steps
  // alternating with this one's, and print the speed-up: a ratio measured in one run.
  bool vs_direct = false;
};

struct TrainBenchResult {
  double seconds = 0;  // mean per step
  double forward = 0, loss = 0, backward = 0, optimizer = 0;
  double forward_gflop = 0;  // convolutions + matrix products of one train-mode forward
  double peak_rss_gib = 0;
  double direct_seconds = 0;  // --vs-direct: mean direct NCHW fp32 step (0 when not measured)
};

// One model with deterministic weights (DINOv2 and its depth head frozen, as in training),
// AdamW as the recipe; warm-up steps, then `repeats` timed steps. Prints a report to `log`.
TrainBenchResult run_train_benchmark(const ModelConfig& cfg, const TrainBenchOptions& opts,
                                     std::ostream& log);

struct LoaderBenchResult {
  int64_t samples = 0;
  double seconds = 0;  // after the first batch (worker start-up excluded)
  double samples_per_s() const { return seconds > 0 ? samples / seconds : 0; }
};

// The training loader of `cfg` (train.train_datasets, its augmentation, train.batch_size,
// train.image_size, train.num_workers): `batches` batches after one untimed one.
LoaderBenchResult run_loader_benchmark(const Config& cfg, int batches, std::ostream& log);

}  // namespace defom::run
