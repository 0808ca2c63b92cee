#include "train/trainer.h"

#include <filesystem>
#include <iomanip>
#include <iostream>
#include <sstream>

#include "data/datasets.h"
#include "data/loader.h"
#include "models/runtime.h"
#include "models/weights.h"
#include "train/distributed.h"
#include "train/run_start.h"
#include "train/schedule.h"
#include "train/train_log.h"
#include "train/train_state.h"
#include "train/validation.h"
#include "util/atomic_file.h"

namespace defom::train {

namespace fs = std::filesystem;

struct Trainer::Impl {
  std::unique_ptr<OneCycleSchedule> schedule;
  std::ostream quiet{nullptr};  // the log of ranks other than 0 (discards everything)
};

Trainer::Trainer(const Config& cfg, TrainerOptions opts)
    : cfg_(cfg), paths_(cfg_.train), opts_(std::move(opts)), impl_(std::make_unique<Impl>()) {
  validate(cfg_);
  if (!opts_.log) opts_.log = &std::cerr;
  if (!is_main()) opts_.log = &impl_->quiet;  // rank 0 alone logs (the reference's rank-0 logger)
  auto& log = *opts_.log;
  const int world = world_size();
  if (world > 1 && cfg_.train.batch_size % world != 0) {
    throw std::invalid_argument("train.batch_size " + std::to_string(cfg_.train.batch_size) +
                                " is the global batch: it must divide evenly over the " +
                                std::to_string(world) + " ranks");
  }
  // Every rank seeds alike (the reference's seed_everything); rank 0's weights are broadcast.
  torch::manual_seed(static_cast<uint64_t>(cfg_.train.seed));
  model_ = models::DEFOMStereo(cfg_.model);
  for (const auto& p : util::remove_stale_temporaries(paths_.dir)) log << "removed " << p << "\n";
  check_resume_point(paths_, cfg_.train.name, opts_.resume);
  // Rank 0 alone reads pretrained weights: the broadcast gives them to the others, so they need
  // not exist on every machine.
  if (!opts_.resume && is_main()) load_starting_weights(model_, cfg_, log);
  model_->to(torch::Device(cfg_.train.device));
  // NCHW by default: channels-last gradients differ from the reference's by up to 1e-3 relative
  // on this build (the golden step bar is 1e-4), while inference parity holds in both formats.
  if (models::use_channels_last(cfg_.train.channels_last, cfg_.model)) model_->to_channels_last();
  opt_ = make_adamw(model_, cfg_.train.lr, cfg_.train.wdecay);
  impl_->schedule = std::make_unique<OneCycleSchedule>(cfg_.train.lr, cfg_.train.num_steps + 100);
  if (opts_.resume) {
    load_state(paths_.latest);
    log << "resumed " << paths_.latest << " at step " << step_ << "\n";
  }
  if (world > 1) {
    synchronise_ranks(*opts_.dist, model_, {step_, loader_epoch_, loader_batch_},
                      opts_.validation.get(), paths_.latest);
    log << "distributed: " << world << " ranks (Gloo on " << opts_.dist->endpoint() << "), "
        << cfg_.train.batch_size / world << " of the batch of " << cfg_.train.batch_size
        << " on each\n";
  }
  if (is_main()) write_run_start(paths_, cfg_, model_, opts_.resume);
  log << "model: " << cfg_.model.dinov2_encoder
      << (cfg_.model.uses_dav2() ? "" : " (no DAv2: RAFT-Stereo baseline)") << ", " << std::fixed
      << std::setprecision(2) << model_->count_parameters(true) / 1e6 << "M trainable parameters ("
      << model_->count_parameters(false) / 1e6 << "M total); "
      << (model_->channels_last ? "channels-last" : "NCHW") << ", "
      << to_string(cfg_.model.precision) << models::winograd_note(cfg_.model, model_->channels_last)
      << "\n";
}

Trainer::~Trainer() = default;

int Trainer::world_size() const { return opts_.dist ? opts_.dist->world_size() : 1; }
bool Trainer::is_main() const { return !opts_.dist || opts_.dist->is_main(); }

void Trainer::save_state(const std::string& path) const {
  save_train_state(path, model_, *opt_, {step_, loader_epoch_, loader_batch_}, cfg_);
}

void Trainer::load_state(const std::string& path) {
  const TrainPosition p = load_train_state(path, model_, *opt_);
  step_ = p.step;
  loader_epoch_ = p.epoch;
  loader_batch_ = p.batch;
}

namespace {

// The gradients' hook of a step: the ranks' average (DDP), then the caller's hook.
GradientHook gradient_hook(Distributed* dist, const GradientHook& after) {
  GradientHook average;
  if (dist) {
    average = [dist](const std::vector<torch::Tensor>& params) { dist->average_gradients(params); };
  }
  if (!after) return average;
  return [average, after](const std::vector<torch::Tensor>& params) {
    if (average) average(params);
    after(params);
  };
}

// The logged loss and metrics of a distributed step are those of the global batch (means of the
// ranks' means: exact when every rank has as many valid pixels, as with dense ground truth).
void average_over_ranks(Distributed& dist, StepStats& stats) {
  const auto m = dist.average(
      {stats.loss, stats.metrics.epe, stats.metrics.px1, stats.metrics.px3, stats.metrics.px5});
  stats.loss = m[0];
  stats.metrics.epe = m[1];
  stats.metrics.px1 = m[2];
  stats.metrics.px3 = m[3];
  stats.metrics.px5 = m[4];
}

}  // namespace

data::LoaderOptions Trainer::loader_options(std::ostream& log) const {
  const auto& tc = cfg_.train;
  auto lopts = data::LoaderOptions::training(tc);
  if (const int world = world_size(); world > 1) {
    // The reference: batch_size // world_size per rank, DistributedSampler shards; batch k of
    // every rank together is batch k of a single process with the global batch.
    lopts.batch_size = tc.batch_size / world;
    lopts.num_replicas = world;
    lopts.rank = opts_.dist->rank();
  }
  lopts.start_epoch = loader_epoch_;
  lopts.start_batch = loader_batch_;
  lopts.on_error = OnError::skip;
  lopts.warn = [&log](const std::string& m) { log << "warning: " << m << "\n"; };
  return lopts;
}

StepStats Trainer::step_once(const data::Batch& batch, double lr, const GradientHook& hook) {
  const auto& tc = cfg_.train;
  Distributed* dist = world_size() > 1 ? opts_.dist.get() : nullptr;
  const torch::Device device(tc.device);
  try {
    if (dist) dist->set_step(step_);
    StepStats stats = train_step(model_, *opt_, batch.left.to(device), batch.right.to(device),
                                 batch.disp.to(device), batch.valid.to(device), tc.train_iters,
                                 tc.scale_iters, lr, tc.clip_grad_norm, hook);
    if (dist) average_over_ranks(*dist, stats);
    return stats;
  } catch (const DistributedError& e) {
    throw DistributedError(std::string(e.what()) + "; the last good checkpoint is " +
                           latest_path() + " (if any); training stopped");
  } catch (const std::exception& e) {
    std::ostringstream files;
    for (const auto& f : batch.files) files << "\n  " << f;
    throw TrainingError("step " + std::to_string(step_) + ": " + e.what() +
                        "; samples:" + files.str() + "\nthe last good checkpoint is " +
                        latest_path() + " (if any); training stopped");
  }
}

int64_t Trainer::run() {
  auto& log = *opts_.log;
  const auto& tc = cfg_.train;
  if (!opts_.dataset) {
    opts_.dataset = data::make_training_mix(tc.train_datasets, tc.folds(), cfg_.data);
  }
  const int world = world_size();
  Distributed* dist = world > 1 ? opts_.dist.get() : nullptr;
  const auto lopts = loader_options(log);
  data::Loader loader(opts_.dataset, lopts);
  log << "training on " << opts_.dataset->name() << ": " << opts_.dataset->size() << " samples, "
      << loader.batches_per_epoch() << " batches of " << tc.batch_size
      << (dist ? " (" + std::to_string(lopts.batch_size) + " on each of " + std::to_string(world) +
                     " ranks)"
               : std::string())
      << " per epoch, crop " << tc.image_size[0] << "x" << tc.image_size[1] << ", "
      << tc.train_iters << " iterations (" << tc.scale_iters << " scale updates)\n";
  const bool main = is_main();
  TrainLog train_log(tc, main, log, step_);
  const int64_t end =
      opts_.stop_after >= 0 ? std::min<int64_t>(opts_.stop_after, tc.num_steps) : tc.num_steps;
  BatchNormPolicy batch_norm(tc, model_);
  batch_norm.enter(step_);
  log << "BatchNorm: "
      << (batch_norm.frozen() ? "frozen"
          : dist              ? "trains (SyncBatchNorm)"
                              : "trains")
      << " (train.bn_mode " << to_string(tc.bn_mode) << ")\n";
  // Every rank computes the same global statistics, so running statistics agree too.
  if (dist) model_->set_batch_norm_group(dist->batch_norm_group());
  const GradientHook hook = gradient_hook(dist, opts_.after_backward);

  while (step_ < end) {
    auto batch = loader.next();
    if (!batch) break;
    const auto pos = loader.position();
    const double lr = impl_->schedule->lr(step_);
    // until_validation: frozen from the first validation on, with or without a validation set.
    if (batch_norm.update(step_))
      log << "BatchNorm frozen from step " << step_ << " on (train.bn_mode "
          << to_string(tc.bn_mode) << ")\n";
    const StepStats stats = step_once(*batch, lr, hook);
    ++step_;
    loader_epoch_ = pos.first;
    loader_batch_ = pos.second;
    train_log.step(step_, end, stats, lr, loader.skipped());
    if (main && step_ % tc.save_latest_ckpt_freq == 0) save_state(latest_path());
    if (main && step_ % tc.save_ckpt_freq == 0) {
      models::save_checkpoint(
          model_,
          (fs::path(run_dir()) / (std::to_string(step_) + "_" + tc.name + ".pth")).string());
    }
    // Every rank validates its shard; rank 0 alone writes the numbers.
    if (opts_.validation && step_ % tc.val_freq == 0) {
      const auto v = validate_model(model_, cfg_, *opts_.validation, opts_.validation_protocol,
                                    dist, step_, log);
      train_log.validation(step_, v.summary, v.seconds);
      batch_norm.restore(step_);
    }
  }
  if (main && step_ % tc.save_latest_ckpt_freq != 0) save_state(latest_path());
  if (main && step_ >= tc.num_steps) {
    models::save_checkpoint(model_, final_path());
    log << "finished: " << final_path() << "\n";
  }
  // No rank reports success before rank 0 has written the last files.
  if (dist) {
    dist->set_step(step_);
    dist->barrier();
  }
  if (loader.skipped() > 0)
    log << "skipped " << loader.skipped() << " unreadable samples (see warnings)\n";
  return step_;
}

}  // namespace defom::train
