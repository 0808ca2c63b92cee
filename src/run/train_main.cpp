// defom_train (apps/defom_train.cpp calls train_main): trains DEFOM-Stereo (or an ablation variant)
// with the reference recipe.
#include <torch/torch.h>

#include <CLI/CLI.hpp>
#include <cstdlib>
#include <iostream>
#include <memory>
#include <thread>

#include "data/datasets.h"
#include "io/config_cli.h"
#include "models/runtime.h"
#include "run/app.h"
#include "run/mains.h"
#include "train/distributed.h"
#include "train/trainer.h"

namespace defom::run {

int train_main(int argc, char** argv) {
  App a("defom_train",
        "defom_train: train DEFOM-Stereo with the reference recipe (AdamW, one-cycle, sequence "
        "loss).\n"
        "Run files go to <train.checkpoint_dir>/<train.name>/ and logs to "
        "<train.log_dir>/<train.name>/.",
        "  defom_train --config configs/sceneflow.yaml\n"
        "  defom_train --config configs/quickstart.yaml --set train.num_steps=200 --resume");
  CLI::App& app = a.cli();
  ConfigOptions& config_opts = a.config_options();
  defom::train::TrainerOptions topts;
  bool no_validation = false;
  app.add_flag("--resume", topts.resume,
               "continue the run from its latest.pth (weights, optimizer, data position)");
  app.add_option("--stop-after", topts.stop_after,
                 "stop after this global step (the run can be continued later with --resume)");
  a.add_threads_option();
  app.add_flag("--no-validation", no_validation, "skip validation every train.val_freq steps");
  // Distributed data-parallel training (the dist section): torchrun's environment, then these
  // flags; scripts/train_dist.sh starts the processes.
  defom::add_distributed_options(app, config_opts, "Distributed");
  std::shared_ptr<defom::train::Distributed> group;
  return a.run(argc, argv, [&]() -> int {
    const auto resolved = a.resolve_config();
    if (!resolved) return 0;
    const Config& cfg = *resolved;
    const defom::train::DistOptions dist = defom::train::dist_options(cfg.dist);
    // N processes on one machine share its cores (as torchrun's OMP_NUM_THREADS=1 would, but
    // using them all): each gets cores / N intra-op threads unless told otherwise.
    int threads = a.threads();
    if (threads <= 0 && !std::getenv("OMP_NUM_THREADS") && dist.local_world_size > 1) {
      const int cores = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
      threads = std::max(1, cores / dist.local_world_size);
    }
    models::configure_runtime(threads, cfg.model.precision);
    if (!no_validation && (!cfg.train.val_dataset.empty() || !cfg.eval.datasets.empty())) {
      // Validation on train.val_dataset, else on the first evaluation set, if it is there.
      const auto& name =
          cfg.train.val_dataset.empty() ? cfg.eval.datasets.front() : cfg.train.val_dataset;
      try {
        topts.validation = defom::data::make_eval_dataset(name, cfg.data, cfg.eval.middlebury_res);
        topts.validation_protocol =
            defom::eval::protocol_for_dataset(name, cfg.data, cfg.eval.middlebury_res);
      } catch (const std::exception& e) {
        // An explicitly chosen validation set must be there; the default one may be absent.
        if (!cfg.train.val_dataset.empty()) throw;
        std::cerr << "defom_train: warning: no validation (" << e.what() << ")\n";
      }
    }
    try {
      if (dist.enabled()) {
        group = std::make_shared<defom::train::Distributed>(dist);
        topts.dist = group;
      }
      defom::train::Trainer trainer(cfg, topts);
      trainer.run();
    } catch (const defom::train::DistributedError& e) {
      // The process group may still hold broken connections: leave without tearing it down, so
      // a lost peer never turns into a hang here.
      std::cerr << "defom_train: error: " << e.what() << "\n" << std::flush;
      std::_Exit(3);
    }
    return 0;
  });
}

}  // namespace defom::run
