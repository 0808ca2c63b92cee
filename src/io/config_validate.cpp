// Range and consistency checks of a configuration: every problem at once, each naming its key,
// its value and where it was set.
#include <algorithm>
#include <cmath>
#include <set>
#include <string>
#include <vector>

#include "io/config.h"
#include "io/config_schema.h"
#include "io/dataset_registry.h"

namespace defom {
namespace config_detail {

namespace {

class Checker {
 public:
  void add(const std::string& key, const std::string& message) {
    problems_.push_back({key, message});
  }
  template <class T>
  void one_of(const std::string& key, const T& value, const std::vector<T>& allowed,
              const std::string& what) {
    if (std::find(allowed.begin(), allowed.end(), value) == allowed.end()) add(key, what);
  }
  void range(const std::string& key, long long v, long long lo, long long hi,
             const std::string& extra = "") {
    if (v < lo || v > hi)
      add(key, "must be between " + std::to_string(lo) + " and " + std::to_string(hi) + extra);
  }
  void at_least(const std::string& key, long long v, long long lo, const std::string& extra = "") {
    if (v < lo) add(key, "must be >= " + std::to_string(lo) + extra);
  }
  void positive(const std::string& key, double v) {
    if (!(v > 0)) add(key, "must be > 0");
  }
  void two_values(const std::string& key, const std::vector<double>& v, const char* what) {
    if (v.size() != 2)
      add(key, std::string("must be two values ") + what + ", got " + std::to_string(v.size()));
    else if (v[0] > v[1])
      add(key, "the first value (min) must not exceed the second (max)");
  }
  const std::vector<Problem>& problems() const { return problems_; }

 private:
  std::vector<Problem> problems_;
};

std::string join(const std::vector<std::string>& v, const std::string& sep) {
  std::string out;
  for (size_t i = 0; i < v.size(); ++i) out += (i ? sep : "") + v[i];
  return out;
}

// A dataset name of train.train_datasets / eval.datasets / train.val_dataset: a known name, or
// custom:<name> of a data.custom entry.
void check_dataset_name(Checker& c, const std::string& key, const std::string& ds,
                        const std::vector<std::string>& known, const DataConfig& d) {
  if (is_custom_dataset(ds)) {
    const std::string name = custom_dataset_key(ds);
    if (d.custom.count(name)) return;
    std::vector<std::string> declared;
    for (const auto& kv : d.custom) declared.push_back(kv.first);
    c.add(key, "custom dataset '" + ds + "' is not declared: add data.custom." +
                   (name.empty() ? std::string("<name>") : name) + " (list or globs)" +
                   (declared.empty()
                        ? std::string(" (none are declared)")
                        : did_you_mean(name, declared) + "; declared: " + join(declared, ", ")));
    return;
  }
  if (std::find(known.begin(), known.end(), ds) == known.end())
    c.add(key, "unknown dataset '" + ds + "'" + did_you_mean(ds, known) +
                   "; known: " + join(known, ", ") + ", or custom:<name> of data.custom");
}

void check_custom(Checker& c, const std::string& name, const CustomDatasetConfig& cd) {
  const std::string k = "data.custom." + name + ".";
  if (!valid_custom_name(name))
    c.add("data.custom", "dataset name '" + name + "': use letters, digits, '_' and '-' only");
  const bool globs = !cd.left.empty() || !cd.right.empty() || !cd.gt.empty() || !cd.mask.empty();
  if (cd.list.empty() && !globs)
    c.add(k + "list", "declares no samples: give a list file (list) or left and right globs");
  if (!cd.list.empty() && globs)
    c.add(k + "list", "give either a list file or globs (left, right, gt, mask), not both");
  if (globs && cd.left.empty()) c.add(k + "left", "the globs need left (and right)");
  if (globs && cd.right.empty()) c.add(k + "right", "the globs need right (and left)");
  if (!cd.mask.empty() && cd.list.empty() && cd.gt.empty())
    c.add(k + "mask", "a mask glob needs a gt glob");
  c.one_of<std::string>(k + "disparity", cd.disparity,
                        {"pfm", "png16", "png8", "npy", "exr", "depth"},
                        "must be one of pfm, png16, png8, npy, exr, depth");
  c.one_of<std::string>(k + "mask_use", cd.mask_use, {"valid", "noc"},
                        "must be valid (mask 0 = no ground truth) or noc (an evaluation region)");
  for (const auto& [key, v] : {std::pair<const char*, double>{"depth_scale", cd.depth_scale},
                               {"fx", cd.fx},
                               {"baseline", cd.baseline},
                               {"bad_threshold", cd.bad_threshold},
                               {"max_disparity", cd.max_disparity}}) {
    if (!std::isfinite(v)) c.add(k + key, "must be a finite number (not nan or inf)");
  }
  if (cd.disparity == "depth") {
    c.positive(k + "depth_scale", cd.depth_scale);
    if (!cd.calib.empty()) {
      if (cd.fx != 0 || cd.baseline != 0)
        c.add(k + "calib", "give either a calibration file or fx and baseline, not both");
    } else {
      if (!(cd.fx > 0))
        c.add(k + "fx",
              "must be > 0 (focal length in pixels) for disparity: depth (or give calib)");
      if (!(cd.baseline > 0)) c.add(k + "baseline", "must be > 0 (metres) for disparity: depth");
    }
  } else if (!cd.calib.empty()) {
    c.add(k + "calib", "is used for disparity: depth only (to turn depth into disparity)");
  }
  if (!(cd.bad_threshold >= 0)) c.add(k + "bad_threshold", "must be >= 0 (0 = the default)");
  for (size_t i = 0; i < cd.bad_thresholds.size(); ++i) {
    const double t = cd.bad_thresholds[i];
    if (!std::isfinite(t) || !(t >= 0)) {
      c.add(k + "bad_thresholds", "must hold finite numbers >= 0 (px)");
      break;
    }
    if (i > 0 && !(t > cd.bad_thresholds[i - 1])) {
      c.add(k + "bad_thresholds", "must be increasing, each threshold once (e.g. [1, 3, 5])");
      break;
    }
  }
  if (cd.bad_thresholds.size() > 8)
    c.add(k + "bad_thresholds", "at most 8 thresholds (a table column each)");
  if (!(cd.max_disparity >= 0)) c.add(k + "max_disparity", "must be >= 0 (0 = the default)");
}

}  // namespace

namespace {

// Non-finite numbers anywhere.
void check_finite(Checker& c, const Config& cfg) {
  for (const Field& f : fields()) {
    std::visit(
        [&](auto get) {
          const auto& v = get(const_cast<Config&>(cfg));
          using T = std::decay_t<decltype(v)>;
          if constexpr (std::is_same_v<T, double>) {
            if (!std::isfinite(v)) c.add(f.key(), "must be a finite number (not nan or inf)");
          } else if constexpr (std::is_same_v<T, std::vector<double>>) {
            for (double x : v)
              if (!std::isfinite(x)) {
                c.add(f.key(), "every value must be a finite number (not nan or inf)");
                break;
              }
          }
        },
        f.get);
  }
}

// The scale iterations of train and eval are checked against model.scale_update here, the one
// place the rule lives: the model and the predictor trust a validated config.
void check_model(Checker& c, const ModelConfig& m, const TrainConfig& t, const EvalConfig& e) {
  c.one_of<std::string>("model.dinov2_encoder", m.dinov2_encoder, {"vits", "vitb", "vitl", "vitg"},
                        "must be one of vits, vitb, vitl, vitg");
  c.one_of<std::string>("model.context_norm", m.context_norm,
                        {"batch", "group", "instance", "none"},
                        "must be one of batch, group, instance, none");
  c.range("model.corr_levels", m.corr_levels, 1, 4);
  c.at_least("model.corr_radius", m.corr_radius, 1);
  c.at_least("model.scale_corr_radius", m.scale_corr_radius, 0);
  if (m.scale_list.empty()) c.add("model.scale_list", "must not be empty");
  for (double s : m.scale_list)
    if (!(s > 0)) {
      c.add("model.scale_list", "every scale must be > 0");
      break;
    }
  c.range("model.n_downsample", m.n_downsample, 2, 3,
          " (the reference supports 2 (1/4 resolution) and 3 (1/8))");
  c.range("model.n_gru_layers", m.n_gru_layers, 1, 3);
  if (m.hidden_dims.size() != 3)
    c.add("model.hidden_dims", "must have exactly 3 values (1/4, 1/8, 1/16 GRU widths), got " +
                                   std::to_string(m.hidden_dims.size()));
  for (int h : m.hidden_dims)
    if (h <= 0) {
      c.add("model.hidden_dims", "every width must be > 0");
      break;
    }
  c.positive("model.idepth_scale", m.idepth_scale);
  if (!(m.drop_path_rate >= 0 && m.drop_path_rate < 1))
    c.add("model.drop_path_rate", "must be in [0, 1)");
  // true insists on Winograd; auto yields where it cannot run (models::winograd_applies).
  if (m.winograd == WinogradMode::on && m.precision != Precision::fp32)
    c.add("model.winograd", "is an fp32 algorithm; with model.precision " + to_string(m.precision) +
                                " set it to auto or false");
  if (m.winograd == WinogradMode::on && t.channels_last == MemoryFormat::channels_last)
    c.add("model.winograd",
          "runs on NCHW tensors; with train.channels_last true set it to auto or false (or "
          "train.channels_last to false or auto)");
  if (!m.scale_update && (t.scale_iters > 0 || e.scale_iters > 0))
    c.add("model.scale_update",
          "is false but train.scale_iters = " + std::to_string(t.scale_iters) +
              " and eval.scale_iters = " + std::to_string(e.scale_iters) +
              ": without the scale update block there are no scale iterations; set "
              "train.scale_iters and eval.scale_iters to 0 (or model.scale_update to true)");
}

void check_train(Checker& c, const TrainConfig& t, const DataConfig& d) {
  if (t.name.empty()) c.add("train.name", "must not be empty (it names the checkpoint files)");
  c.at_least("train.batch_size", t.batch_size, 1);
  c.positive("train.lr", t.lr);
  if (!(t.wdecay >= 0)) c.add("train.wdecay", "must be >= 0");
  c.at_least("train.num_steps", t.num_steps, 1);
  if (t.image_size.size() != 2)
    c.add("train.image_size",
          "must be two values [height, width], got " + std::to_string(t.image_size.size()));
  else if (t.image_size[0] <= 0 || t.image_size[1] <= 0 || t.image_size[0] % 32 != 0 ||
           t.image_size[1] % 32 != 0)
    c.add("train.image_size",
          "both values must be positive multiples of 32 (the coarsest GRU level is 1/16 of the "
          "input at n_downsample 2 and 1/32 at 3; the reference pads to 32 too)");
  c.at_least("train.train_iters", t.train_iters, 1);
  if (t.scale_iters < 0 || t.scale_iters > t.train_iters)
    c.add("train.scale_iters",
          "must be between 0 and train.train_iters (" + std::to_string(t.train_iters) + ")");
  if (t.train_datasets.empty()) c.add("train.train_datasets", "must name at least one dataset");
  for (const std::string& ds : t.train_datasets)
    check_dataset_name(c, "train.train_datasets", ds, known_train_datasets(), d);
  if (t.train_folds.size() != 1 && t.train_folds.size() != t.train_datasets.size())
    c.add("train.train_folds", "must have one entry per dataset in train.train_datasets (" +
                                   std::to_string(t.train_datasets.size()) +
                                   ") or a single entry for all, got " +
                                   std::to_string(t.train_folds.size()));
  for (int f : t.train_folds)
    if (f < 1) {
      c.add("train.train_folds", "every fold (repeat count) must be >= 1");
      break;
    }
  c.two_values("train.spatial_scale", t.spatial_scale, "[min, max] (log2 scale range)");
  c.two_values("train.saturation_range", t.saturation_range, "[min, max]");
  if (t.saturation_range.size() == 2 && t.saturation_range[0] < 0)
    c.add("train.saturation_range", "must not be negative");
  if (!t.img_gamma.empty()) {
    c.two_values("train.img_gamma", t.img_gamma, "[min, max] (or [] for off)");
    for (double g : t.img_gamma)
      if (!(g > 0)) {
        c.add("train.img_gamma", "every gamma must be > 0");
        break;
      }
  }
  c.one_of<std::string>("train.do_flip", t.do_flip, {"", "h", "v"}, "must be \"\" (off), h or v");
  c.positive("train.clip_grad_norm", t.clip_grad_norm);
  c.at_least("train.num_workers", t.num_workers, 0);
  {
    const std::string& dev = t.device;
    bool ok = dev == "cpu" || dev == "cuda";
    if (!ok && dev.rfind("cuda:", 0) == 0 && dev.size() > 5) {
      ok = std::all_of(dev.begin() + 5, dev.end(),
                       [](char ch) { return std::isdigit(static_cast<unsigned char>(ch)); });
    }
    if (!ok) c.add("train.device", "must be cpu, cuda or cuda:<index>");
  }
  if (t.checkpoint_dir.empty()) c.add("train.checkpoint_dir", "must not be empty");
  if (t.log_dir.empty()) c.add("train.log_dir", "must not be empty");
  c.at_least("train.val_freq", t.val_freq, 1);
  c.at_least("train.save_latest_ckpt_freq", t.save_latest_ckpt_freq, 1);
  c.at_least("train.save_ckpt_freq", t.save_ckpt_freq, 1);
  c.at_least("train.log_freq", t.log_freq, 1);
}

void check_eval(Checker& c, const EvalConfig& e, const TrainConfig& t, const DataConfig& d) {
  c.at_least("eval.valid_iters", e.valid_iters, 1);
  if (e.scale_iters < 0 || e.scale_iters > e.valid_iters)
    c.add("eval.scale_iters",
          "must be between 0 and eval.valid_iters (" + std::to_string(e.valid_iters) + ")");
  for (const std::string& ds : e.datasets)
    check_dataset_name(c, "eval.datasets", ds, known_eval_datasets(), d);
  if (!t.val_dataset.empty())
    check_dataset_name(c, "train.val_dataset", t.val_dataset, known_eval_datasets(), d);
}

void check_data(Checker& c, const DataConfig& d) {
  if (d.datasets_root.empty()) c.add("data.datasets_root", "must not be empty");
  for (const auto& kv : d.roots)
    if (kv.first.empty()) c.add("data.roots", "has an entry with an empty dataset name");
  for (const auto& [name, cd] : d.custom) check_custom(c, name, cd);
}

void check_camera(Checker& c, const CameraConfig& cam) {
  if (!(cam.rectify_alpha >= 0 && cam.rectify_alpha <= 1))
    c.add("camera.rectify_alpha", "must be in [0, 1] (0 = only valid pixels, 1 = all kept)");
  if (!(cam.lr_tau >= 0)) c.add("camera.lr_tau", "must be >= 0 (pixels)");
  if (!(cam.min_depth >= 0)) c.add("camera.min_depth", "must be >= 0 (metres; 0 = no bound)");
  if (!(cam.max_depth >= 0)) c.add("camera.max_depth", "must be >= 0 (metres; 0 = no bound)");
  if (cam.max_depth > 0 && cam.max_depth <= cam.min_depth)
    c.add("camera.max_depth", "must be larger than camera.min_depth");
  if (!(cam.min_confidence >= 0 && cam.min_confidence <= 1))
    c.add("camera.min_confidence", "must be in [0, 1]");
  else if (cam.min_confidence > 0 && !cam.confidence)
    c.add("camera.min_confidence", "needs camera.confidence (the left-right check) to be true");
}

// defom_train's distributed run.
void check_dist(Checker& c, const DistConfig& ds) {
  c.at_least("dist.world_size", ds.world_size, 1);
  c.range("dist.rank", ds.rank, 0, std::max(0, ds.world_size - 1), " (0 to dist.world_size - 1)");
  const int local_world = ds.resolved_local_world_size();
  if (ds.local_world_size == 0 || ds.local_world_size < -1)
    c.add("dist.local_world_size", "must be >= 1, or -1 (= dist.world_size)");
  else if (ds.local_world_size > ds.world_size)
    c.add("dist.local_world_size", "must not exceed dist.world_size");
  if (ds.local_rank < -1)
    c.add("dist.local_rank", "must be >= 0, or -1 (= dist.rank)");
  else if (ds.resolved_local_rank() >= local_world)
    c.add("dist.local_rank",
          "must be below the processes on this machine (dist.local_world_size "
          "= " +
              std::to_string(local_world) + ")");
  if (ds.master_addr.empty()) c.add("dist.master_addr", "must not be empty");
  c.range("dist.master_port", ds.master_port, 1, 65535);
  c.at_least("dist.timeout_s", ds.timeout_s, 1);
}

}  // namespace

std::vector<Problem> check(const Config& cfg) {
  Checker c;
  check_finite(c, cfg);
  check_model(c, cfg.model, cfg.train, cfg.eval);
  check_train(c, cfg.train, cfg.data);
  check_eval(c, cfg.eval, cfg.train, cfg.data);
  check_data(c, cfg.data);
  check_camera(c, cfg.camera);
  check_dist(c, cfg.dist);
  return c.problems();
}

namespace {

std::string value_of_key(const Config& cfg, const std::string& key) {
  for (const Field& f : fields())
    if (f.key() == key) return format_value(cfg, f);
  const std::string prefix = "data.custom.";
  if (key.rfind(prefix, 0) == 0) {  // data.custom.<name>.<key>
    const std::string rest = key.substr(prefix.size());
    const size_t dot = rest.find('.');
    const auto it = cfg.data.custom.find(rest.substr(0, dot));
    if (it != cfg.data.custom.end() && dot != std::string::npos) {
      if (const CustomField* f = find_custom_field(rest.substr(dot + 1)))
        return format_custom_value(it->second, *f);
    }
  }
  return "";
}

}  // namespace

[[noreturn]] void throw_problems(const Config& cfg, const std::vector<Problem>& problems,
                                 const std::map<std::string, std::string>* provenance) {
  std::vector<std::string> lines;
  for (const Problem& p : problems) {
    std::string line = p.key + " = " + value_of_key(cfg, p.key);
    if (provenance) {
      auto it = provenance->find(p.key);
      if (it != provenance->end()) line += " (set at " + it->second + ")";
    }
    lines.push_back(line + ": " + p.message);
  }
  if (lines.size() == 1) fail("invalid configuration: " + lines[0]);
  fail("invalid configuration (" + std::to_string(lines.size()) + " problems):\n  " +
       join(lines, "\n  "));
}

}  // namespace config_detail

using namespace config_detail;

namespace {

// The registry's names of the rows that have `role` (trains, evaluates), in its order.
std::vector<std::string> registry_names(bool DatasetInfo::*role) {
  std::vector<std::string> names;
  for (const DatasetInfo& d : dataset_registry())
    if (d.*role) names.push_back(d.name);
  return names;
}

}  // namespace

const std::vector<std::string>& known_train_datasets() {
  static const std::vector<std::string> names = registry_names(&DatasetInfo::trains);
  return names;
}

const std::vector<std::string>& known_eval_datasets() {
  static const std::vector<std::string> names = registry_names(&DatasetInfo::evaluates);
  return names;
}

std::string eval_dataset_name(const std::string& name, MiddleburyRes res) {
  return name == "middlebury" ? "middlebury_" + to_string(res) : name;
}

void validate(const Config& cfg) {
  const std::vector<Problem> problems = check(cfg);
  if (!problems.empty()) throw_problems(cfg, problems, nullptr);
}

}  // namespace defom
