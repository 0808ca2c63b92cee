#include "run/eval.h"

#include <algorithm>
#include <iomanip>
#include <stdexcept>

#include "data/datasets.h"
#include "util/atomic_file.h"

namespace defom::run {

nlohmann::json model_switches(const ModelConfig& cfg) {
  return {{"encoder", cfg.dinov2_encoder},
          {"use_defom_context", cfg.use_defom_context},
          {"use_defom_feature", cfg.use_defom_feature},
          {"depth_init", cfg.depth_init},
          {"scale_update", cfg.scale_update}};
}

nlohmann::json model_json(const infer::Predictor& predictor, const ModelConfig& cfg) {
  auto j = model_switches(cfg);
  j["trainable_parameters"] = predictor.model()->count_parameters(true);
  j["parameters"] = predictor.model()->count_parameters(false);
  j["iters"] = predictor.iters();
  j["scale_iters"] = predictor.scale_iters();
  return j;
}

nlohmann::json run_evaluation(const infer::Predictor& predictor, const Config& cfg,
                              const EvalRunOptions& opts, std::ostream& log) {
  nlohmann::json doc;
  doc["model"] = model_json(predictor, cfg.model);
  doc["datasets"] = nlohmann::json::object();
  doc["dataset_order"] = nlohmann::json::array();  // "datasets" is keyed (sorted) by name
  std::vector<eval::DatasetSummary> summaries;
  std::vector<std::string> conf_names;
  std::vector<eval::ConfidenceSummary> conf_summaries;
  const MiddleburyRes res = cfg.eval.middlebury_res;
  for (const auto& name : cfg.eval.datasets) {
    const std::string protocol_name = eval_dataset_name(name, res);
    auto protocol = eval::protocol_for_dataset(name, cfg.data, res);
    auto dataset = data::make_eval_dataset(name, cfg.data, res);
    log << "== " << protocol.display_name << ": " << dataset->size() << " images";
    if (opts.evaluate.limit >= 0 && static_cast<size_t>(opts.evaluate.limit) < dataset->size())
      log << " (evaluating the first " << opts.evaluate.limit << ")";
    log << " (" << protocol.valid_rule() << ")\n";
    doc["dataset_order"].push_back(protocol_name);
    auto opts_ds = opts.evaluate;
    opts_ds.lr_tau = cfg.camera.lr_tau;  // the config's (defom_eval --lr-tau sets camera.lr_tau)
    opts_ds.on_error = cfg.eval.on_error;
    if (!opts_ds.save_dir.empty()) {
      // custom:<name> -> folder custom_<name>
      std::string folder = protocol_name;
      std::replace(folder.begin(), folder.end(), ':', '_');
      opts_ds.save_dir += "/" + folder;
    }
    auto result = eval::evaluate_dataset(predictor, *dataset, protocol, opts_ds);
    auto summary = result.accumulator.summary();
    if (opts.evaluate.indetail && !summary.regions.empty()) log << summary.detail_line() << "\n";
    auto j = result.accumulator.to_json(true);
    j["errors"] = result.errors;
    if (result.confidence) {
      j["confidence"] = result.confidence->to_json();
      conf_names.push_back(protocol.display_name);
      conf_summaries.push_back(*result.confidence);
    }
    doc["datasets"][protocol_name] = j;
    summaries.push_back(summary);
  }
  if (opts.timing.enabled) {
    log << "timing one forward of a " << opts.timing.w << "x" << opts.timing.h << " input ("
        << predictor.iters() << " iterations, " << opts.timing.warmup << " warm-up)...\n"
        << std::flush;
    const double t =
        eval::time_synthetic_forward(predictor, opts.timing.h, opts.timing.w, opts.timing.warmup);
    doc["time_960x540_s"] = t;
    doc["time_input"] = {{"width", opts.timing.w}, {"height", opts.timing.h}};
    log << std::fixed << std::setprecision(3) << "time for a " << opts.timing.w << "x"
        << opts.timing.h << " input: " << t << " s\n";
  }
  auto table = eval::markdown_table(summaries, opts.evaluate.indetail);
  if (!conf_summaries.empty()) {
    const auto ct = eval::confidence_markdown_table(conf_names, conf_summaries);
    doc["confidence_table"] = ct;
    table += "\n" + ct;
  }
  doc["table"] = table;
  log << "\n" << table;
  log << "trainable parameters: " << std::fixed << std::setprecision(2)
      << predictor.model()->count_parameters(true) / 1e6 << "M\n";
  if (!opts.json_out.empty()) {
    util::write_file_atomic(opts.json_out, doc.dump(2) + "\n");
    log << "wrote " << opts.json_out << "\n";
  }
  return doc;
}

nlohmann::json run_submission(const infer::Predictor& predictor, const Config& cfg,
                              const SubmitRunOptions& opts, std::ostream& log) {
  if (opts.out_dir.empty()) throw std::invalid_argument("--submit needs --out DIR");
  const std::vector<std::string>& datasets = cfg.eval.datasets;
  if (datasets.empty()) throw std::invalid_argument("--submit needs --dataset (eval.datasets)");
  const auto has = [&](const char* n) {
    return std::find(datasets.begin(), datasets.end(), n) != datasets.end();
  };
  if (has("kitti12") && has("kitti15")) {
    throw std::invalid_argument(
        "KITTI 2012 and 2015 submissions both use disp_0/: write them to separate --out "
        "folders");
  }
  for (const auto& name : datasets) eval::submission_format(name);  // fail before any work
  nlohmann::json doc;
  doc["mode"] = "submission";
  doc["model"] = model_json(predictor, cfg.model);
  doc["out"] = opts.out_dir;
  doc["method"] = opts.method;
  for (const auto& name : datasets) {
    const std::string format = eval::submission_format(name);
    std::vector<data::Split> splits = {data::Split::Test};
    if (format == "middlebury" && opts.middlebury_training) splits.push_back(data::Split::Train);
    for (const auto split : splits) {
      data::DatasetOptions dopts;
      dopts.split = split;
      dopts.middlebury_res = cfg.eval.middlebury_res;
      // Middlebury training: the official scenes (MiddEval3/official_train.txt), as evaluated.
      dopts.evaluation = split == data::Split::Train;
      const auto dataset = data::make_dataset(name, cfg.data, dopts);
      eval::SubmissionOptions so;
      so.log = &log;
      so.out_dir = opts.out_dir;
      so.format = format;
      so.method = opts.method;
      so.on_error = cfg.eval.on_error;
      so.limit = opts.limit;
      so.warmup = opts.warmup;
      std::string key = name;
      if (format == "middlebury") {
        so.middlebury_res = eval_dataset_name(name, cfg.eval.middlebury_res).back();
        so.middlebury_split = split == data::Split::Test ? "test" : "training";
        key = "middlebury_" + so.middlebury_split + std::string(1, so.middlebury_res);
      }
      so.display_name = dataset->name() + (split == data::Split::Test ? " test" : " training");
      log << "== submission " << so.display_name << ": " << dataset->size() << " images -> "
          << opts.out_dir << "\n"
          << std::flush;
      const auto result = eval::write_submission_dataset(predictor, *dataset, so);
      auto j = result.to_json();
      j["format"] = format;
      doc["datasets"][key] = j;
      log << "wrote " << result.images.size() << " " << format << " result(s)";
      if (result.errors > 0) log << ", " << result.errors << " error(s)";
      if (!result.images.empty()) {
        log << std::fixed << std::setprecision(3) << ", mean runtime "
            << j["mean_runtime_s"].get<double>() << " s";
      }
      log << "\n";
    }
  }
  if (!opts.json_out.empty()) {
    util::write_file_atomic(opts.json_out, doc.dump(2) + "\n");
    log << "wrote " << opts.json_out << "\n";
  }
  return doc;
}

}  // namespace defom::run
