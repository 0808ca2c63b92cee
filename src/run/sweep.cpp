#include "run/sweep.h"

#include <algorithm>
#include <cctype>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <sstream>
#include <stdexcept>

#include "infer/predictor.h"
#include "run/variants.h"
#include "train/trainer.h"
#include "util/atomic_file.h"
#include "util/clock.h"
#include "util/strings.h"

namespace defom::run {

namespace fs = std::filesystem;

namespace {

// Keys the sweep sets itself: every variant trains into its own folder under <out>.
const std::vector<std::string> kOwnedKeys = {"train.name", "train.checkpoint_dir", "train.log_dir"};

using util::trim;

std::string key_of(const std::string& assignment) {
  return trim(assignment.substr(0, assignment.find('=')));
}

std::string name_part(const std::string& text) {
  std::string out;
  for (char c : text) {
    const bool ok =
        std::isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '=' || c == '-';
    out += ok ? c : '_';
  }
  return out;
}

// The first line where two YAML dumps differ, to name what changed.
std::string first_difference(const std::string& a, const std::string& b) {
  std::istringstream sa(a), sb(b);
  std::string la, lb;
  while (true) {
    const bool ga = static_cast<bool>(std::getline(sa, la));
    const bool gb = static_cast<bool>(std::getline(sb, lb));
    if (!ga && !gb) return "";
    if (!ga || !gb || la != lb)
      return "'" + trim(ga ? la : "") + "' now '" + trim(gb ? lb : "") + "'";
  }
}

nlohmann::json read_json(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot read " + path);
  try {
    return nlohmann::json::parse(in);
  } catch (const nlohmann::json::exception& e) {
    throw std::runtime_error(path + ": not JSON (" + e.what() + ")");
  }
}

std::string result_path(const TrainingSweepOptions& opts, const Variant& v) {
  return (fs::path(opts.out) / "variants" / (v.name + ".json")).string();
}

std::string timing_path(const TrainingSweepOptions& opts, const Variant& v) {
  return (fs::path(opts.out) / "variants" / (v.name + ".train.json")).string();
}

// What a variant's weights depend on: its configuration but the evaluation's sections (eval,
// camera), which only decide how the trained weights are scored (and what training validation
// logs), and the process layout (dist).
Config training_part(Config cfg) {
  cfg.eval = EvalConfig();
  cfg.camera = CameraConfig();
  cfg.dist = DistConfig();
  return cfg;
}

// A finished variant's result when it is still valid for this configuration; null when there is
// none (or it recorded an error: redone). A result made with another configuration is refused:
// its numbers would silently stand for a different experiment.
nlohmann::json finished_result(const TrainingSweepOptions& opts, const Variant& v) {
  const auto path = result_path(opts, v);
  if (!fs::exists(path)) return nullptr;
  auto doc = read_json(path);
  if (doc.contains("error")) return nullptr;
  Config made;
  apply_yaml_text(made, doc.value("config_yaml", std::string()), path + " (config_yaml)");
  const std::string made_training = to_yaml(training_part(made));
  const std::string training = to_yaml(training_part(v.config));
  if (made_training != training) {
    throw std::invalid_argument(
        "variant " + v.name + ": " + path + " was made with another configuration (" +
        first_difference(made_training, training) + "): remove it and checkpoints/" + v.name +
        "/, or use another --out");
  }
  if (made != v.config) return nullptr;  // same training, other evaluation: evaluate again
  return doc;
}

// Refuses a variant whose run under <out> was started with another configuration: resuming it
// with another budget or switch would mix two experiments into one checkpoint.
void check_same_experiment(const TrainingSweepOptions& opts, const Variant& v) {
  (void)finished_result(opts, v);  // throws on a result of another configuration
  const auto saved_config =
      fs::path(v.config.train.checkpoint_dir) / v.config.train.name / "config.yaml";
  if (!fs::exists(saved_config)) return;
  const Config before = training_part(load_config({saved_config.string()}, {}));
  if (before != training_part(v.config)) {
    throw std::invalid_argument(
        "variant " + v.name + ": " + saved_config.parent_path().string() +
        " was trained with another configuration (" +
        first_difference(to_yaml(before), to_yaml(training_part(v.config))) +
        "): remove it, or use another --out");
  }
}

// Trains (or resumes) the variant to its budget; returns false when stopped early (stop_after).
bool train_variant(const TrainingSweepOptions& opts, const Variant& v, std::ostream& log) {
  train::TrainerOptions topts;
  topts.log = &log;
  topts.stop_after = opts.stop_after;
  const auto run_dir = fs::path(v.config.train.checkpoint_dir) / v.config.train.name;
  const auto final_path = run_dir / (v.config.train.name + ".pth");
  const auto latest = run_dir / "latest.pth";
  if (fs::exists(final_path)) {
    log << "variant " << v.name << ": trained (" << final_path.string() << ")\n";
    return true;
  }
  topts.resume = fs::exists(latest);
  if (topts.resume) log << "variant " << v.name << ": resuming " << latest.string() << "\n";
  const double t0 = util::monotonic_seconds();
  int64_t reached = 0;
  {
    train::Trainer trainer(v.config, topts);
    reached = trainer.run();
  }
  const double secs = util::monotonic_seconds() - t0;
  // Training time over the sessions of a resumed run (a killed session's part is not counted).
  nlohmann::json timing = {{"seconds", 0.0}, {"sessions", 0}};
  if (fs::exists(timing_path(opts, v))) timing = read_json(timing_path(opts, v));
  timing["seconds"] = timing.value("seconds", 0.0) + secs;
  timing["sessions"] = timing.value("sessions", 0) + 1;
  timing["steps"] = reached;
  util::write_file_atomic(timing_path(opts, v), timing.dump(2) + "\n");
  return reached >= v.config.train.num_steps;
}

// The trained variant's final weights, scored as defom_eval --sweep scores a variant.
nlohmann::json evaluate_trained(const TrainingSweepOptions& opts, const Variant& v,
                                std::ostream& log) {
  const Config& cfg = v.config;
  infer::PredictorOptions popts;
  popts.ckpt =
      (fs::path(cfg.train.checkpoint_dir) / cfg.train.name / (cfg.train.name + ".pth")).string();
  return evaluate_variant(cfg, popts, opts.evaluate, opts.timing, log);
}

// This variant's entry of the table: its result, or what is known while it is pending.
nlohmann::json table_entry(const TrainingSweepOptions& opts, const Variant& v) {
  nlohmann::json doc;
  const auto path = result_path(opts, v);
  if (fs::exists(path)) {
    try {
      doc = read_json(path);
    } catch (const std::exception& e) {
      doc = {{"error", e.what()}};
    }
  }
  return doc;
}

nlohmann::json grid_json(const Variant& v) {
  nlohmann::json g = nlohmann::json::object();
  for (const auto& [k, val] : v.grid) g[k] = val;
  return g;
}

// Keys given twice, in both --set and --grid, or owned by the sweep are refused.
void check_sweep_keys(const TrainingSweepOptions& opts) {
  std::set<std::string> set_keys;
  for (const auto& o : opts.overrides) set_keys.insert(key_of(o.assignment));
  std::set<std::string> grid_keys;
  for (const auto& a : opts.grid) {
    if (!grid_keys.insert(a.key).second)
      throw std::invalid_argument("sweep: --grid " + a.key + " given twice");
    if (set_keys.count(a.key))
      throw std::invalid_argument("sweep: " + a.key + " is both --set and --grid");
  }
  for (const auto& k : kOwnedKeys) {
    if (set_keys.count(k) || grid_keys.count(k)) {
      throw std::invalid_argument("sweep: " + k +
                                  " is set by the sweep (every variant trains into "
                                  "<out>/checkpoints/<variant>): leave it out of --set/--grid");
    }
  }
}

// The grid's points as value indices per axis, the first axis varying slowest.
std::vector<std::vector<size_t>> grid_points(const std::vector<GridAxis>& grid) {
  std::vector<std::vector<size_t>> points = {{}};
  for (const auto& a : grid) {
    std::vector<std::vector<size_t>> next;
    for (const auto& p : points) {
      for (size_t i = 0; i < a.values.size(); ++i) {
        auto q = p;
        q.push_back(i);
        next.push_back(q);
      }
    }
    points = next;
  }
  return points;
}

// A variant's configuration: its own file first, then the shared ones (a budget or data file
// applies to every variant alike; a variant file that includes a recipe would otherwise reset
// it), the overrides and grid values; its name and folders under <out>; validated.
Config variant_config(const TrainingSweepOptions& opts, const std::string& name,
                      const std::string& file, const std::vector<ConfigOverride>& overrides) {
  std::vector<std::string> layers;
  if (!file.empty()) layers.push_back(file);
  layers.insert(layers.end(), opts.base_configs.begin(), opts.base_configs.end());
  Config cfg;
  try {
    cfg = load_config(layers, overrides);
  } catch (const std::exception& e) {
    throw ConfigError("sweep: variant " + name + ": " + e.what());
  }
  cfg.train.name = name;
  cfg.train.checkpoint_dir = (fs::path(opts.out) / "checkpoints").string();
  cfg.train.log_dir = (fs::path(opts.out) / "runs").string();
  // A sweep's budgets are short: keep a resume point at least every tenth of the run.
  cfg.train.save_latest_ckpt_freq =
      std::max(1, std::min(cfg.train.save_latest_ckpt_freq, cfg.train.num_steps / 10));
  validate(cfg);
  return cfg;
}

}  // namespace

GridAxis parse_grid_axis(const std::string& text) {
  const auto eq = text.find('=');
  GridAxis axis;
  if (eq != std::string::npos) axis.key = trim(text.substr(0, eq));
  if (eq == std::string::npos || axis.key.empty()) {
    throw std::invalid_argument("--grid '" + text +
                                "': expected KEY=V1,V2,... (e.g. train.lr=1e-4,2e-4)");
  }
  // Commas inside [...] or {...} belong to a value (image_size=[64,128],[96,192]).
  int depth = 0;
  std::string cur;
  const std::string rest = text.substr(eq + 1);
  for (size_t i = 0; i <= rest.size(); ++i) {
    const char c = i < rest.size() ? rest[i] : ',';
    if (c == '[' || c == '{') ++depth;
    if (c == ']' || c == '}') --depth;
    if (c == ',' && depth <= 0) {
      if (trim(cur).empty()) throw std::invalid_argument("--grid '" + text + "': empty value");
      axis.values.push_back(trim(cur));
      cur.clear();
    } else {
      cur += c;
    }
  }
  if (depth != 0) throw std::invalid_argument("--grid '" + text + "': unbalanced brackets");
  std::set<std::string> seen;
  for (const auto& val : axis.values) {
    if (!seen.insert(val).second)
      throw std::invalid_argument("--grid '" + text + "': value '" + val + "' twice");
  }
  return axis;
}

std::vector<Variant> list_variants(const TrainingSweepOptions& opts) {
  if (opts.out.empty()) throw std::invalid_argument("sweep: --out DIR is required");
  if (opts.world < 1 || opts.rank < 0 || opts.rank >= opts.world) {
    throw std::invalid_argument("sweep: --rank " + std::to_string(opts.rank) +
                                " must be in [0, --world " + std::to_string(opts.world) + ")");
  }
  std::vector<std::string> files;
  if (!opts.config_dir.empty()) {
    files = list_variant_configs(opts.config_dir);
  } else if (opts.base_configs.empty() && opts.grid.empty()) {
    throw std::invalid_argument(
        "sweep: nothing to sweep: give --configs DIR and/or --grid KEY=V1,V2");
  } else {
    files = {""};  // the base configuration alone, varied by the grid
  }
  check_sweep_keys(opts);
  std::map<std::string, int> last_part_count;  // grid keys sharing their last part get named whole
  for (const auto& a : opts.grid) ++last_part_count[a.key.substr(a.key.rfind('.') + 1)];
  const auto points = grid_points(opts.grid);
  std::vector<Variant> out;
  std::set<std::string> names;
  for (const auto& file : files) {
    for (const auto& p : points) {
      Variant v;
      v.config_file = file;
      // Named after its own file, or after the last --config when the grid varies that alone.
      v.name = !file.empty()                ? fs::path(file).stem().string()
               : !opts.base_configs.empty() ? fs::path(opts.base_configs.back()).stem().string()
                                            : "base";
      std::vector<ConfigOverride> overrides = opts.overrides;
      for (size_t i = 0; i < p.size(); ++i) {
        const auto& a = opts.grid[i];
        v.grid.emplace_back(a.key, a.values[p[i]]);
        overrides.push_back(a.key + "=" + a.values[p[i]]);
        const std::string last = a.key.substr(a.key.rfind('.') + 1);
        v.name +=
            "+" + name_part((last_part_count[last] > 1 ? a.key : last) + "=" + a.values[p[i]]);
      }
      v.config = variant_config(opts, v.name, file, overrides);
      if (!names.insert(v.name).second)
        throw std::invalid_argument("sweep: two variants are both named " + v.name);
      out.push_back(std::move(v));
    }
  }
  return out;
}

namespace {

// The table of `variants` (the sweep's list, resolved once) from their result files.
nlohmann::json write_table(const TrainingSweepOptions& opts, const std::vector<Variant>& variants) {
  std::vector<nlohmann::json> rows;
  nlohmann::json pending = nlohmann::json::array();
  for (const auto& v : variants) {
    auto doc = table_entry(opts, v);
    if (doc.is_null()) {
      pending.push_back(v.name);
      continue;
    }
    doc["variant"] = v.name;
    rows.push_back(doc);
  }
  nlohmann::json out = {{"mode", "training_sweep"},
                        {"out", opts.out},
                        {"variants", rows},
                        {"pending", pending},
                        {"table", sweep_table(rows)}};
  fs::create_directories(opts.out);
  util::write_file_atomic((fs::path(opts.out) / "sweep.json").string(), out.dump(2) + "\n");
  util::write_file_atomic((fs::path(opts.out) / "sweep.md").string(),
                          out["table"].get<std::string>());
  return out;
}

}  // namespace

nlohmann::json write_training_sweep_table(const TrainingSweepOptions& opts) {
  return write_table(opts, list_variants(opts));
}

nlohmann::json run_training_sweep(const TrainingSweepOptions& opts, std::ostream& log) {
  const auto variants = list_variants(opts);
  fs::create_directories(fs::path(opts.out) / "variants");
  size_t mine = 0;
  for (size_t k = 0; k < variants.size(); ++k)
    mine += static_cast<int>(k % opts.world) == opts.rank;
  log << "sweep: " << variants.size() << " variants";
  if (opts.world > 1)
    log << ", " << mine << " of them for process " << opts.rank << " of " << opts.world;
  log << " -> " << opts.out << "\n" << std::flush;
  // Before any work: nothing under <out> may belong to another experiment.
  for (size_t k = 0; k < variants.size(); ++k)
    if (static_cast<int>(k % opts.world) == opts.rank) check_same_experiment(opts, variants[k]);
  int failed = 0;
  bool interrupted = false;
  size_t done = 0;
  for (size_t k = 0; k < variants.size() && !interrupted; ++k) {
    if (static_cast<int>(k % opts.world) != opts.rank) continue;
    const Variant& v = variants[k];
    ++done;
    log << "=== variant " << done << "/" << mine << ": " << v.name;
    if (!v.config_file.empty()) log << " (" << v.config_file << ")";
    log << "\n" << std::flush;
    if (!finished_result(opts, v).is_null()) {
      log << "variant " << v.name << ": done, skipped (" << result_path(opts, v) << ")\n";
      continue;
    }
    nlohmann::json doc;
    try {
      if (!train_variant(opts, v, log)) {
        log << "variant " << v.name << ": stopped before step " << v.config.train.num_steps
            << " (resume with the same command)\n";
        interrupted = true;
        continue;
      }
      doc = evaluate_trained(opts, v, log);
      if (fs::exists(timing_path(opts, v))) doc["train"] = read_json(timing_path(opts, v));
    } catch (const std::exception& e) {
      if (opts.stop_on_variant_error) throw;
      ++failed;
      log << "error: variant " << v.name << ": " << e.what() << "\n";
      doc = {{"error", e.what()}};
    }
    doc["variant"] = v.name;
    doc["config"] = v.config_file;
    doc["grid"] = grid_json(v);
    doc["grid_order"] = nlohmann::json::array();
    for (const auto& kv : v.grid) doc["grid_order"].push_back(kv.first);
    doc["config_yaml"] = to_yaml(v.config);
    util::write_file_atomic(result_path(opts, v), doc.dump(2) + "\n");
    write_table(opts, variants);
  }
  auto out = write_table(opts, variants);
  out["failed"] = failed;
  out["interrupted"] = interrupted;
  log << "\n=== sweep (" << out["variants"].size() << " of " << variants.size() << " variants done";
  if (failed > 0) log << ", " << failed << " failed";
  log << ")\n"
      << out["table"].get<std::string>() << "wrote " << opts.out << "/sweep.md and sweep.json\n";
  return out;
}

}  // namespace defom::run
