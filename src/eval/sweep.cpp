#include "eval/sweep.h"

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <sstream>
#include <stdexcept>

#include "infer/predictor.h"
#include "util/atomic_file.h"

namespace defom::eval {

namespace fs = std::filesystem;

namespace {

std::string fixed(double v, int precision) {
  std::ostringstream o;
  o << std::fixed << std::setprecision(precision) << v;
  return o.str();
}

std::string number_or(const nlohmann::json& j, int precision, const char* missing = "n/a") {
  return j.is_number() ? fixed(j.get<double>(), precision) : std::string(missing);
}

std::string threshold_text(double t) {
  std::ostringstream o;
  o << t;
  return o.str();
}

struct Column {
  std::string key;     // protocol name in the document's "datasets"
  std::string header;  // e.g. "KITTI2015 Bad3 (%)"
  bool epe = false;    // EPE (things) or the protocol's Bad rate
};

}  // namespace

std::vector<std::string> list_variant_configs(const std::string& dir) {
  if (!fs::is_directory(dir)) {
    throw std::invalid_argument("sweep: config folder not found: " + dir);
  }
  std::vector<std::string> out;
  for (const auto& e : fs::directory_iterator(dir)) {
    const auto ext = e.path().extension().string();
    if (e.is_regular_file() && (ext == ".yaml" || ext == ".yml")) out.push_back(e.path().string());
  }
  std::sort(out.begin(), out.end());
  if (out.empty()) throw std::invalid_argument("sweep: no *.yaml variant configs in " + dir);
  return out;
}

std::vector<nlohmann::json> variant_documents(const nlohmann::json& doc) {
  if (doc.contains("variants") && doc["variants"].is_array()) {
    return doc["variants"].get<std::vector<nlohmann::json>>();
  }
  if (doc.contains("model") || doc.contains("error")) return {doc};
  throw std::invalid_argument(
      "not a defom_eval document (expected \"model\" from --json or \"variants\" from --sweep)");
}

std::string sweep_table(const std::vector<nlohmann::json>& variants) {
  std::vector<Column> cols;
  for (const auto& v : variants) {
    if (!v.contains("datasets") || !v["datasets"].is_object()) continue;
    // In evaluation order when the document records it (its "datasets" object is sorted).
    std::vector<std::string> keys;
    if (v.contains("dataset_order") && v["dataset_order"].is_array()) {
      for (const auto& k : v["dataset_order"]) keys.push_back(k.get<std::string>());
    }
    for (const auto& item : v["datasets"].items()) {
      if (std::find(keys.begin(), keys.end(), item.key()) == keys.end()) keys.push_back(item.key());
    }
    for (const auto& key : keys) {
      if (!v["datasets"].contains(key)) continue;
      const auto& ds = v["datasets"][key];
      if (std::any_of(cols.begin(), cols.end(), [&](const Column& c) { return c.key == key; }))
        continue;
      Column c;
      c.key = key;
      const std::string display = ds.value("dataset", key);
      const auto& p = ds.contains("protocol") ? ds["protocol"] : nlohmann::json::object();
      c.epe = p.value("name", std::string()) == "things";
      c.header = c.epe ? display + " EPE"
                       : display + " Bad" + threshold_text(p.value("bad_threshold", 0.0)) + " (%)";
      cols.push_back(c);
    }
  }
  // Sweeps that train (train/experiments.h): a column per grid key and the training time.
  std::vector<std::string> grid_keys;
  bool trained = false;
  for (const auto& v : variants) {
    if (v.contains("grid") && v["grid"].is_object()) {
      // In the sweep's axis order when the document records it (its "grid" object is sorted).
      std::vector<std::string> keys;
      if (v.contains("grid_order") && v["grid_order"].is_array()) {
        for (const auto& k : v["grid_order"]) keys.push_back(k.get<std::string>());
      }
      for (const auto& item : v["grid"].items()) keys.push_back(item.key());
      for (const auto& k : keys) {
        if (std::find(grid_keys.begin(), grid_keys.end(), k) == grid_keys.end())
          grid_keys.push_back(k);
      }
    }
    trained = trained || v.contains("train");
  }
  std::ostringstream o;
  o << "| variant | CCE | CFE | DI | SU |";
  for (const auto& k : grid_keys) o << " " << k << " |";
  o << " trainable params (M) | time 960x540 (s) |";
  if (trained) o << " training (s) |";
  for (const auto& c : cols) o << " " << c.header << " |";
  o << "\n|---|:-:|:-:|:-:|:-:|";
  for (size_t i = 0; i < grid_keys.size(); ++i) o << ":-:|";
  o << "---:|---:|";
  if (trained) o << "---:|";
  for (size_t i = 0; i < cols.size(); ++i) o << "---:|";
  o << "\n";
  for (const auto& v : variants) {
    const auto m = v.contains("model") ? v["model"] : nlohmann::json::object();
    const auto flag = [&](const char* k) -> std::string {
      if (!m.contains(k)) return "?";
      return m[k].get<bool>() ? "✓" : " ";
    };
    o << "| " << v.value("variant", std::string("?")) << " | " << flag("use_defom_context") << " | "
      << flag("use_defom_feature") << " | " << flag("depth_init") << " | " << flag("scale_update")
      << " | ";
    for (const auto& k : grid_keys) {
      const bool has = v.contains("grid") && v["grid"].is_object() && v["grid"].contains(k);
      o << (has ? v["grid"][k].get<std::string>() : std::string("-")) << " | ";
    }
    if (m.contains("trainable_parameters")) {
      o << fixed(m["trainable_parameters"].get<double>() / 1e6, 2);
    } else {
      o << "n/a";
    }
    o << " | " << (v.contains("time_960x540_s") ? number_or(v["time_960x540_s"], 3) : "-") << " |";
    if (trained) {
      o << " "
        << (v.contains("train") ? number_or(v["train"].value("seconds", nlohmann::json()), 0)
                                : std::string("-"))
        << " |";
    }
    for (const auto& c : cols) {
      std::string cell = "n/a";
      if (v.contains("datasets") && v["datasets"].contains(c.key)) {
        const auto& ds = v["datasets"][c.key];
        cell = c.epe ? number_or(ds.value("epe", nlohmann::json()), 3)
                     : number_or(ds.value("bad_pct", nlohmann::json()), 2);
      }
      o << " " << cell << " |";
    }
    o << "\n";
  }
  return o.str();
}

std::string write_sweep_table(const std::vector<std::string>& json_files,
                              const std::string& table_out, std::ostream& log) {
  std::vector<nlohmann::json> docs;
  for (const auto& f : json_files) {
    std::ifstream in(f);
    if (!in) throw std::invalid_argument("--sweep-table: cannot read " + f);
    nlohmann::json doc;
    try {
      doc = nlohmann::json::parse(in);
    } catch (const nlohmann::json::exception& e) {
      throw std::invalid_argument("--sweep-table: " + f + ": not JSON: " + e.what());
    }
    for (auto& d : variant_documents(doc)) {
      if (!d.contains("variant")) d["variant"] = fs::path(f).stem().string();
      docs.push_back(std::move(d));
    }
  }
  const auto table = sweep_table(docs);
  log << table;
  if (!table_out.empty()) {
    util::write_file_atomic(table_out, table);
    log << "wrote " << table_out << "\n";
  }
  return table;
}

nlohmann::json run_sweep(const SweepOptions& opts, std::ostream& log) {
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
      switches = {{"encoder", cfg.model.dinov2_encoder},
                  {"use_defom_context", cfg.model.use_defom_context},
                  {"use_defom_feature", cfg.model.use_defom_feature},
                  {"depth_init", cfg.model.depth_init},
                  {"scale_update", cfg.model.scale_update}};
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
      infer::Predictor predictor(cfg, popts);
      EvalRunOptions ropts;
      ropts.evaluate = opts.evaluate;
      if (!ropts.evaluate.save_dir.empty()) ropts.evaluate.save_dir += "/" + variant;
      ropts.time_forward = opts.time_forward;
      ropts.time_h = opts.time_h;
      ropts.time_w = opts.time_w;
      ropts.time_warmup = opts.time_warmup;
      vdoc = run_evaluation(predictor, cfg, ropts, log);
      vdoc["checkpoint"] = opts.fill_deterministic ? "fill-deterministic" : popts.ckpt;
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

}  // namespace defom::eval
