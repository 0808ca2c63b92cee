// defom_bench (apps/defom_bench.cpp calls bench_main): forward time per stage, GFLOP/s against the
// machine's convolution peak, peak RSS;
// --train: the training step by phase; --loader: the training data loader's throughput.
#include <torch/torch.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <iostream>
#include <tuple>

#include "io/config_cli.h"
#include "models/runtime.h"
#include "run/app.h"
#include "run/bench.h"
#include "run/bench_train.h"
#include "run/mains.h"
#include "train/step.h"

namespace defom::run {

namespace {

// --size HxW, the same rule as defom_synth's: two numbers and nothing after them.
std::vector<std::pair<int64_t, int64_t>> parse_sizes(const std::vector<std::string>& sizes) {
  std::vector<std::pair<int64_t, int64_t>> out;
  for (const auto& s : sizes) {
    int h = 0, w = 0;
    char tail = 0;
    if (std::sscanf(s.c_str(), "%dx%d%c", &h, &w, &tail) != 2)
      throw std::invalid_argument("--size " + s + ": expected HxW");
    out.emplace_back(h, w);
  }
  return out;
}

// --train: the step of the config's training section, with the forward's flags that apply.
TrainBenchOptions train_bench_options(const CLI::App& app, const Config& cfg,
                                      const BenchOptions& opts, bool sized) {
  if (app.count("--iters") || app.count("--scale-iters"))
    throw std::invalid_argument(
        "--iters and --scale-iters set the test-mode iterations (eval.valid_iters, "
        "eval.scale_iters); the training step runs train.train_iters and train.scale_iters: "
        "use --set train.train_iters=N --set train.scale_iters=M");
  TrainBenchOptions t;
  if (sized) std::tie(t.height, t.width) = opts.sizes.front();
  if (app.count("--batch")) t.batch = opts.batch;
  t.iters = cfg.train.train_iters;
  t.scale_iters = cfg.train.scale_iters;
  t.warmup = opts.warmup;
  t.repeats = opts.repeats;
  t.channels_last = app.count("--nchw") || app.count("--channels-last")
                        ? opts.channels_last
                        : models::use_channels_last(cfg.train.channels_last, cfg.model);
  t.bn_frozen = train::batch_norm_frozen_at(cfg.train, 0);  // a run's first step
  t.measure_peak = opts.measure_peak;
  t.top_ops = opts.top_ops;
  t.vs_direct = opts.vs_direct;
  return t;
}

}  // namespace

int bench_main(int argc, char** argv) {
  App a("defom_bench",
        "defom_bench: time the DEFOM-Stereo forward (test mode, deterministic weights) per stage;\n"
        "--train: one training step instead (random images, dense ground truth, AdamW; default "
        "batch 2, 256x512, train.train_iters/scale_iters, train.bn_mode, train.channels_last); "
        "--loader N: N batches of the real training loader (train.* data, crop, workers)",
        "  defom_bench --size 544x960\n"
        "  defom_bench --train --size 256x512 --batch 2 --set model.winograd=true --vs-direct");
  CLI::App& app = a.cli();
  ConfigOptions& config_opts = a.config_options();
  defom::run::BenchOptions opts;
  std::vector<std::string> sizes;
  bool train = false;
  int loader_batches = 0;
  app.add_flag("--train", train, "time the training step (see above)");
  app.add_option("--loader", loader_batches, "time N batches of the training data loader")
      ->check(CLI::PositiveNumber);
  app.add_option("--size", sizes, "HxW, repeatable (default 544x960; --train: 256x512)");
  defom::add_iteration_options(app, config_opts);
  app.add_option("--warmup", opts.warmup, "warm-up forwards (the first also counts FLOPs)")
      ->capture_default_str();
  app.add_option("--repeats", opts.repeats, "timed forwards")->capture_default_str();
  app.add_option("--batch", opts.batch, "batch size")->capture_default_str();
  a.add_threads_option();
  app.add_flag("!--nchw", opts.channels_last,
               "NCHW convolutions (default: the faster layout here for the model, as "
               "defom_infer's: channels-last with AVX-512 unless it runs Winograd, else NCHW; "
               "--train: train.channels_last)");
  app.add_flag("--channels-last", opts.channels_last, "channels-last convolutions");
  app.add_option(
      "--ops", opts.top_ops,
      "after timing, profile one more forward (--train: step) and print the N slowest operators");
  app.add_flag("!--no-peak", opts.measure_peak, "skip the reference convolution measurement");
  int conv3x3 = 0;
  app.add_option("--conv3x3", conv3x3,
                 "time the model's 3x3 convolution shapes forward + backward, direct and by "
                 "Winograd (best of N), and print which is faster and what model.winograd picks");
  app.add_flag("--vs-direct", opts.vs_direct,
               "also time the direct fp32 forward (in its faster layout here; --train: the "
               "direct NCHW fp32 step), alternating with these, and print the speed-up");
  return a.run(argc, argv, [&]() -> int {
    const auto resolved = a.resolve_config();
    if (!resolved) return 0;
    const Config& cfg = *resolved;
    // The default layout is the Predictor's for this model (models/runtime.h).
    if (!app.count("--nchw") && !app.count("--channels-last"))
      opts.channels_last = models::use_channels_last(MemoryFormat::automatic, cfg.model);
    opts.iters = cfg.eval.valid_iters;
    opts.scale_iters = cfg.eval.scale_iters;
    std::cout << "runtime: " << a.configure_runtime(cfg) << "\n";
    if (!sizes.empty()) opts.sizes = parse_sizes(sizes);
    if (conv3x3 > 0) {
      run_conv3x3_benchmark(training_step_conv3x3_shapes(), conv3x3, std::cout);
      return 0;
    }
    if (loader_batches > 0) {
      defom::run::run_loader_benchmark(cfg, loader_batches, std::cout);
      if (!train) return 0;
    }
    if (train) {
      run_train_benchmark(cfg.model, train_bench_options(app, cfg, opts, !sizes.empty()),
                          std::cout);
      return 0;
    }
    defom::run::run_benchmark(cfg.model, opts, std::cout);
    return 0;
  });
}

}  // namespace defom::run
