// defom_train: trains DEFOM-Stereo (or an ablation variant) with the reference recipe.
#include <torch/torch.h>

#include <CLI/CLI.hpp>
#include <cstdlib>
#include <iostream>
#include <memory>
#include <thread>

#include "data/datasets.h"
#include "io/config_cli.h"
#include "models/runtime.h"
#include "train/distributed.h"
#include "train/trainer.h"

int main(int argc, char** argv) {
  CLI::App app{
      "defom_train: train DEFOM-Stereo with the reference recipe (AdamW, one-cycle, sequence "
      "loss).\n"
      "Run files go to <train.checkpoint_dir>/<train.name>/ and logs to "
      "<train.log_dir>/<train.name>/."};
  defom::ConfigOptions config_opts;
  defom::add_config_options(app, config_opts);
  defom::train::TrainerOptions topts;
  int threads = 0;
  bool no_validation = false;
  app.add_flag("--resume", topts.resume,
               "continue the run from its latest.pth (weights, optimizer, data position)");
  app.add_option("--stop-after", topts.stop_after,
                 "stop after this global step (the run can be continued later with --resume)");
  app.add_option("--threads", threads, "intra-op threads (default: all cores)");
  app.add_flag("--no-validation", no_validation, "skip validation every train.val_freq steps");
  // Distributed data-parallel training: torchrun's environment (RANK, WORLD_SIZE, LOCAL_RANK,
  // LOCAL_WORLD_SIZE, MASTER_ADDR, MASTER_PORT) or these flags, which take precedence;
  // scripts/train_dist.sh starts the processes.
  defom::train::DistOptions dist;
  int rank = -1, world_size = -1, local_rank = -1, master_port = -1;
  std::string master_addr;
  app.add_option("--rank", rank, "distributed: global rank of this process (env RANK)");
  app.add_option("--world-size", world_size,
                 "distributed: number of processes (env WORLD_SIZE; 1 = single process)");
  app.add_option("--local-rank", local_rank, "distributed: rank on this machine (env LOCAL_RANK)");
  app.add_option("--master-addr", master_addr,
                 "distributed: address of rank 0's machine (env MASTER_ADDR, default 127.0.0.1)");
  app.add_option("--master-port", master_port,
                 "distributed: free TCP port on rank 0's machine (env MASTER_PORT, default 29500)");
  // The examples the docs tests parse (tests/apps/test_docs_commands.cpp).
  app.footer(
      "Examples:\n"
      "  defom_train --config configs/sceneflow.yaml\n"
      "  defom_train --config configs/quickstart.yaml --set train.num_steps=200 --resume");
  CLI11_PARSE(app, argc, argv);
  std::shared_ptr<defom::train::Distributed> group;
  try {
    auto cfg = defom::resolve_config(config_opts);
    if (defom::maybe_print_config(config_opts, cfg, std::cout)) return 0;
    dist = defom::train::dist_options_from_env();
    if (world_size >= 0) dist.world_size = world_size;
    if (rank >= 0) dist.rank = rank;
    if (local_rank >= 0) dist.local_rank = local_rank;
    if (world_size >= 0 && !std::getenv("LOCAL_WORLD_SIZE")) dist.local_world_size = world_size;
    if (local_rank < 0 && rank >= 0 && !std::getenv("LOCAL_RANK")) dist.local_rank = dist.rank;
    if (!master_addr.empty()) dist.master_addr = master_addr;
    if (master_port >= 0) dist.master_port = master_port;
    dist.timeout_s = cfg.train.dist_timeout_s;
    dist.validate();
    // N processes on one machine share its cores (as torchrun's OMP_NUM_THREADS=1 would, but
    // using them all): each gets cores / N intra-op threads unless told otherwise.
    if (threads <= 0 && !std::getenv("OMP_NUM_THREADS") && dist.local_world_size > 1) {
      const int cores = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
      threads = std::max(1, cores / dist.local_world_size);
    }
    defom::models::configure_runtime(threads, cfg.model.precision);
    if (dist.enabled()) {
      group = std::make_shared<defom::train::Distributed>(dist);
      topts.dist = group;
    }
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
    defom::train::Trainer trainer(cfg, topts);
    trainer.run();
  } catch (const defom::train::DistributedError& e) {
    // The process group may still hold broken connections: leave without tearing it down, so a
    // lost peer never turns into a hang here.
    std::cerr << "defom_train: error: " << e.what() << "\n" << std::flush;
    std::_Exit(3);
  } catch (const std::exception& e) {
    std::cerr << "defom_train: error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
