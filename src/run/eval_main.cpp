// defom_eval (apps/defom_eval.cpp calls eval_main): the paper's evaluation protocol on KITTI,
// Middlebury, ETH3D and Scene Flow; benchmark submissions; the DAv2 depth evaluation; the ablation
// sweep.
#include <torch/torch.h>

#include <CLI/CLI.hpp>
#include <filesystem>
#include <iostream>

#include "eval/dav2_affine.h"
#include "io/config_cli.h"
#include "models/runtime.h"
#include "run/app.h"
#include "run/eval.h"
#include "run/eval_sweep.h"
#include "run/mains.h"

namespace defom::run {

namespace {

// Everything defom_eval's flags set besides configuration keys.
struct EvalFlags {
  infer::PredictorOptions weights;
  run::EvalRunOptions run;
  run::SubmitRunOptions submit_run;
  std::vector<std::string> sweep_tables;
  std::string sweep_dir, ckpt_dir, table_out;
  bool submit = false, dav2_affine = false;
};

// The flags of an evaluation: weights, outputs, what is measured.
void add_evaluation_flags(App& a, EvalFlags& f) {
  CLI::App& app = a.cli();
  ConfigOptions& config = a.config_options();
  add_evaluation_options(app, config);
  add_iteration_options(app, config);
  refuse_renamed_option(app, "--valid-iters", "--iters", "eval.valid_iters");
  app.add_option("--ckpt", f.weights.ckpt, "DEFOM-Stereo checkpoint (.pth)");
  app.add_flag("--fill-deterministic", f.weights.fill_deterministic,
               "deterministic weights of ../shared/golden/FILL.md");
  app.add_flag("!--no-strict", f.weights.strict, "allow missing/unexpected checkpoint keys");
  app.add_option("--save-dir", f.run.evaluate.save_dir,
                 "write colourised disparity, error map and PFM per image, and metric depth where "
                 "the sample has a calibration file (--dav2-affine: the raw and the aligned "
                 "depth as PFM)");
  app.add_option("--json", f.run.json_out, "write all numbers to this JSON file");
  app.add_flag("--indetail", f.run.evaluate.indetail,
               "Middlebury: occluded / non-occluded / textureless regions");
  app.add_option("--limit", f.run.evaluate.limit,
                 "evaluate only the first N images of each dataset");
  a.add_threads_option();
  app.add_flag("--confidence", f.run.evaluate.confidence,
               "left-right consistency confidence (a second forward per image on the mirrored, "
               "swapped pair): its sparsification curve and area beside the oracle's and a "
               "random order's, in the log, the JSON and the markdown table");
  add_key_option(app, config, "--lr-tau", "camera.lr_tau",
                 "left-right consistency threshold in pixels (default 1)");
  app.add_flag("--time-960x540", f.run.timing.enabled,
               "also time one forward of a synthetic 960x540 input after a warm-up (the "
               "paper's runtime column; slow on CPU); JSON key time_960x540_s");
  app.add_option("--timing-warmup", f.run.timing.warmup,
                 "untimed forwards before the timed one (--time-960x540; --submit: on each "
                 "dataset's first image)")
      ->capture_default_str();
}

// The other modes: submissions, the DAv2 depth alone, the ablation sweep and its table.
void add_mode_flags(CLI::App& app, EvalFlags& f) {
  auto* submit_flag = app.add_flag(
      "--submit", f.submit,
      "benchmark submission: run on the TEST split of each --dataset (kitti12 | kitti15 | "
      "middlebury | eth3d) and write the benchmark's files into --out");
  app.add_option("--out", f.submit_run.out_dir,
                 "--sweep: the markdown table file (as --table); --submit: output folder (KITTI "
                 "disp_0/<name>.png, Middlebury "
                 "<split><res>/<scene>/disp0<METHOD>.pfm + time<METHOD>.txt, ETH3D "
                 "low_res_two_view/<scene>.pfm + <scene>.txt)");
  app.add_option("--method", f.submit_run.method, "--submit: Middlebury method name")
      ->capture_default_str();
  app.add_flag("--submit-training", f.submit_run.middlebury_training,
               "--submit: Middlebury also writes training<res> (official scenes), which "
               "MiddEval3 uploads require");
  auto* dav2_flag = app.add_flag(
      "--dav2-affine", f.dav2_affine,
      "evaluate the Depth Anything V2 depth alone: per image least-squares scale and shift to "
      "the ground truth, mean EPE and STD of gt/max(aligned,0.05) per dataset (needs "
      "model.depth_init; weights from --ckpt, model.dav2_checkpoint or --fill-deterministic)");
  auto* sweep_opt = app.add_option(
      "--sweep", f.sweep_dir,
      "ablation: evaluate every *.yaml variant config of this folder (e.g. configs/ablation) "
      "and print the Table-3 markdown table; weights <ckpt-dir>/<variant>.pth or "
      "--fill-deterministic; --set overrides apply to every variant");
  app.add_option("--ckpt-dir", f.ckpt_dir, "--sweep: folder of <variant>.pth checkpoints");
  app.add_option("--table", f.table_out, "--sweep / --sweep-table: write the markdown table here");
  auto* table_opt = app.add_option(
      "--sweep-table", f.sweep_tables,
      "assemble the ablation table from JSON files of earlier runs (--json of single "
      "evaluations with a \"variant\" key, or of --sweep) and exit");
  submit_flag->excludes(dav2_flag)->excludes(sweep_opt)->excludes(table_opt);
  dav2_flag->excludes(sweep_opt)->excludes(table_opt);
  sweep_opt->excludes(table_opt);
}

// --sweep: each variant config of the folder with the --set and flag overrides.
int sweep_mode(const App& a, const EvalFlags& f) {
  const ConfigOptions& config = a.config_options();
  if (!config.config_files.empty() || !f.weights.ckpt.empty()) {
    throw std::invalid_argument(
        "--sweep takes the variant configs from its folder and the checkpoints from "
        "--ckpt-dir: do not combine it with --config or --ckpt (use --set)");
  }
  run::EvalSweepOptions w;
  w.config_dir = f.sweep_dir;
  w.overrides = layered_overrides(config);
  const auto variant_configs = [&] {
    std::vector<std::pair<std::string, Config>> out;
    for (const auto& file : run::list_variant_configs(f.sweep_dir))
      out.emplace_back(std::filesystem::path(file).stem().string(),
                       load_config({file}, w.overrides));
    return out;
  };
  if (maybe_print_variant_configs(config, variant_configs, std::cout)) return 0;
  w.ckpt_dir = f.ckpt_dir;
  w.fill_deterministic = f.weights.fill_deterministic;
  w.strict = f.weights.strict;
  w.timing = f.run.timing;
  w.evaluate = f.run.evaluate;
  w.json_out = f.run.json_out;
  w.table_out = f.table_out.empty() ? f.submit_run.out_dir : f.table_out;  // --out: the table
  const auto doc = run::run_eval_sweep(w, std::cout);
  return doc["failed"].get<int>() > 0 ? 1 : 0;
}

// --dav2-affine: the DAv2 depth of the configured variant, aligned per image.
void run_dav2(const Config& cfg, const EvalFlags& f) {
  eval::Dav2RunOptions r;
  r.json_out = f.run.json_out;
  r.save_dir = f.run.evaluate.save_dir;
  r.log = &std::cout;
  r.limit = f.run.evaluate.limit;
  eval::Dav2DepthPredictor predictor(cfg.model, f.weights);
  eval::run_dav2_affine(predictor, cfg, r, std::cout);
}

}  // namespace

int eval_main(int argc, char** argv) {
  App a(
      "defom_eval",
      "defom_eval: evaluate DEFOM-Stereo with the reference protocol (padding to 32, valid masks,\n"
      "thresholds and averaging per dataset); prints per-image lines, the reference's summary\n"
      "lines and a markdown table, and writes every number as JSON.\n"
      "Other modes: --submit (benchmark files for the test splits), --dav2-affine (the Depth\n"
      "Anything V2 depth alone, scale/shift aligned), --sweep (the Table-3 ablation table).",
      "  defom_eval --ckpt checkpoints/defomstereo_vits_sceneflow.pth --dataset middlebury --res "
      "half\n"
      "  defom_eval --sweep configs/ablation --ckpt-dir checkpoints/ablation --dataset things");
  EvalFlags f;
  add_evaluation_flags(a, f);
  add_mode_flags(a.cli(), f);
  return a.run(argc, argv, [&]() -> int {
    models::configure_runtime(a.threads());
    f.run.evaluate.log = &std::cout;
    if (!f.sweep_tables.empty()) {
      run::write_sweep_table(f.sweep_tables, f.table_out, std::cout);
      return 0;
    }
    if (!f.sweep_dir.empty()) return sweep_mode(a, f);
    const auto resolved = a.resolve_config();
    if (!resolved) return 0;
    const Config& cfg = *resolved;
    models::check_precision(cfg.model.precision);
    if (f.dav2_affine) {
      run_dav2(cfg, f);
      return 0;
    }
    const infer::Predictor predictor(cfg, f.weights);
    if (f.submit) {
      f.submit_run.json_out = f.run.json_out;
      f.submit_run.limit = f.run.evaluate.limit;
      f.submit_run.warmup = f.run.timing.warmup;
      run::run_submission(predictor, cfg, f.submit_run, std::cout);
      return 0;
    }
    run::run_evaluation(predictor, cfg, f.run, std::cout);
    return 0;
  });
}

}  // namespace defom::run
