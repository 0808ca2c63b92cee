// The ablation sweep (paper Table 3): evaluate every variant config of a folder
// (configs/ablation/*.yaml) and assemble one markdown table with the paper's columns:
//   | variant | CCE | CFE | DI | SU | trainable params (M) | time 960x540 (s) | <metric> ... |
// params = trainable parameters in millions; time = one forward of a 960x540 input (optional,
// --time-960x540; "-" when not measured); per dataset its reported number: FlyingThings EPE
// (px), the others their protocol's Bad rate (%; KITTI Bad 3, Middlebury Bad 2, ETH3D Bad 1).
// Each variant's weights: <ckpt_dir>/<variant>.pth (variant = the config's file stem) or the
// deterministic fill; iterations, datasets and resolution from each variant's config after the
// overrides (defom_eval's --iters, --dataset, --res write eval.* keys).
#pragma once

#include <nlohmann/json.hpp>
#include <ostream>
#include <string>
#include <vector>

#include "eval/eval_cli.h"

namespace defom::eval {

struct SweepOptions {
  std::string config_dir;              // *.yaml in it, sorted by name
  std::vector<std::string> overrides;  // `a.b=c`, applied after each variant's config
  std::string ckpt_dir;                // <ckpt_dir>/<variant>.pth
  bool fill_deterministic = false;     // instead of ckpt_dir
  bool strict = true;
  bool time_forward = false;  // measure the 960x540 forward (time_h x time_w)
  int64_t time_h = 540, time_w = 960;
  int time_warmup = 1;
  EvaluateOptions evaluate;  // log, limit, save_dir (+ /<variant>)
  std::string json_out;      // every variant's document + the table (rewritten after each variant)
  std::string table_out;     // the markdown table
  bool stop_on_variant_error = false;  // false: a failing variant is reported, the rest run
};

// The variant configs of a folder: its *.yaml / *.yml files sorted by name.
// std::invalid_argument when the folder is missing or holds none.
std::vector<std::string> list_variant_configs(const std::string& dir);

// The table from variant documents: each is run_evaluation's JSON plus "variant" (and, when
// measured, "time_960x540_s"); a document with "error" gives a row of n/a. Dataset columns in
// first-seen order.
std::string sweep_table(const std::vector<nlohmann::json>& variants);

// Also accepts a run_sweep document ({"variants": [...]}) or a single variant document.
std::vector<nlohmann::json> variant_documents(const nlohmann::json& doc);

// --sweep-table: the table from JSON files (single-evaluation --json documents, whose variant
// name defaults to the file stem, or --sweep documents), printed to `log` and written to
// table_out when set. Returns the table.
std::string write_sweep_table(const std::vector<std::string>& json_files,
                              const std::string& table_out, std::ostream& log);

// Runs every variant; returns {"variants": [...], "table": "...", "failed": N} (also written to
// json_out; the table to table_out).
nlohmann::json run_sweep(const SweepOptions& opts, std::ostream& log);

}  // namespace defom::eval
