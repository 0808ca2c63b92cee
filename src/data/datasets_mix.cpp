// Datasets by configuration name, and the repeated training mix (datasets.h).
#include <algorithm>
#include <map>
#include <mutex>
#include <utility>

#include "data/datasets.h"
#include "data/datasets_util.h"
#include "io/dataset_registry.h"

namespace defom::data {

namespace {

// The registry's row of a dataset name (io/dataset_registry.h); DatasetError listing the known
// names otherwise.
const DatasetInfo& registry_row(const std::string& name) {
  if (const DatasetInfo* d = find_dataset(name)) return *d;
  std::string known;
  for (const DatasetInfo& d : dataset_registry())
    known += (known.empty() ? "" : ", ") + std::string(d.name);
  throw DatasetError("unknown dataset '" + name + "'; known: " + known);
}

// The concatenation of parts, each repeated `fold` times, without copying samples.
class MixDataset : public StereoDataset {
 public:
  struct Part {
    std::shared_ptr<const StereoDataset> dataset;
    std::size_t fold;
  };

  explicit MixDataset(std::vector<Part> parts) : parts_(std::move(parts)) {
    std::size_t total = 0;
    std::string last;
    for (const Part& p : parts_) {
      starts_.push_back(total);
      total += p.dataset->size() * p.fold;
      // Consecutive parts of one dataset (Scene Flow clean + final) are named once.
      if (p.dataset->name() != last) name_ += (name_.empty() ? "" : "+") + p.dataset->name();
      last = p.dataset->name();
      all_sparse_ = all_sparse_ && p.dataset->sparse();
    }
    size_ = total;
  }

  std::string name() const override { return name_; }
  bool sparse() const override { return all_sparse_; }
  std::size_t size() const override { return size_; }

  const SampleFiles& sample(std::size_t i) const override {
    const auto [part, local] = locate(i);
    return parts_[part].dataset->sample(local);
  }

  StereoSample load(std::size_t i) const override {
    const auto [part, local] = locate(i);
    return parts_[part].dataset->load(local);
  }

  const std::vector<SampleFiles>& samples() const override {
    std::call_once(materialised_, [this] {
      all_.reserve(size_);
      for (const Part& p : parts_) {
        for (std::size_t f = 0; f < p.fold; ++f) {
          for (std::size_t k = 0; k < p.dataset->size(); ++k) all_.push_back(p.dataset->sample(k));
        }
      }
    });
    return all_;
  }

 private:
  std::pair<std::size_t, std::size_t> locate(std::size_t i) const {
    if (i >= size_) {
      throw DatasetError(name_ + ": sample index " + std::to_string(i) + " out of range (size " +
                         std::to_string(size_) + ")");
    }
    const auto it = std::upper_bound(starts_.begin(), starts_.end(), i);
    const std::size_t part = static_cast<std::size_t>(it - starts_.begin()) - 1;
    return {part, (i - starts_[part]) % parts_[part].dataset->size()};
  }

  std::vector<Part> parts_;
  std::vector<std::size_t> starts_;
  std::size_t size_ = 0;
  std::string name_;
  bool all_sparse_ = true;
  mutable std::once_flag materialised_;
  mutable std::vector<SampleFiles> all_;
};

}  // namespace

std::string dataset_root_key(const std::string& name) { return registry_row(name).root_key; }

std::string default_dataset_folder(const std::string& name) { return registry_row(name).folder; }

std::string resolve_dataset_root(const std::string& name, const DataConfig& data) {
  const DatasetInfo& r = registry_row(name);
  return dataset_root(data, r.root_key, r.folder);
}

std::unique_ptr<StereoDataset> make_dataset(const std::string& name, const DataConfig& data,
                                            const DatasetOptions& opts) {
  if (name == "middlebury")
    return make_dataset(eval_dataset_name(name, opts.middlebury_res), data, opts);
  if (is_custom_dataset(name)) {
    const auto it = data.custom.find(custom_dataset_key(name));
    if (it == data.custom.end()) {
      std::string declared;
      for (const auto& kv : data.custom) declared += (declared.empty() ? "" : ", ") + kv.first;
      throw DatasetError("unknown dataset '" + name + "': declare it as data.custom." +
                         custom_dataset_key(name) +
                         " (declared: " + (declared.empty() ? "none" : declared) + ")");
    }
    return make_custom_dataset(name, it->second);
  }
  const std::string root = resolve_dataset_root(name, data);  // throws for unknown names
  if (name == "sceneflow") return make_sceneflow(root, opts.pass, opts.split);
  if (name == "things") {
    return make_things_test(root, opts.pass.empty() ? "final" : opts.pass, opts.things_subset);
  }
  if (name == "kitti12") return make_kitti(root, 2012, opts.split);
  if (name == "kitti15") return make_kitti(root, 2015, opts.split);
  if (name == "middlebury_F" || name == "middlebury_H" || name == "middlebury_Q") {
    return make_middlebury_eval3(root, name.substr(11), opts.split, opts.evaluation,
                                 opts.evaluation, opts.warn);
  }
  if (name == "middlebury_2005") return make_middlebury_collection(root, 2005);
  if (name == "middlebury_2006") return make_middlebury_collection(root, 2006);
  if (name == "middlebury_2014") return make_middlebury_collection(root, 2014);
  if (name == "middlebury_2021") return make_middlebury_collection(root, 2021);
  if (name == "eth3d") return make_eth3d(root, opts.split);
  if (name == "sintel_stereo") return make_sintel_stereo(root, opts.pass);
  if (name == "falling_things") return make_falling_things(root);
  if (name == "tartan_air") return make_tartan_air(root);
  if (name == "carla_highres") return make_carla_highres(root);
  if (name == "irs") return make_irs(root);
  if (name == "crestereo") return make_crestereo(root);
  if (name == "instereo2k") return make_instereo2k(root, opts.split);
  if (name == "booster") return make_booster(root, opts.split);
  if (name == "3dkenburns") return make_3dkenburns(root);
  if (name == "vkitti2") return make_vkitti2(root);
  throw DatasetError("unknown dataset '" + name + "'");
}

std::unique_ptr<StereoDataset> make_eval_dataset(const std::string& name, const DataConfig& data,
                                                 MiddleburyRes middlebury_res) {
  DatasetOptions opts;
  opts.evaluation = true;
  opts.middlebury_res = middlebury_res;
  return make_dataset(name, data, opts);
}

std::unique_ptr<StereoDataset> make_training_mix(const std::vector<std::string>& names,
                                                 const std::vector<int>& folds,
                                                 const DataConfig& data) {
  if (names.empty()) throw DatasetError("training mix: no datasets given");
  if (folds.size() != 1 && folds.size() != names.size()) {
    throw DatasetError("training mix: " + std::to_string(folds.size()) + " folds for " +
                       std::to_string(names.size()) +
                       " datasets (give one fold per dataset or a single fold for all)");
  }
  std::vector<MixDataset::Part> parts;
  for (std::size_t k = 0; k < names.size(); ++k) {
    const int fold = folds.size() == 1 ? folds[0] : folds[k];
    if (fold < 1) {
      throw DatasetError("training mix: fold " + std::to_string(fold) + " for '" + names[k] +
                         "' (must be >= 1)");
    }
    DatasetOptions opts;
    if (names[k] == "sceneflow") {
      // The reference: clean_dataset * fold + final_dataset * fold.
      for (const char* pass : {"clean", "final"}) {
        opts.pass = pass;
        parts.push_back({std::shared_ptr<const StereoDataset>(make_dataset(names[k], data, opts)),
                         static_cast<std::size_t>(fold)});
      }
      continue;
    }
    parts.push_back({std::shared_ptr<const StereoDataset>(make_dataset(names[k], data, opts)),
                     static_cast<std::size_t>(fold)});
  }
  return std::make_unique<MixDataset>(std::move(parts));
}

}  // namespace defom::data
