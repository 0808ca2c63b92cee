// defom_sweep (apps/defom_sweep.cpp calls sweep_main): train and evaluate every variant of an
// experiment (a folder of configs and/or a grid of overrides) with one budget; resumable; one table
// (train/experiments.h).
#include <CLI/CLI.hpp>
#include <iostream>

#include "io/config_cli.h"
#include "models/runtime.h"
#include "run/app.h"
#include "run/mains.h"
#include "run/sweep.h"

namespace defom::run {

int sweep_main(int argc, char** argv) {
  App a(
      "defom_sweep",
      "defom_sweep: train and evaluate every variant of an experiment with one budget.\n"
      "Variants: each config of --configs DIR (then the --config files: the shared budget and "
      "data) and/or each point of "
      "the --grid axes. Each is trained into <out>/checkpoints/<variant>/, resumed if a previous "
      "sweep was interrupted, skipped if it finished, evaluated; <out>/sweep.md and sweep.json "
      "hold the table of all finished variants, rewritten as each ends.\n"
      "Example (paper Table 3 on the synthetic set, 300 steps each):\n"
      "  defom_sweep --configs configs/ablation --config configs/sweep_synthetic.yaml --steps 300 "
      "--out results/ablation",
      "  defom_sweep --configs configs/ablation --config configs/sweep_synthetic.yaml --steps 300 "
      "--out results/ablation_synthetic\n"
      "  defom_sweep --config configs/quickstart.yaml --grid train.lr=1e-4,4e-4 --steps 300 --out "
      "results/grid");
  CLI::App& app = a.cli();
  ConfigOptions& config_opts = a.config_options();
  defom::run::TrainingSweepOptions opts;
  std::vector<std::string> grid;
  bool table_only = false;
  app.add_option("--configs", opts.config_dir,
                 "folder of variant configs (*.yaml, e.g. configs/ablation): one variant each");
  app.add_option("--grid", grid,
                 "KEY=V1,V2,... : one variant per value (repeatable: the product of all axes; "
                 "commas inside [..] stay in a value)");
  app.add_option("--out", opts.out, "the sweep's folder (checkpoints, logs, results, table)")
      ->required();
  add_key_option(app, config_opts, "--steps", "train.num_steps", "training steps of every variant")
      ->check(CLI::PositiveNumber);
  add_key_option(app, config_opts, "--seed", "train.seed", "seed of every variant");
  defom::add_evaluation_options(app, config_opts);
  app.add_option("--limit", opts.evaluate.limit, "evaluate the first N images of each dataset");
  app.add_flag("--time-960x540", opts.timing.enabled, "also time one 960x540 forward per variant");
  app.add_option("--rank", opts.rank, "this process's share: variants k with k % world == rank");
  app.add_option("--world", opts.world, "number of processes sharing the sweep (default 1)");
  app.add_flag("--stop-on-error", opts.stop_on_variant_error,
               "stop at the first failing variant (default: report it, run the rest)");
  app.add_flag("--table-only", table_only,
               "only write the table of the results present under --out (e.g. after a split "
               "sweep) and exit");
  a.add_threads_option();
  return a.run(argc, argv, [&]() -> int {
    opts.base_configs = config_opts.config_files;
    opts.overrides = layered_overrides(config_opts);
    for (const auto& g : grid) opts.grid.push_back(defom::run::parse_grid_axis(g));
    const auto variant_configs = [&] {
      std::vector<std::pair<std::string, defom::Config>> out;
      for (const auto& v : defom::run::list_variants(opts)) out.emplace_back(v.name, v.config);
      return out;
    };
    if (defom::maybe_print_variant_configs(config_opts, variant_configs, std::cout)) return 0;
    if (table_only) {
      const auto doc = defom::run::write_training_sweep_table(opts);
      std::cout << doc["table"].get<std::string>();
      if (!doc["pending"].empty()) std::cout << "pending: " << doc["pending"].dump() << "\n";
      return 0;
    }
    models::configure_runtime(a.threads());
    const auto doc = defom::run::run_training_sweep(opts, std::cout);
    return doc["failed"].get<int>() > 0 ? 1 : 0;
  });
}

}  // namespace defom::run
