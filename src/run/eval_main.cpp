// defom_eval (apps/defom_eval.cpp calls eval_main): the paper's evaluation protocol on KITTI,
// Middlebury, ETH3D and Scene Flow; benchmark submissions; the DAv2 depth evaluation; the ablation
// sweep.
#include <torch/torch.h>

#include <CLI/CLI.hpp>
#include <filesystem>
#include <iostream>

#include "eval/dav2_affine.h"
#include "eval/eval_cli.h"
#include "eval/sweep.h"
#include "io/config_cli.h"
#include "models/runtime.h"
#include "run/app.h"
#include "run/mains.h"

namespace defom::run {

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
  CLI::App& app = a.cli();
  ConfigOptions& config_opts = a.config_options();
  defom::infer::PredictorOptions popts;
  defom::eval::EvalRunOptions ropts;
  defom::eval::SubmitRunOptions sopts;
  std::vector<std::string> sweep_tables;
  std::string sweep_dir, ckpt_dir, table_out;
  bool submit = false, dav2_affine = false;
  defom::add_evaluation_options(app, config_opts);
  defom::add_iteration_options(app, config_opts);
  defom::refuse_renamed_option(app, "--valid-iters", "--iters", "eval.valid_iters");
  app.add_option("--ckpt", popts.ckpt, "DEFOM-Stereo checkpoint (.pth)");
  app.add_flag("--fill-deterministic", popts.fill_deterministic,
               "deterministic weights of ../shared/golden/FILL.md");
  app.add_flag("!--no-strict", popts.strict, "allow missing/unexpected checkpoint keys");
  app.add_option("--save-dir", ropts.evaluate.save_dir,
                 "write colourised disparity, error map and PFM per image, and metric depth where "
                 "the sample has a calibration file (--dav2-affine: the raw and the aligned "
                 "depth as PFM)");
  app.add_option("--json", ropts.json_out, "write all numbers to this JSON file");
  app.add_flag("--indetail", ropts.evaluate.indetail,
               "Middlebury: occluded / non-occluded / textureless regions");
  app.add_option("--limit", ropts.evaluate.limit,
                 "evaluate only the first N images of each dataset");
  a.add_threads_option();
  app.add_flag("--confidence", ropts.evaluate.confidence,
               "left-right consistency confidence (a second forward per image on the mirrored, "
               "swapped pair): its sparsification curve and area beside the oracle's and a "
               "random order's, in the log, the JSON and the markdown table");
  defom::add_key_option(app, config_opts, "--lr-tau", "camera.lr_tau",
                        "left-right consistency threshold in pixels (default 1)");
  app.add_flag("--time-960x540", ropts.time_forward,
               "also time one forward of a synthetic 960x540 input after a warm-up (the "
               "paper's runtime column; slow on CPU); JSON key time_960x540_s");
  app.add_option("--timing-warmup", ropts.time_warmup,
                 "untimed forwards before the timed one (--time-960x540; --submit: on each "
                 "dataset's first image)")
      ->capture_default_str();

  auto* submit_flag = app.add_flag(
      "--submit", submit,
      "benchmark submission: run on the TEST split of each --dataset (kitti12 | kitti15 | "
      "middlebury | eth3d) and write the benchmark's files into --out");
  app.add_option("--out", sopts.out_dir,
                 "--sweep: the markdown table file (as --table); --submit: output folder (KITTI "
                 "disp_0/<name>.png, Middlebury "
                 "<split><res>/<scene>/disp0<METHOD>.pfm + time<METHOD>.txt, ETH3D "
                 "low_res_two_view/<scene>.pfm + <scene>.txt)");
  app.add_option("--method", sopts.method, "--submit: Middlebury method name")
      ->capture_default_str();
  app.add_flag("--submit-training", sopts.middlebury_training,
               "--submit: Middlebury also writes training<res> (official scenes), which "
               "MiddEval3 uploads require");
  auto* dav2_flag = app.add_flag(
      "--dav2-affine", dav2_affine,
      "evaluate the Depth Anything V2 depth alone: per image least-squares scale and shift to "
      "the ground truth, mean EPE and STD of gt/max(aligned,0.05) per dataset (needs "
      "model.depth_init; weights from --ckpt, model.dav2_checkpoint or --fill-deterministic)");
  auto* sweep_opt = app.add_option(
      "--sweep", sweep_dir,
      "ablation: evaluate every *.yaml variant config of this folder (e.g. configs/ablation) "
      "and print the Table-3 markdown table; weights <ckpt-dir>/<variant>.pth or "
      "--fill-deterministic; --set overrides apply to every variant");
  app.add_option("--ckpt-dir", ckpt_dir, "--sweep: folder of <variant>.pth checkpoints");
  app.add_option("--table", table_out, "--sweep / --sweep-table: write the markdown table here");
  auto* table_opt = app.add_option(
      "--sweep-table", sweep_tables,
      "assemble the ablation table from JSON files of earlier runs (--json of single "
      "evaluations with a \"variant\" key, or of --sweep) and exit");
  submit_flag->excludes(dav2_flag)->excludes(sweep_opt)->excludes(table_opt);
  dav2_flag->excludes(sweep_opt)->excludes(table_opt);
  sweep_opt->excludes(table_opt);
  return a.run(argc, argv, [&]() -> int {
    models::configure_runtime(a.threads());
    ropts.evaluate.log = &std::cout;

    if (!sweep_tables.empty()) {
      defom::eval::write_sweep_table(sweep_tables, table_out, std::cout);
      return 0;
    }

    if (!sweep_dir.empty()) {
      if (!config_opts.config_files.empty() || !popts.ckpt.empty()) {
        throw std::invalid_argument(
            "--sweep takes the variant configs from its folder and the checkpoints from "
            "--ckpt-dir: do not combine it with --config or --ckpt (use --set)");
      }
      defom::eval::SweepOptions wopts;
      wopts.config_dir = sweep_dir;
      wopts.overrides = config_opts.overrides;
      wopts.overrides.insert(wopts.overrides.end(), config_opts.flag_overrides.begin(),
                             config_opts.flag_overrides.end());
      const auto variant_configs = [&] {
        std::vector<std::pair<std::string, defom::Config>> out;
        for (const auto& file : defom::eval::list_variant_configs(sweep_dir))
          out.emplace_back(std::filesystem::path(file).stem().string(),
                           defom::load_config({file}, wopts.overrides));
        return out;
      };
      if (defom::maybe_print_variant_configs(config_opts, variant_configs, std::cout)) return 0;
      wopts.ckpt_dir = ckpt_dir;
      wopts.fill_deterministic = popts.fill_deterministic;
      wopts.strict = popts.strict;
      wopts.time_forward = ropts.time_forward;
      wopts.time_warmup = ropts.time_warmup;
      wopts.evaluate = ropts.evaluate;
      wopts.json_out = ropts.json_out;
      wopts.table_out = table_out.empty() ? sopts.out_dir : table_out;  // --out: the table
      const auto doc = defom::eval::run_sweep(wopts, std::cout);
      return doc["failed"].get<int>() > 0 ? 1 : 0;
    }

    const auto resolved = a.resolve_config();
    if (!resolved) return 0;
    const Config& cfg = *resolved;
    if (const auto w = defom::models::precision_warning(cfg.model.precision); !w.empty())
      std::cerr << w << "\n";

    if (dav2_affine) {
      defom::eval::Dav2Options dopts;
      dopts.ckpt = popts.ckpt;
      dopts.fill_deterministic = popts.fill_deterministic;
      dopts.strict = popts.strict;
      defom::eval::Dav2RunOptions dr;
      dr.json_out = ropts.json_out;
      dr.save_dir = ropts.evaluate.save_dir;
      dr.log = &std::cout;
      dr.limit = ropts.evaluate.limit;
      defom::eval::Dav2DepthPredictor predictor(cfg.model, dopts);
      defom::eval::run_dav2_affine(predictor, cfg, dr, std::cout);
      return 0;
    }

    defom::infer::Predictor predictor(cfg, popts);
    if (submit) {
      sopts.json_out = ropts.json_out;
      sopts.limit = ropts.evaluate.limit;
      sopts.warmup = ropts.time_warmup;
      defom::eval::run_submission(predictor, cfg, sopts, std::cout);
      return 0;
    }
    defom::eval::run_evaluation(predictor, cfg, ropts, std::cout);
    return 0;
  });
}

}  // namespace defom::run
