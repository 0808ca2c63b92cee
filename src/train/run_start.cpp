#include "train/run_start.h"

#include <filesystem>
#include <set>
#include <stdexcept>
#include <vector>

#include "data/dataset.h"
#include "models/weights.h"
#include "train/distributed.h"

namespace defom::train {

namespace fs = std::filesystem;

namespace {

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

}  // namespace

RunPaths::RunPaths(const TrainConfig& train)
    : dir((fs::path(train.checkpoint_dir) / train.name).string()),
      latest((fs::path(dir) / "latest.pth").string()),
      final_weights((fs::path(dir) / (train.name + ".pth")).string()) {}

void check_resume_point(const RunPaths& paths, const std::string& name, bool resume) {
  const bool has_latest = fs::exists(paths.latest);
  if (resume && !has_latest) {
    throw std::invalid_argument("--resume: no " + paths.latest + " to resume from");
  }
  if (!resume && has_latest) {
    throw std::invalid_argument("run '" + name + "' already has " + paths.latest +
                                ": pass --resume to continue it, or choose another train.name "
                                "(nothing is overwritten)");
  }
}

void load_starting_weights(models::DEFOMStereo& model, const Config& cfg, std::ostream& log) {
  if (!cfg.train.restore_ckpt.empty()) {
    auto r = models::load_checkpoint(model, cfg.train.restore_ckpt, cfg.train.restore_strict);
    log << "restored " << r.loaded << " tensors from " << cfg.train.restore_ckpt;
    if (!r.missing.empty()) log << " (" << r.missing.size() << " missing keys kept initialised)";
    if (!r.unexpected.empty()) log << " (" << r.unexpected.size() << " unexpected keys ignored)";
    log << "\n";
  } else if (!cfg.model.dav2_checkpoint.empty() && cfg.model.uses_dav2()) {
    if (!fs::exists(cfg.model.dav2_checkpoint)) {
      throw std::invalid_argument(
          "model.dav2_checkpoint " + cfg.model.dav2_checkpoint +
          " does not exist: put the Depth Anything V2 weights there, or set "
          "model.dav2_checkpoint='' to train from random DINOv2 weights");
    }
    auto r = models::load_dav2_checkpoint(model, cfg.model.dav2_checkpoint);
    log << "loaded Depth Anything V2 weights (" << r.loaded << " tensors) from "
        << cfg.model.dav2_checkpoint << "\n";
  }
}

void synchronise_ranks(Distributed& dist, models::DEFOMStereo& model, const TrainPosition& mine,
                       const data::StereoDataset* validation, const std::string& latest) {
  // All ranks must continue from the same point of the same run.
  const std::vector<int64_t> pos = {mine.step, mine.epoch, mine.batch};
  const auto main_pos = dist.broadcast_ints(pos);
  if (dist.average({main_pos == pos ? 1.0 : 0.0})[0] != 1.0) {
    throw DistributedError("rank " + std::to_string(dist.rank()) + ": the ranks resumed from " +
                           "different points (rank 0 at step " + std::to_string(main_pos[0]) +
                           ", this rank at step " + std::to_string(mine.step) + "): every rank " +
                           "must read the same " + latest);
  }
  // Validation is sharded over the ranks: all of them validate the same set, or none.
  const std::vector<int64_t> val_mine = {validation ? 1 : 0,
                                         validation ? static_cast<int64_t>(validation->size()) : 0};
  const bool val_same = dist.broadcast_ints(val_mine) == val_mine;
  if (dist.average({val_same ? 1.0 : 0.0})[0] != 1.0) {
    throw DistributedError(
        "rank " + std::to_string(dist.rank()) + ": the ranks disagree on validation (this rank: " +
        (validation ? std::to_string(val_mine[1]) + " images" : std::string("none")) +
        "): every rank needs the same validation set (or --no-validation on all of them)");
  }
  dist.broadcast(unique_tensors(*model));
}

void write_run_start(const RunPaths& paths, const Config& cfg, const models::DEFOMStereo& model,
                     bool resume) {
  fs::create_directories(paths.dir);
  save_config(cfg, (fs::path(paths.dir) / "config.yaml").string());
  if (!resume) models::save_checkpoint(model, (fs::path(paths.dir) / "initial.pth").string());
}

}  // namespace defom::train
