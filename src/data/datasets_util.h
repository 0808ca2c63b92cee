// Internal helpers of the dataset readers (datasets_*.cpp): glob and listing checks.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "data/dataset.h"
#include "io/formats.h"
#include "util/strings.h"

namespace defom::data::detail {

[[noreturn]] void fail(const std::string& dataset, const std::string& what);

// The rectified rig of calibration file `path` (geometry/calib.h), for a dataset's rectified
// images: a DatasetError naming `dataset`, `key` (the config key, or "") and the file when it
// cannot be read or describes no rectified pair.
geom::RectifiedIntrinsics load_rectified_rig(const std::string& dataset, const std::string& path,
                                             const std::string& key = "");

// A ListDataset of the samples, in the order given.
std::unique_ptr<StereoDataset> make_list(const std::string& name, bool sparse,
                                         std::vector<SampleFiles> samples);

// "<root>/<rel>" -> "<rel>".
inline std::string relative_to(const std::string& root, const std::string& path) {
  return path.substr(root.size() + 1);
}

// root without trailing slashes ("/" stays "/").
std::string clean_root(const std::string& root);
using util::join_path;
// Directory part and last component of a '/'-separated path.
std::string parent_of(const std::string& path);
std::string file_name_of(const std::string& path);

bool is_dir(const std::string& path);

enum class Want { Files, Dirs };

// Python's glob.glob(root + "/" + pattern), sorted: `pattern` is '/'-separated, each component
// may use * and ? (fnmatch, never matching a leading '.'); symlinks are followed. The last
// component keeps only regular files (Want::Files) or directories (Want::Dirs).
std::vector<std::string> glob(const std::string& root, const std::string& pattern,
                              Want want = Want::Files);

// `name` with the suffix `from` replaced by `to`; the caller guarantees the suffix.
std::string replace_suffix(const std::string& name, const std::string& from, const std::string& to);

// Collects one dataset's samples with the listing checks.
class Lister {
 public:
  Lister(std::string dataset, const std::string& root);
  const std::string& root() const { return root_; }
  const std::string& dataset() const { return dataset_; }
  // Throws "<dataset>: dataset root not found: <root>" unless root is a directory.
  void require_root() const;
  // Throws "<dataset>: no <what> for <left> (expected <expected>)" unless `expected` is a file.
  void require(const std::string& what, const std::string& left, const std::string& expected) const;
  void add(SampleFiles s) { samples_.push_back(std::move(s)); }
  std::vector<SampleFiles>& samples() { return samples_; }
  // Sorts by (left, right); throws "<dataset>: no samples found under <root> (expected <layout>)"
  // when empty.
  std::vector<SampleFiles> finish(const std::string& layout);

 private:
  std::string dataset_;
  std::string root_;
  std::vector<SampleFiles> samples_;
};

}  // namespace defom::data::detail
