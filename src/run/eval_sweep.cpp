#include "run/eval_sweep.h"

#include <filesystem>
#include <stdexcept>

#include "infer/predictor.h"
#include "util/atomic_file.h"

namespace defom::run {

namespace fs = std::filesystem;

nlohmann::json run_eval_sweep(const EvalSweepOptions& opts, std::ostream& log) {
  if (opts.fill_deterministic == !opts.ckpt_dir.empty()) {
    throw std::invalid_argument("sweep: give either --ckpt-dir DIR or --fill-deterministic");
  }
  const auto configs = list_variant_configs(opts.config_dir);
  nlohmann::json doc;
  doc["mode"] = "sweep";
  doc["config_dir"] = opts.config_dir;
  doc["variants"] = nlohmann::json::array();
  int failed = 0;
  const auto write_outputs = [&]() {
    std::vector<nlohmann::json> variants = doc["variants"].get<std::vector<nlohmann::json>>();
    doc["table"] = sweep_table(variants);
    doc["failed"] = failed;
    if (!opts.json_out.empty()) util::write_file_atomic(opts.json_out, doc.dump(2) + "\n");
  };
  for (size_t k = 0; k < configs.size(); ++k) {
    const std::string& file = configs[k];
    const std::string variant = fs::path(file).stem().string();
    log << "=== variant " << (k + 1) << "/" << configs.size() << ": " << variant << " (" << file
        << ")\n"
        << std::flush;
    nlohmann::json vdoc;
    nlohmann::json switches;  // the variant's ablation switches, known once its config loads
    try {
      const Config cfg = load_config({file}, opts.overrides);
      switches = model_switches(cfg.model);
      infer::PredictorOptions popts;
      popts.fill_deterministic = opts.fill_deterministic;
      popts.strict = opts.strict;
      if (!opts.fill_deterministic) {
        popts.ckpt = (fs::path(opts.ckpt_dir) / (variant + ".pth")).string();
        if (!fs::exists(popts.ckpt)) {
          throw std::invalid_argument("checkpoint not found: " + popts.ckpt +
                                      " (expected <ckpt-dir>/<variant>.pth)");
        }
      }
      auto evaluate = opts.evaluate;
      if (!evaluate.save_dir.empty()) evaluate.save_dir += "/" + variant;
      vdoc = evaluate_variant(cfg, popts, evaluate, opts.timing, log);
    } catch (const std::exception& e) {
      if (opts.stop_on_variant_error) throw;
      ++failed;
      log << "error: variant " << variant << ": " << e.what() << "\n";
      vdoc = nlohmann::json::object();
      vdoc["error"] = e.what();
      if (!switches.is_null()) vdoc["model"] = switches;
    }
    vdoc["variant"] = variant;
    vdoc["config"] = file;
    doc["variants"].push_back(vdoc);
    write_outputs();
  }
  write_outputs();
  const std::string table = doc["table"].get<std::string>();
  log << "\n=== ablation (" << configs.size() << " variants";
  if (failed > 0) log << ", " << failed << " failed";
  log << ")\n" << table;
  if (!opts.table_out.empty()) {
    util::write_file_atomic(opts.table_out, table);
    log << "wrote " << opts.table_out << "\n";
  }
  if (!opts.json_out.empty()) log << "wrote " << opts.json_out << "\n";
  return doc;
}

}  // namespace defom::run
