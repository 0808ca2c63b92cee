// defom_train's work: the reference recipe end to end, resumable exactly.
//
// Files of a run named N (train.name):
//   <checkpoint_dir>/N/config.yaml        the fully resolved configuration
//   <checkpoint_dir>/N/initial.pth        the weights before the first step (fresh runs)
//   <checkpoint_dir>/N/latest.pth         every save_latest_ckpt_freq steps: weights, AdamW state,
//                                         step, loader position, RNG state (resume point)
//   <checkpoint_dir>/N/<step>_N.pth       every save_ckpt_freq steps: weights only
//   <checkpoint_dir>/N/N.pth              the final weights
//   <log_dir>/N/train.jsonl, events.out.tfevents.*   the logged scalars
// In a distributed run (TrainerOptions::dist) rank 0 alone writes these files and logs; every
// rank resumes from the same latest.pth (a shared checkpoint_dir, or a copy on each machine).
// All are written atomically (temporary file + rename): an interrupted run never leaves a broken
// file where a good one was.
#pragma once

#include <torch/torch.h>

#include <functional>
#include <memory>
#include <ostream>
#include <string>

#include "eval/metrics.h"
#include "io/config.h"
#include "models/defom_stereo.h"
#include "train/run_start.h"
#include "train/step.h"

namespace defom::data {
class StereoDataset;
struct Batch;
struct LoaderOptions;
}  // namespace defom::data

namespace defom::train {

class Distributed;

struct TrainerOptions {
  bool resume = false;          // continue from latest.pth of the run
  int64_t stop_after = -1;      // stop (as if killed) after this global step; -1 = run to num_steps
  std::ostream* log = nullptr;  // progress lines; default std::cerr
  // The training data; default: make_training_mix of train.train_datasets / train_folds.
  std::shared_ptr<const data::StereoDataset> dataset;
  // Validation data (EPE etc. every val_freq steps); default: none unless eval.datasets resolve.
  std::shared_ptr<const data::StereoDataset> validation;
  eval::Protocol validation_protocol = eval::things_protocol();  // eval::protocol_for_dataset
  // Data-parallel training over the ranks of this process group (null or world size 1: a single
  // process). train.batch_size is then the global batch, split evenly over the ranks as the
  // reference does; validation is sharded over the ranks (each needs the same `validation`).
  std::shared_ptr<Distributed> dist;
  // Called on every step with the optimizer's parameters between backward and clipping, after the
  // ranks' gradients are averaged: it may change the gradients the step clips and applies (tests
  // zero them so that AdamW's weight decay alone moves the weights).
  GradientHook after_backward;
};

// Thrown when training must stop (non-finite loss or gradient): names the step and sample files;
// the last good checkpoint is kept.
class TrainingError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

class Trainer {
 public:
  Trainer(const Config& cfg, TrainerOptions opts);
  ~Trainer();
  // Trains from the current step to train.num_steps (or stop_after). Returns the step reached.
  int64_t run();

  models::DEFOMStereo& model() { return model_; }
  int64_t step() const { return step_; }
  const std::string& run_dir() const { return paths_.dir; }
  const std::string& latest_path() const { return paths_.latest; }
  const std::string& final_path() const { return paths_.final_weights; }

  // Full training state (what latest.pth holds) to `path` / from `path`.
  void save_state(const std::string& path) const;
  void load_state(const std::string& path);

 private:
  struct Impl;
  // The training loader of this rank, from the run's position.
  data::LoaderOptions loader_options(std::ostream& log) const;
  // One step of the global batch (this rank's share): train_step, the ranks' means of the
  // logged numbers; a failure names the step, the samples and the last checkpoint.
  StepStats step_once(const data::Batch& batch, double lr, const GradientHook& hook);
  int world_size() const;
  bool is_main() const;  // rank 0 (or single process): logs and writes files
  Config cfg_;
  RunPaths paths_;  // of cfg_.train
  TrainerOptions opts_;
  models::DEFOMStereo model_{nullptr};
  std::unique_ptr<torch::optim::AdamW> opt_;
  int64_t step_ = 0;
  int64_t loader_epoch_ = 0, loader_batch_ = 0;
  std::unique_ptr<Impl> impl_;
};

}  // namespace defom::train
