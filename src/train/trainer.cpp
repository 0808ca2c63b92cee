#include "train/trainer.h"

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <iomanip>
#include <iostream>
#include <set>
#include <sstream>
#include <thread>

#include "data/datasets.h"
#include "data/loader.h"
#include "eval/evaluate.h"
#include "io/checkpoint.h"
#include "models/runtime.h"
#include "models/weights.h"
#include "train/distributed.h"
#include "train/schedule.h"
#include "util/atomic_file.h"
#include "util/clock.h"
#include "util/run_log.h"
#include "util/tfevents.h"

namespace defom::train {

namespace fs = std::filesystem;

struct Trainer::Impl {
  std::unique_ptr<OneCycleSchedule> schedule;
  std::unique_ptr<util::EventWriter> events;
  std::unique_ptr<util::JsonlLog> jsonl;
  std::ostream quiet{nullptr};  // the log of ranks other than 0 (discards everything)
};

namespace {

std::string state_key(const torch::Tensor& p) {
  return c10::guts::to_string(p.unsafeGetTensorImpl());
}

// Every parameter and buffer of the model once (shared modules appear once), in module order.
std::vector<torch::Tensor> unique_tensors(const torch::nn::Module& m) {
  std::vector<torch::Tensor> out;
  std::set<const void*> seen;
  auto add = [&](const torch::Tensor& t) {
    if (t.defined() && seen.insert(t.unsafeGetTensorImpl()).second) out.push_back(t);
  };
  for (const auto& p : m.parameters()) add(p);
  for (const auto& b : m.buffers()) add(b);
  return out;
}

// Test hook: DEFOM_TEST_VALIDATION_DELAY_S=<seconds> adds that much time to each image of a
// sharded validation, so that tests/train/test_distributed.cpp can make a validation outlast
// train.dist_timeout_s without a naturally long one. Unset (as outside tests): no delay.
double test_validation_delay_s() {
  const char* v = std::getenv("DEFOM_TEST_VALIDATION_DELAY_S");
  return v ? std::atof(v) : 0.0;
}

// Validation sharded over the ranks: each evaluates every world-th image, and the numbers are
// summed through the store-gated all-reduce whose wait is bounded by progress, not by the
// validation's length (a Things validation outlasts the 30-minute collective timeout on CPUs).
eval::Shard validation_shard(Distributed& dist, int64_t step) {
  const std::string tag = "validation/" + std::to_string(step);
  eval::Shard shard;
  shard.rank = dist.rank();
  shard.count = dist.world_size();
  shard.progress = [&dist, tag, delay_s = test_validation_delay_s()] {
    if (delay_s > 0) std::this_thread::sleep_for(std::chrono::duration<double>(delay_s));
    dist.work_progress(tag);
  };
  shard.all_reduce_sum = [&dist, tag](std::vector<double>& v) {
    v = dist.work_sum(tag, v, "validation");
  };
  return shard;
}

}  // namespace

Trainer::Trainer(const Config& cfg, TrainerOptions opts)
    : cfg_(cfg), opts_(std::move(opts)), impl_(std::make_unique<Impl>()) {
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
  for (const auto& p : util::remove_stale_temporaries(run_dir())) log << "removed " << p << "\n";
  const bool has_latest = fs::exists(latest_path());
  if (opts_.resume && !has_latest) {
    throw std::invalid_argument("--resume: no " + latest_path() + " to resume from");
  }
  if (!opts_.resume && has_latest) {
    throw std::invalid_argument("run '" + cfg_.train.name + "' already has " + latest_path() +
                                ": pass --resume to continue it, or choose another train.name "
                                "(nothing is overwritten)");
  }
  // Rank 0 alone reads pretrained weights: the broadcast below gives them to the others, so
  // they need not exist on every machine.
  if (!opts_.resume && is_main()) {
    if (!cfg_.train.restore_ckpt.empty()) {
      auto r = models::load_checkpoint(model_, cfg_.train.restore_ckpt, cfg_.train.restore_strict);
      log << "restored " << r.loaded << " tensors from " << cfg_.train.restore_ckpt;
      if (!r.missing.empty()) log << " (" << r.missing.size() << " missing keys kept initialised)";
      if (!r.unexpected.empty()) log << " (" << r.unexpected.size() << " unexpected keys ignored)";
      log << "\n";
    } else if (!cfg_.model.dav2_checkpoint.empty() && cfg_.model.uses_dav2()) {
      if (!fs::exists(cfg_.model.dav2_checkpoint)) {
        throw std::invalid_argument(
            "model.dav2_checkpoint " + cfg_.model.dav2_checkpoint +
            " does not exist: put the Depth Anything V2 weights there, or set "
            "model.dav2_checkpoint='' to train from random DINOv2 weights");
      }
      auto r = models::load_dav2_checkpoint(model_, cfg_.model.dav2_checkpoint);
      log << "loaded Depth Anything V2 weights (" << r.loaded << " tensors) from "
          << cfg_.model.dav2_checkpoint << "\n";
    }
  }
  model_->to(torch::Device(cfg_.train.device));
  // NCHW by default: channels-last gradients differ from the reference's by up to 1e-3 relative
  // on this build (the golden step bar is 1e-4), while inference parity holds in both formats.
  if (models::use_channels_last(cfg_.train.channels_last)) model_->to_channels_last();
  opt_ = make_adamw(model_, cfg_.train.lr, cfg_.train.wdecay);
  impl_->schedule = std::make_unique<OneCycleSchedule>(cfg_.train.lr, cfg_.train.num_steps + 100);
  if (opts_.resume) {
    load_state(latest_path());
    log << "resumed " << latest_path() << " at step " << step_ << "\n";
  }
  if (world > 1) {
    auto& dist = *opts_.dist;
    // All ranks must continue from the same point of the same run.
    const std::vector<int64_t> mine = {step_, loader_epoch_, loader_batch_};
    const auto main_pos = dist.broadcast_ints(mine);
    const bool same = main_pos == mine;
    const auto agree = dist.average({same ? 1.0 : 0.0});
    if (agree[0] != 1.0) {
      throw DistributedError("rank " + std::to_string(dist.rank()) + ": the ranks resumed from " +
                             "different points (rank 0 at step " + std::to_string(main_pos[0]) +
                             ", this rank at step " + std::to_string(step_) + "): every rank " +
                             "must read the same " + latest_path());
    }
    // Validation is sharded over the ranks: all of them validate the same set, or none.
    const std::vector<int64_t> val_mine = {
        opts_.validation ? 1 : 0,
        opts_.validation ? static_cast<int64_t>(opts_.validation->size()) : 0};
    const bool val_same = dist.broadcast_ints(val_mine) == val_mine;
    if (dist.average({val_same ? 1.0 : 0.0})[0] != 1.0) {
      throw DistributedError(
          "rank " + std::to_string(dist.rank()) +
          ": the ranks disagree on validation (this rank: " +
          (opts_.validation ? std::to_string(val_mine[1]) + " images" : std::string("none")) +
          "): every rank needs the same validation set (or --no-validation "
          "on all of them)");
    }
    // DDP's initial synchronisation: rank 0's parameters and buffers everywhere.
    dist.broadcast(unique_tensors(*model_));
    log << "distributed: " << world << " ranks (Gloo on " << dist.endpoint() << "), "
        << cfg_.train.batch_size / world << " of the batch of " << cfg_.train.batch_size
        << " on each\n";
  }
  if (is_main()) {
    fs::create_directories(run_dir());
    save_config(cfg_, (fs::path(run_dir()) / "config.yaml").string());
    // The weights before training: what "untrained" means in before/after comparisons.
    if (!opts_.resume)
      models::save_checkpoint(model_, (fs::path(run_dir()) / "initial.pth").string());
  }
  log << "model: " << cfg_.model.dinov2_encoder
      << (cfg_.model.uses_dav2() ? "" : " (no DAv2: RAFT-Stereo baseline)") << ", " << std::fixed
      << std::setprecision(2) << model_->count_parameters(true) / 1e6 << "M trainable parameters ("
      << model_->count_parameters(false) / 1e6 << "M total); "
      << (model_->channels_last ? "channels-last" : "NCHW") << ", "
      << to_string(cfg_.model.precision)
      << (cfg_.model.winograd && !model_->channels_last ? " (Winograd 3x3 convolutions)" : "")
      << "\n";
}

Trainer::~Trainer() = default;

int Trainer::world_size() const { return opts_.dist ? opts_.dist->world_size() : 1; }
bool Trainer::is_main() const { return !opts_.dist || opts_.dist->is_main(); }

std::string Trainer::run_dir() const {
  return (fs::path(cfg_.train.checkpoint_dir) / cfg_.train.name).string();
}
std::string Trainer::latest_path() const { return (fs::path(run_dir()) / "latest.pth").string(); }
std::string Trainer::final_path() const {
  return (fs::path(run_dir()) / (cfg_.train.name + ".pth")).string();
}

void Trainer::save_state(const std::string& path) const {
  using c10::impl::GenericDict;
  using c10::impl::GenericList;
  GenericDict root(c10::StringType::get(), c10::AnyType::get());
  GenericDict weights(c10::StringType::get(), c10::TensorType::get());
  for (const auto& [k, v] : models::state_dict(*model_)) weights.insert(k, v.detach().cpu());
  root.insert("model", weights);
  // AdamW state in PyTorch's layout (state[i] = {step, exp_avg, exp_avg_sq}), with the
  // parameter names so a resume can check it matches the model.
  GenericDict state(c10::IntType::get(), c10::AnyType::get());
  GenericList names(c10::StringType::get());
  const auto params = model_->unique_named_parameters(/*trainable_only=*/true);
  for (size_t i = 0; i < params.size(); ++i) {
    names.push_back(params[i].first);
    auto it = opt_->state().find(state_key(params[i].second));
    if (it == opt_->state().end()) continue;
    auto& s = static_cast<torch::optim::AdamWParamState&>(*it->second);
    GenericDict entry(c10::StringType::get(), c10::AnyType::get());
    entry.insert("step", static_cast<int64_t>(s.step()));
    entry.insert("exp_avg", s.exp_avg().cpu());
    entry.insert("exp_avg_sq", s.exp_avg_sq().cpu());
    state.insert(static_cast<int64_t>(i), entry);
  }
  GenericDict optimizer(c10::StringType::get(), c10::AnyType::get());
  optimizer.insert("state", state);
  optimizer.insert("param_names", names);
  root.insert("optimizer", optimizer);
  root.insert("step", step_);
  root.insert("epoch", loader_epoch_);
  root.insert("batch", loader_batch_);
  auto gen = at::detail::getDefaultCPUGenerator();
  {
    std::lock_guard<std::mutex> lock(gen.mutex());
    root.insert("rng_cpu", gen.get_state());
  }
  root.insert("config", to_yaml(cfg_));
  io::save_pickle(path, root);
}

void Trainer::load_state(const std::string& path) {
  // All or nothing: every part of the file is read and checked before anything of the trainer
  // changes, so a refused checkpoint leaves weights, optimizer, counters and RNG as they were.
  const io::StateDict sd = io::load_state_dict(path);
  models::check_state_dict(*model_, sd, /*strict=*/true, path);
  const auto root = io::load_pickle_file(path);
  auto need = [&](const io::PyValue* v, const std::string& what) -> const io::PyValue& {
    if (!v) throw io::CheckpointError(path + ": not a defom_train checkpoint (no '" + what + "')");
    return *v;
  };
  const int64_t step = need(root.find("step"), "step").to_int();
  const int64_t epoch = need(root.find("epoch"), "epoch").to_int();
  const int64_t batch = need(root.find("batch"), "batch").to_int();
  const auto& optimizer = need(root.find("optimizer"), "optimizer");
  const auto& names = need(optimizer.find("param_names"), "optimizer.param_names");
  const auto params = model_->unique_named_parameters(/*trainable_only=*/true);
  if (names.size() != params.size()) {
    throw io::CheckpointError(path + ": optimizer state covers " + std::to_string(names.size()) +
                              " parameters, the model has " + std::to_string(params.size()) +
                              " trainable ones");
  }
  for (size_t i = 0; i < params.size(); ++i) {
    if (names.items()[i].to_string() != params[i].first) {
      throw io::CheckpointError(path + ": optimizer parameter " + std::to_string(i) + " is " +
                                names.items()[i].to_string() + ", the model's is " +
                                params[i].first);
    }
  }
  const auto& state = need(optimizer.find("state"), "optimizer.state");
  std::vector<std::pair<size_t, std::unique_ptr<torch::optim::AdamWParamState>>> states;
  for (const auto& [key, entry] : state.dict_items()) {
    const int64_t i = key.to_int();
    if (i < 0 || i >= static_cast<int64_t>(params.size())) {
      throw io::CheckpointError(path + ": optimizer state index " + std::to_string(i) +
                                " out of range");
    }
    const auto& p = params[static_cast<size_t>(i)].second;
    auto s = std::make_unique<torch::optim::AdamWParamState>();
    s->step(need(entry.find("step"), "step").to_int());
    auto m = need(entry.find("exp_avg"), "exp_avg").to_tensor();
    auto v = need(entry.find("exp_avg_sq"), "exp_avg_sq").to_tensor();
    if (m.sizes() != p.sizes() || v.sizes() != p.sizes()) {
      throw io::CheckpointError(path + ": optimizer state of " +
                                params[static_cast<size_t>(i)].first + " has the wrong shape");
    }
    s->exp_avg(m.to(p.device()).clone());
    s->exp_avg_sq(v.to(p.device()).clone());
    states.emplace_back(static_cast<size_t>(i), std::move(s));
  }
  if (const auto* rng = root.find("rng_cpu")) {
    auto gen = at::detail::getDefaultCPUGenerator();
    std::lock_guard<std::mutex> lock(gen.mutex());
    try {
      gen.set_state(rng->to_tensor());  // checks the state before taking it
    } catch (const std::exception& e) {
      throw io::CheckpointError(path + ": rng_cpu is not a CPU generator state (" + e.what() + ")");
    }
  }
  // Checked: from here nothing throws for the file's content.
  models::load_state_dict(*model_, sd, /*strict=*/true, path);
  for (auto& [i, s] : states) opt_->state()[state_key(params[i].second)] = std::move(s);
  step_ = step;
  loader_epoch_ = epoch;
  loader_batch_ = batch;
}

int64_t Trainer::run() {
  auto& log = *opts_.log;
  const auto& tc = cfg_.train;
  if (!opts_.dataset) {
    opts_.dataset = data::make_training_mix(tc.train_datasets, tc.folds(), cfg_.data);
  }
  auto lopts = data::LoaderOptions::training(tc);
  const int world = world_size();
  Distributed* dist = world > 1 ? opts_.dist.get() : nullptr;
  if (dist) {
    // The reference: batch_size // world_size per rank, DistributedSampler shards; batch k of
    // every rank together is batch k of a single process with the global batch.
    lopts.batch_size = tc.batch_size / world;
    lopts.num_replicas = world;
    lopts.rank = dist->rank();
  }
  lopts.start_epoch = loader_epoch_;
  lopts.start_batch = loader_batch_;
  lopts.on_error = OnError::skip;
  lopts.warn = [&log](const std::string& m) { log << "warning: " << m << "\n"; };
  data::Loader loader(opts_.dataset, lopts);
  log << "training on " << opts_.dataset->name() << ": " << opts_.dataset->size() << " samples, "
      << loader.batches_per_epoch() << " batches of " << tc.batch_size
      << (dist ? " (" + std::to_string(lopts.batch_size) + " on each of " + std::to_string(world) +
                     " ranks)"
               : std::string())
      << " per epoch, crop " << tc.image_size[0] << "x" << tc.image_size[1] << ", "
      << tc.train_iters << " iterations (" << tc.scale_iters << " scale updates)\n";
  const std::string logdir = (fs::path(tc.log_dir) / tc.name).string();
  const bool main = is_main();
  if (main) {
    fs::create_directories(logdir);
    impl_->events = std::make_unique<util::EventWriter>(logdir);
    impl_->jsonl = std::make_unique<util::JsonlLog>((fs::path(logdir) / "train.jsonl").string());
  }
  util::RunningMeans means(tc.log_freq);
  const int64_t end =
      opts_.stop_after >= 0 ? std::min<int64_t>(opts_.stop_after, tc.num_steps) : tc.num_steps;
  util::Progress progress(tc.num_steps, "step", step_, tc.batch_size);
  const torch::Device device(tc.device);
  // BatchNorm (train.bn_mode): frozen layers stay in eval mode; training ones normalise with the
  // global batch, SyncBatchNorm over the ranks as in the authors' distributed runs.
  auto bn_frozen_at = [&tc](int64_t step) { return batch_norm_frozen_at(tc, step); };
  auto set_train_mode = [&](int64_t step) {
    model_->train();
    if (bn_frozen_at(step)) model_->freeze_bn();
  };
  set_train_mode(step_);
  bool bn_frozen = bn_frozen_at(step_);
  log << "BatchNorm: "
      << (bn_frozen ? "frozen"
          : dist    ? "trains (SyncBatchNorm)"
                    : "trains")
      << " (train.bn_mode " << to_string(tc.bn_mode) << ")\n";
  GradientHook average_gradients;
  if (dist) {
    average_gradients = [dist](const std::vector<torch::Tensor>& params) {
      dist->average_gradients(params);
    };
    // Every rank computes the same global statistics, so running statistics agree too.
    model_->set_batch_norm_group(dist->batch_norm_group());
  }
  GradientHook after_backward = average_gradients;
  if (opts_.after_backward) {
    after_backward = [average_gradients,
                      hook = opts_.after_backward](const std::vector<torch::Tensor>& params) {
      if (average_gradients) average_gradients(params);
      hook(params);
    };
  }

  while (step_ < end) {
    auto batch = loader.next();
    if (!batch) break;
    const auto pos = loader.position();
    const double lr = impl_->schedule->lr(step_);
    StepStats stats;
    try {
      if (dist) dist->set_step(step_);
      if (bn_frozen_at(step_) != bn_frozen) {
        // until_validation: frozen from the first validation on, with or without a validation set.
        bn_frozen = bn_frozen_at(step_);
        set_train_mode(step_);
        log << "BatchNorm frozen from step " << step_ << " on (train.bn_mode "
            << to_string(tc.bn_mode) << ")\n";
      }
      stats = train_step(model_, *opt_, batch->left.to(device), batch->right.to(device),
                         batch->disp.to(device), batch->valid.to(device), tc.train_iters,
                         tc.scale_iters, lr, tc.clip_grad_norm, after_backward);
      if (dist) {
        // The logged loss and metrics are those of the global batch (means of the ranks' means:
        // exact when every rank has as many valid pixels, as with dense ground truth).
        const auto m = dist->average({stats.loss, stats.metrics.epe, stats.metrics.px1,
                                      stats.metrics.px3, stats.metrics.px5});
        stats.loss = m[0];
        stats.metrics.epe = m[1];
        stats.metrics.px1 = m[2];
        stats.metrics.px3 = m[3];
        stats.metrics.px5 = m[4];
      }
    } catch (const DistributedError& e) {
      throw DistributedError(std::string(e.what()) + "; the last good checkpoint is " +
                             latest_path() + " (if any); training stopped");
    } catch (const std::exception& e) {
      std::ostringstream files;
      for (const auto& f : batch->files) files << "\n  " << f;
      throw TrainingError("step " + std::to_string(step_) + ": " + e.what() +
                          "; samples:" + files.str() + "\nthe last good checkpoint is " +
                          latest_path() + " (if any); training stopped");
    }
    ++step_;
    loader_epoch_ = pos.first;
    loader_batch_ = pos.second;
    std::map<std::string, double> scalars = {
        {"loss", stats.loss},       {"epe", stats.metrics.epe}, {"1px", stats.metrics.px1},
        {"3px", stats.metrics.px3}, {"5px", stats.metrics.px5}, {"grad_norm", stats.grad_norm}};
    const bool print = means.push(scalars);
    if (main && (print || step_ == end)) {
      auto m = means.take();
      m["lr"] = lr;
      log << progress.line(step_, m) << "\n" << std::flush;
      nlohmann::json rec = {{"step", step_}, {"lr", lr}, {"skipped", loader.skipped()}};
      for (const auto& [k, v] : m) {
        rec[k] = v;
        impl_->events->add_scalar("train/" + k, v, step_);
      }
      impl_->events->flush();
      impl_->jsonl->write(rec);
    }
    if (main && step_ % tc.save_latest_ckpt_freq == 0) save_state(latest_path());
    if (main && step_ % tc.save_ckpt_freq == 0) {
      models::save_checkpoint(
          model_,
          (fs::path(run_dir()) / (std::to_string(step_) + "_" + tc.name + ".pth")).string());
    }
    // Every rank validates its shard (eval::Shard); rank 0 alone writes the numbers.
    if (opts_.validation && step_ % tc.val_freq == 0) {
      model_->eval();
      infer::Predictor predictor(model_, cfg_.eval.valid_iters, cfg_.eval.scale_iters);
      eval::EvaluateOptions eo;
      eo.log = &log;
      eo.per_image_lines = false;
      if (dist) eo.shard = validation_shard(*dist, step_);
      const double t0 = util::monotonic_seconds();
      const auto summary =
          eval::evaluate_dataset(predictor, *opts_.validation, opts_.validation_protocol, eo)
              .accumulator.summary();
      const double secs = util::monotonic_seconds() - t0;
      if (main) {
        nlohmann::json rec = {
            {"step", step_}, {"validation", summary.to_json()}, {"validation_s", secs}};
        impl_->jsonl->write(rec);
        if (summary.epe) impl_->events->add_scalar("val/epe", *summary.epe, step_);
        if (summary.bad) impl_->events->add_scalar("val/bad", 100.0 * *summary.bad, step_);
        impl_->events->flush();
      }
      set_train_mode(step_);  // back to the chosen BatchNorm mode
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
