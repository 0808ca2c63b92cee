// Sweeps that train (defom_sweep): an experiment runner over variant configs and override grids.
//
// Variants = (each config of a folder, or the base config alone) x (each point of the grid).
// A variant's configuration: defaults -> its own file -> the --config files -> --set -> its grid
// values; then train.name = the variant, train.checkpoint_dir/log_dir under <out>.
// Each variant is trained with the shared budget (--steps, --seed, --set), resumed when a previous
// sweep was interrupted, skipped when it already finished with the same configuration, then
// evaluated; one table (run::sweep_table: variant, switches, grid values, trainable parameters,
// 960x540 forward time, training time, metrics) and its JSON are rewritten as each variant ends.
//
// Files under <out>:
//   checkpoints/<variant>/...   the variant's training run (train/trainer.h)
//   runs/<variant>/...          its logs
//   variants/<variant>.json     its result: evaluation document + grid values + training time
//   sweep.md, sweep.json        the table of every variant finished so far (any process)
// Variant names: <config stem>[+<key>=<value>...] (the variant's file, else the last --config)
// for the grid keys (the last part of each key,
// the whole key when two grid keys share it; characters other than [A-Za-z0-9._=-] become '_').
//
// Several processes (or machines sharing <out>) split a sweep: process `rank` of `world` takes
// every world-th variant (k % world == rank) and writes the table of all results present.
#pragma once

#include <nlohmann/json.hpp>
#include <ostream>
#include <string>
#include <utility>
#include <vector>

#include "eval/evaluate.h"
#include "io/config.h"
#include "run/eval.h"

namespace defom::run {

// One --grid KEY=V1,V2,...: values split at commas outside brackets (so [64,128] stays one).
struct GridAxis {
  std::string key;
  std::vector<std::string> values;
};
// Throws std::invalid_argument naming the text when it is not KEY=V1[,V2...].
GridAxis parse_grid_axis(const std::string& text);

struct Variant {
  std::string name;
  std::string config_file;  // the variant's own file ("" when the base config alone)
  std::vector<std::pair<std::string, std::string>> grid;  // key, value
  Config config;                                          // fully resolved, name and folders set
};

struct TrainingSweepOptions {
  // --config files: the base of a grid, or layered after each variant's file (the shared
  // budget and data of a folder sweep: configs/sweep_synthetic.yaml).
  std::vector<std::string> base_configs;
  std::string config_dir;              // --configs: one variant per *.yaml (sorted); "" = none
  std::vector<GridAxis> grid;          // --grid, in order (the first varies slowest)
  std::vector<ConfigOverride> overrides;  // --set and flags, shared by every variant (the budget, the data)
  std::string out;                     // the sweep's folder
  // The evaluation (datasets, resolution, iterations, on-error) is each variant's eval section
  // after the overrides (defom_sweep's --dataset, --res, --on-error write eval.* keys).
  eval::EvaluateOptions evaluate;      // limit, save_dir (log is the sweep's)
  ForwardTiming timing;                // also time one 960x540 forward per variant
  int rank = 0, world = 1;             // this process takes variants k % world == rank
  bool stop_on_variant_error = false;  // false: a failing variant is reported, the rest run
  // Tests: stop each variant's training after this global step, as if the process were killed
  // there (TrainerOptions::stop_after); the sweep then ends. -1 = off.
  int64_t stop_after = -1;
};

// The variants of a sweep, in order (all of them, whichever process runs them). Throws
// ConfigError / std::invalid_argument naming the variant and the problem (unknown key, a grid key
// also given with --set, a key the sweep owns: train.name, train.checkpoint_dir, train.log_dir).
std::vector<Variant> list_variants(const TrainingSweepOptions& opts);

// Runs this process's variants; returns the sweep document ({"variants": [...], "table": ...,
// "pending": [...]}, also <out>/sweep.json; the table also <out>/sweep.md).
nlohmann::json run_training_sweep(const TrainingSweepOptions& opts, std::ostream& log);

// The table and JSON from the result files present under <out> (after a split sweep, or to see
// how far one is); returns the document written.
nlohmann::json write_training_sweep_table(const TrainingSweepOptions& opts);

}  // namespace defom::run
