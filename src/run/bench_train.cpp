#include "run/bench_train.h"

#include <torch/torch.h>

#include <algorithm>
#include <iomanip>
#include <memory>

#include "data/datasets.h"
#include "data/loader.h"
#include "models/defom_stereo.h"
#include "models/fill.h"
#include "models/runtime.h"
#include "run/bench.h"
#include "train/step.h"
#include "util/clock.h"

namespace defom::run {

namespace {

// One model with deterministic weights in training as the step benchmark runs it, and its
// AdamW.
struct StepBench {
  models::DEFOMStereo model{nullptr};
  std::unique_ptr<torch::optim::AdamW> opt;

  StepBench(const ModelConfig& cfg, const TrainBenchOptions& opts, bool channels_last) {
    torch::manual_seed(1234);
    model = models::DEFOMStereo(cfg);
    models::fill_deterministic(*model);
    if (channels_last) model->to_channels_last();
    model->train();
    if (opts.bn_frozen) model->freeze_bn();
    opt = train::make_adamw(model, 2e-4, 1e-5);
  }
};

// One batch of random images with dense ground truth.
struct StepBatch {
  torch::Tensor left, right, gt, valid;
  explicit StepBatch(const TrainBenchOptions& o) {
    left = torch::rand({o.batch, 3, o.height, o.width}) * 255;
    right = torch::rand({o.batch, 3, o.height, o.width}) * 255;
    gt = torch::rand({o.batch, 1, o.height, o.width}) * 64;
    valid = torch::ones({o.batch, o.height, o.width});
  }
};

// The seconds of one training step of `b` on `x`.
double timed_step(StepBench& b, const StepBatch& x, const TrainBenchOptions& o,
                  train::StepTimes* t) {
  const double t0 = util::monotonic_seconds();
  train::train_step(b.model, *b.opt, x.left, x.right, x.gt, x.valid, o.iters, o.scale_iters, 2e-4,
                    1.0, {}, t);
  return util::monotonic_seconds() - t0;
}

// Whether the step of `cfg` and `opts` is the direct NCHW fp32 one (what --vs-direct compares
// with).
bool is_direct_fp32_nchw(const ModelConfig& cfg, const TrainBenchOptions& opts) {
  return !opts.channels_last && cfg.precision == Precision::fp32 &&
         !models::winograd_applies(cfg, /*channels_last=*/false);
}

}  // namespace

TrainBenchResult run_train_benchmark(const ModelConfig& cfg, const TrainBenchOptions& opts,
                                     std::ostream& log) {
  if (opts.repeats < 1) throw std::invalid_argument("--train: --repeats must be at least 1");
  StepBench bench(cfg, opts, opts.channels_last);
  auto& model = bench.model;
  const StepBatch batch(opts);
  // --vs-direct: the same step with direct NCHW fp32 convolutions, its steps alternating with
  // this one's so that both see the same machine (shared VMs drift from minute to minute).
  const bool compare = opts.vs_direct && !is_direct_fp32_nchw(cfg, opts);
  std::unique_ptr<StepBench> direct;
  if (compare) {
    ModelConfig direct_cfg = cfg;
    direct_cfg.precision = Precision::fp32;
    direct_cfg.winograd = WinogradMode::off;
    direct = std::make_unique<StepBench>(direct_cfg, opts, /*channels_last=*/false);
  }
  log << std::fixed << "training step: " << cfg.dinov2_encoder << ", " << std::setprecision(2)
      << model->count_parameters(true) / 1e6 << "M trainable parameters; batch " << opts.batch
      << ", crop " << opts.height << "x" << opts.width << ", " << opts.iters << " iterations ("
      << opts.scale_iters << " scale updates); BatchNorm " << (opts.bn_frozen ? "frozen" : "trains")
      << "; " << (opts.channels_last ? "channels-last" : "NCHW") << "; " << to_string(cfg.precision)
      << models::winograd_note(cfg, opts.channels_last) << "; " << torch::get_num_threads()
      << " threads" << (compare ? "; alternating with the direct NCHW fp32 step" : "") << "\n";
  TrainBenchResult r;
  // The FLOPs of one train-mode forward (with autograd recording, as in the step).
  r.forward_gflop = count_gflop([&] {
    model->forward(batch.left, batch.right, opts.iters, opts.scale_iters, /*test_mode=*/false);
  });
  for (int i = 0; i < opts.warmup; ++i) {
    log << "warm-up step " << i + 1 << ": " << std::setprecision(2)
        << timed_step(bench, batch, opts, nullptr) << " s";
    if (compare) log << ", direct " << timed_step(*direct, batch, opts, nullptr) << " s";
    log << "\n" << std::flush;
  }
  train::StepTimes times;
  double total = 0;
  VersusDirect versus;
  for (int i = 0; i < opts.repeats; ++i) {
    const double t = timed_step(bench, batch, opts, &times);
    total += t;
    if (compare) versus.add(t, timed_step(*direct, batch, opts, nullptr));
  }
  r.seconds = total / opts.repeats;
  r.forward = times.forward / opts.repeats;
  r.loss = times.loss / opts.repeats;
  r.backward = times.backward / opts.repeats;
  r.optimizer = times.optimizer / opts.repeats;
  r.peak_rss_gib = peak_rss_gib();
  // A step's work is ~3 forwards (the backward computes input and weight gradients).
  const double step_gflop = 3 * r.forward_gflop;
  log << std::setprecision(3) << r.seconds << " s per step (mean of " << opts.repeats << "), "
      << std::setprecision(1) << r.forward_gflop << " GFLOP per forward, ~" << step_gflop
      << " GFLOP per step (3x forward), " << step_gflop / r.seconds << " GFLOP/s\n";
  for (const auto& [name, t] : {std::pair<const char*, double>{"data", 0.0},
                                {"forward", r.forward},
                                {"loss", r.loss},
                                {"backward", r.backward},
                                {"clip+AdamW", r.optimizer}}) {
    log << "  " << std::left << std::setw(11) << name << std::right << std::setprecision(3)
        << std::setw(9) << t << " s  " << std::setprecision(1) << std::setw(5)
        << 100.0 * t / r.seconds << " %\n";
  }
  if (compare) {
    r.direct_seconds = versus.direct_mean();
    log << versus.report("direct NCHW fp32 step", "step") << "\n";
  } else if (opts.vs_direct) {
    log << "--vs-direct: this step is the direct NCHW fp32 one (speed-up 1.00x)\n";
  }
  if (opts.top_ops > 0)
    print_top_operators([&] { timed_step(bench, batch, opts, nullptr); }, opts.top_ops,
                        "one profiled step", log);
  if (opts.measure_peak) {
    auto [nchw, cl] = conv_peak_gflops();
    log << "practical peak, 3x3 conv 384->128 at 136x240: " << std::setprecision(0) << nchw
        << " GFLOP/s NCHW, " << cl << " GFLOP/s channels-last\n";
  }
  log << "peak RSS: " << std::setprecision(2) << r.peak_rss_gib << " GiB\n";
  return r;
}

LoaderBenchResult run_loader_benchmark(const Config& cfg, int batches, std::ostream& log) {
  if (batches < 1) throw std::invalid_argument("--loader: need at least 1 batch");
  const auto& tc = cfg.train;
  std::shared_ptr<const data::StereoDataset> ds =
      data::make_training_mix(tc.train_datasets, tc.folds(), cfg.data);
  auto lopts = data::LoaderOptions::training(tc);
  data::Loader loader(ds, lopts);
  log << std::fixed << "loader: " << ds->name() << " (" << ds->size() << " samples), batch "
      << tc.batch_size << ", crop " << tc.image_size[0] << "x" << tc.image_size[1] << ", "
      << tc.num_workers << " workers, augmentation on\n";
  if (!loader.next()) throw std::runtime_error("--loader: the loader returned no batch");
  LoaderBenchResult r;
  const double t0 = util::monotonic_seconds();
  for (int i = 0; i < batches; ++i) {
    auto b = loader.next();
    if (!b) break;
    r.samples += b->left.size(0);
  }
  r.seconds = util::monotonic_seconds() - t0;
  log << r.samples << " samples in " << std::setprecision(2) << r.seconds
      << " s: " << std::setprecision(1) << r.samples_per_s() << " samples/s ("
      << std::setprecision(3) << tc.batch_size / std::max(r.samples_per_s(), 1e-9)
      << " s per batch)\n";
  return r;
}

}  // namespace defom::run
