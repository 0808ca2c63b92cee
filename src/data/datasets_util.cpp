#include "data/datasets_util.h"

#include <fnmatch.h>

#include <algorithm>
#include <filesystem>
#include <system_error>
#include <utility>

#include "data/datasets.h"

namespace defom::data::detail {

namespace fs = std::filesystem;

void fail(const std::string& dataset, const std::string& what) {
  throw DatasetError(dataset + ": " + what);
}

geom::RectifiedIntrinsics load_rectified_rig(const std::string& dataset, const std::string& path,
                                             const std::string& key) {
  const std::string prefix = key.empty() ? "" : key + ": ";
  geom::StereoCalibration c;
  try {
    c = geom::load_calibration(path);
  } catch (const geom::CalibError& e) {
    fail(dataset, prefix + e.what());  // names the file and the key
  } catch (const cv::Exception& e) {
    fail(dataset, prefix + path + ": " + e.what());
  }
  if (!(c.rectified.fx > 0) || !(c.rectified.baseline_m > 0))
    fail(dataset, prefix + path +
                      " has no rectified rig (a dataset's images are rectified: give P1/P2, a "
                      "KITTI or a Middlebury calibration)");
  return c.rectified;
}

std::unique_ptr<StereoDataset> make_list(const std::string& name, bool sparse,
                                         std::vector<SampleFiles> samples) {
  return std::make_unique<ListDataset>(name, sparse, std::move(samples));
}

std::string clean_root(const std::string& root) {
  std::string r = root;
  while (r.size() > 1 && r.back() == '/') r.pop_back();
  return r;
}

std::string parent_of(const std::string& path) {
  const auto p = path.rfind('/');
  if (p == std::string::npos) return "";
  if (p == 0) return "/";
  return path.substr(0, p);
}

std::string file_name_of(const std::string& path) {
  const auto p = path.rfind('/');
  return p == std::string::npos ? path : path.substr(p + 1);
}

bool is_dir(const std::string& path) {
  std::error_code ec;
  return fs::is_directory(fs::status(path, ec));
}

namespace {

std::vector<std::string> split_pattern(const std::string& pattern) {
  std::vector<std::string> parts;
  std::string cur;
  for (char c : pattern) {
    if (c == '/') {
      if (!cur.empty()) parts.push_back(cur);
      cur.clear();
    } else {
      cur += c;
    }
  }
  if (!cur.empty()) parts.push_back(cur);
  return parts;
}

bool has_wildcard(const std::string& s) { return s.find_first_of("*?[") != std::string::npos; }

}  // namespace

std::vector<std::string> glob(const std::string& root, const std::string& pattern, Want want) {
  const std::vector<std::string> parts = split_pattern(pattern);
  std::vector<std::string> current = {clean_root(root)};
  for (std::size_t k = 0; k < parts.size(); ++k) {
    const bool last = k + 1 == parts.size();
    std::vector<std::string> next;
    for (const std::string& dir : current) {
      if (!has_wildcard(parts[k])) {
        const std::string p = join_path(dir, parts[k]);
        if (last ? (want == Want::Files ? io::file_exists(p) : is_dir(p)) : is_dir(p))
          next.push_back(p);
        continue;
      }
      std::error_code ec;
      fs::directory_iterator it(dir, ec);
      if (ec) continue;
      for (; it != fs::directory_iterator(); it.increment(ec)) {
        if (ec) break;
        const std::string name = it->path().filename().string();
        if (fnmatch(parts[k].c_str(), name.c_str(), FNM_PERIOD) != 0) continue;
        // directory_entry caches the type (readdir's d_type); symlinks are followed.
        std::error_code tec;
        const bool ok =
            last && want == Want::Files ? it->is_regular_file(tec) : it->is_directory(tec);
        if (ok && !tec) next.push_back(join_path(dir, name));
      }
    }
    current = std::move(next);
    if (current.empty()) break;
  }
  std::sort(current.begin(), current.end());
  return current;
}

std::string replace_suffix(const std::string& name, const std::string& from,
                           const std::string& to) {
  return name.substr(0, name.size() - from.size()) + to;
}

Lister::Lister(std::string dataset, const std::string& root)
    : dataset_(std::move(dataset)), root_(clean_root(root)) {}

void Lister::require_root() const {
  if (root_.empty()) fail(dataset_, "empty dataset root");
  if (!is_dir(root_)) {
    fail(dataset_,
         "dataset root not found: " + root_ + " (set data.datasets_root or data.roots.<dataset>)");
  }
}

void Lister::require(const std::string& what, const std::string& left,
                     const std::string& expected) const {
  if (!io::file_exists(expected))
    fail(dataset_, "no " + what + " for " + left + " (expected " + expected + ")");
}

std::vector<SampleFiles> Lister::finish(const std::string& layout) {
  if (samples_.empty()) {
    fail(dataset_, "no samples found under " + root_ + " (expected " + layout + ")");
  }
  std::stable_sort(samples_.begin(), samples_.end(),
                   [](const SampleFiles& a, const SampleFiles& b) {
                     if (a.left != b.left) return a.left < b.left;
                     return a.right < b.right;
                   });
  for (SampleFiles& s : samples_) s.dataset = dataset_;
  return std::move(samples_);
}

}  // namespace defom::data::detail
