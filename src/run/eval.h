// defom_eval's work, callable from the binary and from tests: evaluate one predictor on several
// benchmark datasets with the reference protocol, print the summary table, write JSON; or write
// benchmark submissions for the test splits.
#pragma once

#include <nlohmann/json.hpp>
#include <ostream>
#include <string>
#include <vector>

#include "eval/evaluate.h"
#include "io/config.h"

namespace defom::run {

// The datasets, the Middlebury resolution and what a bad sample does come from the config
// (eval.datasets, eval.middlebury_res, eval.on_error), as the left-right threshold
// (camera.lr_tau): run_evaluation sets them in `evaluate`.
// The paper's "time (s) for a 960x540 input": one timed forward of a synthetic h x w pair after
// `warmup` untimed ones (JSON "time_960x540_s"; slow on CPU).
struct ForwardTiming {
  bool enabled = false;
  int64_t h = 540, w = 960;
  int warmup = 1;
};

struct EvalRunOptions {
  std::string json_out;  // all numbers as JSON (atomic) when set
  eval::EvaluateOptions evaluate;
  ForwardTiming timing;
};

// The encoder and the ablation switches (the sweep table's CCE, CFE, DI, SU), known as soon as the
// config loads: a sweep's variant that fails later still shows what it was.
nlohmann::json model_switches(const ModelConfig& cfg);

// The JSON document's "model" entry: model_switches, parameter counts, iterations.
nlohmann::json model_json(const infer::Predictor& predictor, const ModelConfig& cfg);

// Evaluates each dataset of cfg.eval.datasets in turn; returns the JSON document (also written
// to json_out).
nlohmann::json run_evaluation(const infer::Predictor& predictor, const Config& cfg,
                              const EvalRunOptions& opts, std::ostream& log);

// The datasets (kitti12 | kitti15 | middlebury(_F|H|Q) | eth3d), the resolution of
// "middlebury" and what a bad sample does: cfg.eval.datasets, middlebury_res and on_error.
struct SubmitRunOptions {
  std::string out_dir;               // the submission root, shared by all datasets
  std::string method = "DEFOM";      // Middlebury method name
  bool middlebury_training = false;  // also write training<res> (MiddEval3 uploads need both)
  std::string json_out;              // file list and runtimes as JSON when set
  int64_t limit = -1;
  int warmup =
      1;  // untimed forwards on each dataset's first image (eval::SubmissionOptions::warmup)
};

// Writes the benchmark files of each cfg.eval.datasets entry's TEST split (data::Split::Test, no
// ground truth) into out_dir (submission.h formats; KITTI 2012 and 2015 share disp_0/ and so cannot
// go into one folder together: std::invalid_argument). Progress line per image. Returns the JSON
// document (also written to json_out).
nlohmann::json run_submission(const infer::Predictor& predictor, const Config& cfg,
                              const SubmitRunOptions& opts, std::ostream& log);

}  // namespace defom::run
