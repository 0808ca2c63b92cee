// How a run starts (Trainer's constructor, one job each): which of a fresh run and a resume the
// files on disk allow, the starting weights, the agreement of the ranks of a distributed run,
// and the files written before the first step.
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <ostream>
#include <string>

#include "io/config.h"
#include "models/defom_stereo.h"
#include "train/train_state.h"

namespace defom::data {
class StereoDataset;
}

namespace defom::train {

class Distributed;

// <checkpoint_dir>/<name>, its latest.pth and <name>.pth.
struct RunPaths {
  explicit RunPaths(const TrainConfig& train);
  std::string dir, latest, final_weights;
};

// A resume needs latest.pth; a fresh run refuses to start where one exists (nothing is
// overwritten). std::invalid_argument naming the file.
void check_resume_point(const RunPaths& paths, const std::string& name, bool resume);

// A fresh run's starting weights: train.restore_ckpt, else model.dav2_checkpoint for the DAv2
// parts (when the variant has them), else the initialised ones. Reported on `log`.
void load_starting_weights(models::DEFOMStereo& model, const Config& cfg, std::ostream& log);

// Every rank continues from rank 0's position and validates the same set (or none); then rank
// 0's parameters and buffers are broadcast (DDP's initial synchronisation). DistributedError
// naming this rank otherwise.
void synchronise_ranks(Distributed& dist, models::DEFOMStereo& model, const TrainPosition& mine,
                       const data::StereoDataset* validation, const std::string& latest);

// Rank 0's files before the first step: config.yaml and, for a fresh run, initial.pth (what
// "untrained" means in before/after comparisons).
void write_run_start(const RunPaths& paths, const Config& cfg, const models::DEFOMStereo& model,
                     bool resume);

}  // namespace defom::train
