#include "run/variants.h"

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <sstream>
#include <stdexcept>

#include "infer/predictor.h"
#include "util/atomic_file.h"

namespace defom::run {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

std::string fixed(double v, int precision) {
  std::ostringstream o;
  o << std::fixed << std::setprecision(precision) << v;
  return o.str();
}

std::string number_or(const json& j, int precision, const char* missing = "n/a") {
  return j.is_number() ? fixed(j.get<double>(), precision) : std::string(missing);
}

std::string threshold_text(double t) {
  std::ostringstream o;
  o << t;
  return o.str();
}

// The keys of `object` in the order the document records (`order`: JSON objects are sorted),
// then any it does not list.
std::vector<std::string> recorded_order(const json& v, const char* object, const char* order) {
  std::vector<std::string> keys;
  if (v.contains(order) && v[order].is_array()) {
    for (const auto& k : v[order]) keys.push_back(k.get<std::string>());
  }
  for (const auto& item : v[object].items()) {
    if (std::find(keys.begin(), keys.end(), item.key()) == keys.end()) keys.push_back(item.key());
  }
  return keys;
}

struct MetricColumn {
  std::string key;     // protocol name in the document's "datasets"
  std::string header;  // e.g. "KITTI2015 Bad3 (%)"
  bool epe = false;    // EPE (things) or the protocol's Bad rate
};

// One column per evaluated dataset, in first-seen order over the variants.
std::vector<MetricColumn> metric_columns(const std::vector<json>& variants) {
  std::vector<MetricColumn> cols;
  for (const auto& v : variants) {
    if (!v.contains("datasets") || !v["datasets"].is_object()) continue;
    for (const auto& key : recorded_order(v, "datasets", "dataset_order")) {
      if (!v["datasets"].contains(key)) continue;
      if (std::any_of(cols.begin(), cols.end(),
                      [&](const MetricColumn& c) { return c.key == key; }))
        continue;
      const auto& ds = v["datasets"][key];
      const std::string display = ds.value("dataset", key);
      const auto& p = ds.contains("protocol") ? ds["protocol"] : json::object();
      MetricColumn c;
      c.key = key;
      c.epe = p.value("name", std::string()) == "things";
      c.header = c.epe ? display + " EPE"
                       : display + " Bad" + threshold_text(p.value("bad_threshold", 0.0)) + " (%)";
      cols.push_back(c);
    }
  }
  return cols;
}

// A training sweep's grid keys, in the sweep's axis order.
std::vector<std::string> grid_columns(const std::vector<json>& variants) {
  std::vector<std::string> keys;
  for (const auto& v : variants) {
    if (!v.contains("grid") || !v["grid"].is_object()) continue;
    for (const auto& k : recorded_order(v, "grid", "grid_order")) {
      if (std::find(keys.begin(), keys.end(), k) == keys.end()) keys.push_back(k);
    }
  }
  return keys;
}

std::string table_row(const json& v, const std::vector<std::string>& grid_keys, bool trained,
                      const std::vector<MetricColumn>& cols) {
  const auto m = v.contains("model") ? v["model"] : json::object();
  const auto flag = [&](const char* k) -> std::string {
    if (!m.contains(k)) return "?";
    return m[k].get<bool>() ? "✓" : " ";
  };
  std::ostringstream o;
  o << "| " << v.value("variant", std::string("?")) << " | " << flag("use_defom_context") << " | "
    << flag("use_defom_feature") << " | " << flag("depth_init") << " | " << flag("scale_update")
    << " | ";
  for (const auto& k : grid_keys) {
    const bool has = v.contains("grid") && v["grid"].is_object() && v["grid"].contains(k);
    o << (has ? v["grid"][k].get<std::string>() : std::string("-")) << " | ";
  }
  o << (m.contains("trainable_parameters") ? fixed(m["trainable_parameters"].get<double>() / 1e6, 2)
                                           : std::string("n/a"));
  o << " | " << (v.contains("time_960x540_s") ? number_or(v["time_960x540_s"], 3) : "-") << " |";
  if (trained) {
    o << " "
      << (v.contains("train") ? number_or(v["train"].value("seconds", json()), 0)
                              : std::string("-"))
      << " |";
  }
  for (const auto& c : cols) {
    std::string cell = "n/a";
    if (v.contains("datasets") && v["datasets"].contains(c.key)) {
      const auto& ds = v["datasets"][c.key];
      cell =
          c.epe ? number_or(ds.value("epe", json()), 3) : number_or(ds.value("bad_pct", json()), 2);
    }
    o << " " << cell << " |";
  }
  return o.str() + "\n";
}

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

json evaluate_variant(const Config& cfg, const infer::PredictorOptions& popts,
                      const eval::EvaluateOptions& evaluate, const ForwardTiming& timing,
                      std::ostream& log) {
  infer::Predictor predictor(cfg, popts);
  EvalRunOptions opts;
  opts.evaluate = evaluate;
  opts.timing = timing;
  auto doc = run_evaluation(predictor, cfg, opts, log);
  doc["checkpoint"] = popts.fill_deterministic ? "fill-deterministic" : popts.ckpt;
  return doc;
}

std::vector<json> variant_documents(const json& doc) {
  if (doc.contains("variants") && doc["variants"].is_array()) {
    return doc["variants"].get<std::vector<json>>();
  }
  if (doc.contains("model") || doc.contains("error")) return {doc};
  throw std::invalid_argument(
      "not a defom_eval document (expected \"model\" from --json or \"variants\" from --sweep)");
}

std::string sweep_table(const std::vector<json>& variants) {
  const auto cols = metric_columns(variants);
  const auto grid_keys = grid_columns(variants);
  const bool trained = std::any_of(variants.begin(), variants.end(),
                                   [](const json& v) { return v.contains("train"); });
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
  for (const auto& v : variants) o << table_row(v, grid_keys, trained, cols);
  return o.str();
}

std::string write_sweep_table(const std::vector<std::string>& json_files,
                              const std::string& table_out, std::ostream& log) {
  std::vector<json> docs;
  for (const auto& f : json_files) {
    std::ifstream in(f);
    if (!in) throw std::invalid_argument("--sweep-table: cannot read " + f);
    json doc;
    try {
      doc = json::parse(in);
    } catch (const json::exception& e) {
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

}  // namespace defom::run
