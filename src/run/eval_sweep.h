// defom_eval --sweep, the ablation sweep (paper Table 3): evaluate every variant config of a
// folder (configs/ablation/*.yaml) and assemble one markdown table with the paper's columns
// (run/variants.h; the 960x540 forward time with --time-960x540). Each variant's weights:
// <ckpt_dir>/<variant>.pth (variant = the config's file stem) or the deterministic fill;
// iterations, datasets and resolution from each variant's config after the overrides (defom_eval's
// --iters, --dataset, --res write eval.* keys).
#pragma once

#include <nlohmann/json.hpp>
#include <ostream>
#include <string>
#include <vector>

#include "run/eval.h"
#include "run/variants.h"

namespace defom::run {

struct EvalSweepOptions {
  std::string config_dir;              // *.yaml in it, sorted by name
  std::vector<ConfigOverride> overrides;  // applied after each variant's config
  std::string ckpt_dir;                // <ckpt_dir>/<variant>.pth
  bool fill_deterministic = false;     // instead of ckpt_dir
  bool strict = true;
  ForwardTiming timing;            // the 960x540 forward of each variant, when enabled
  eval::EvaluateOptions evaluate;  // log, limit, save_dir (+ /<variant>)
  std::string json_out;   // every variant's document + the table (rewritten after each variant)
  std::string table_out;  // the markdown table
  bool stop_on_variant_error = false;  // false: a failing variant is reported, the rest run
};

// Runs every variant; returns {"variants": [...], "table": "...", "failed": N} (also written to
// json_out; the table to table_out).
nlohmann::json run_eval_sweep(const EvalSweepOptions& opts, std::ostream& log);

}  // namespace defom::run
