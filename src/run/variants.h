// What the two sweeps share (defom_eval --sweep, run/eval_sweep.h; defom_sweep, run/sweep.h): the
// variant configs of a folder, one variant's evaluation, and the table of every variant with the
// paper's Table 3 columns:
//   | variant | CCE | CFE | DI | SU | <grid keys> | trainable params (M) | time 960x540 (s) |
//   [training (s) |] <metric> ...
// params = trainable parameters in millions; time = one forward of a 960x540 input ("-" when not
// measured); per dataset its reported number: FlyingThings EPE (px), the others their protocol's
// Bad rate (%; KITTI Bad 3, Middlebury Bad 2, ETH3D Bad 1). A training sweep adds a column per
// grid key and the training time.
#pragma once

#include <nlohmann/json.hpp>
#include <ostream>
#include <string>
#include <vector>

#include "io/config.h"
#include "run/eval.h"

namespace defom::run {

// The variant configs of a folder: its *.yaml / *.yml files sorted by name.
// std::invalid_argument when the folder is missing or holds none.
std::vector<std::string> list_variant_configs(const std::string& dir);

// Scores the weights `popts` names (or the deterministic fill) with run_evaluation; the document
// records them as "checkpoint".
nlohmann::json evaluate_variant(const Config& cfg, const infer::PredictorOptions& popts,
                                const eval::EvaluateOptions& evaluate, const ForwardTiming& timing,
                                std::ostream& log);

// The table from variant documents: each is run_evaluation's JSON plus "variant" (a training
// sweep's also "grid", "grid_order", "train"); a document with "error" gives a row of n/a.
// Dataset columns in first-seen order.
std::string sweep_table(const std::vector<nlohmann::json>& variants);

// The variant documents of a file: a sweep's ({"variants": [...]}) or a single evaluation's.
std::vector<nlohmann::json> variant_documents(const nlohmann::json& doc);

// --sweep-table: the table from JSON files (single-evaluation --json documents, whose variant
// name defaults to the file stem, or --sweep documents), printed to `log` and written to
// table_out when set. Returns the table.
std::string write_sweep_table(const std::vector<std::string>& json_files,
                              const std::string& table_out, std::ostream& log);

}  // namespace defom::run
