// The user's own datasets (data.custom.<name>, named custom:<name>): a list file or globs.
#include <algorithm>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "data/datasets.h"
#include "data/datasets_util.h"
#include "geometry/calib.h"

namespace defom::data {

namespace {

using detail::fail;

DispEncoding encoding_of(const std::string& name, const std::string& format) {
  if (format == "pfm") return DispEncoding::Pfm;
  if (format == "png16") return DispEncoding::Png16Kitti;  // value / 256, 0 = invalid
  if (format == "png8") return DispEncoding::Png8;
  if (format == "npy") return DispEncoding::BoosterNpy;  // a disparity .npy
  if (format == "exr") return DispEncoding::Exr;
  if (format == "depth") return DispEncoding::Depth;
  fail(name,
       "unknown disparity format '" + format + "' (expected pfm, png16, png8, npy, exr or depth)");
}

// `path` as given when absolute, else relative to the folder `base` ("" = working directory).
std::string resolve(const std::string& base, const std::string& path) {
  if (path.empty() || path[0] == '/' || base.empty()) return path;
  return detail::join_path(base, path);
}

// Python-glob of a pattern relative to the working directory, or absolute.
std::vector<std::string> glob_pattern(const std::string& pattern) {
  const bool absolute = !pattern.empty() && pattern[0] == '/';
  return detail::glob(absolute ? "/" : "", pattern);
}

std::vector<SampleFiles> list_file_samples(const std::string& name, const CustomDatasetConfig& cfg,
                                           DispEncoding enc) {
  if (!io::file_exists(cfg.list)) fail(name, "list file not found: " + cfg.list);
  std::ifstream in(cfg.list);
  if (!in) fail(name, "cannot open list file " + cfg.list);
  const std::string base = detail::parent_of(cfg.list);
  std::vector<SampleFiles> out;
  std::string line;
  size_t columns = 0, first_line = 0;
  for (size_t lineno = 1; std::getline(in, line); ++lineno) {
    const auto hash = line.find('#');
    if (hash != std::string::npos) line.erase(hash);
    std::istringstream words(line);
    std::vector<std::string> f;
    for (std::string w; words >> w;) f.push_back(w);
    if (f.empty()) continue;
    const std::string at = cfg.list + ":" + std::to_string(lineno) + ": ";
    if (f.size() < 2 || f.size() > 4)
      fail(name, at + "expected 'left right [disparity] [mask]', got " + std::to_string(f.size()) +
                     " field(s)");
    if (columns == 0) {
      columns = f.size();
      first_line = lineno;
    } else if (f.size() != columns) {
      fail(name, at + std::to_string(f.size()) + " fields, but line " + std::to_string(first_line) +
                     " has " + std::to_string(columns) + " (every line needs the same columns)");
    }
    static const char* what[] = {"left image", "right image", "disparity", "mask"};
    for (size_t k = 0; k < f.size(); ++k) {
      f[k] = resolve(base, f[k]);
      if (!io::file_exists(f[k]))
        fail(name, at + "no such file: " + f[k] + " (the " + what[k] + ")");
    }
    SampleFiles s;
    s.left = f[0];
    s.right = f[1];
    if (f.size() > 2) {
      s.disp = f[2];
      s.encoding = enc;
    }
    if (f.size() > 3) s.mask = f[3];
    out.push_back(std::move(s));
  }
  if (!in.eof()) fail(name, "error reading list file " + cfg.list);
  if (out.empty()) fail(name, "list file " + cfg.list + " lists no samples");
  return out;
}

std::vector<SampleFiles> glob_samples(const std::string& name, const CustomDatasetConfig& cfg,
                                      DispEncoding enc) {
  const auto left = glob_pattern(cfg.left);
  if (left.empty()) fail(name, "left glob '" + cfg.left + "' matches no files");
  // Another glob's files pair with the left images by sorted order; the counts must agree.
  auto paired = [&](const std::string& key, const std::string& pattern) {
    auto files = glob_pattern(pattern);
    if (files.size() != left.size()) {
      const size_t k = std::min(files.size(), left.size());
      const std::string unmatched = files.size() > left.size()
                                        ? key + " file " + files[k] + " has no left image"
                                        : "left image " + left[k] + " has no " + key + " file";
      fail(name, "left glob '" + cfg.left + "' matches " + std::to_string(left.size()) +
                     " files but " + key + " glob '" + pattern + "' matches " +
                     std::to_string(files.size()) + " (paired in sorted order: " + unmatched + ")");
    }
    return files;
  };
  const auto right = paired("right", cfg.right);
  const auto gt = cfg.gt.empty() ? std::vector<std::string>() : paired("gt", cfg.gt);
  const auto mask = cfg.mask.empty() ? std::vector<std::string>() : paired("mask", cfg.mask);
  std::vector<SampleFiles> out(left.size());
  for (size_t i = 0; i < left.size(); ++i) {
    out[i].left = left[i];
    out[i].right = right[i];
    if (!gt.empty()) {
      out[i].disp = gt[i];
      out[i].encoding = enc;
    }
    if (!mask.empty()) out[i].mask = mask[i];
  }
  return out;
}

}  // namespace

std::unique_ptr<StereoDataset> make_custom_dataset(const std::string& name,
                                                   const CustomDatasetConfig& cfg) {
  const DispEncoding enc = encoding_of(name, cfg.disparity);
  if (cfg.list.empty() && (cfg.left.empty() || cfg.right.empty()))
    fail(name, "declares no samples: give data.custom.<name>.list or the left and right globs");
  std::vector<SampleFiles> samples =
      cfg.list.empty() ? glob_samples(name, cfg, enc) : list_file_samples(name, cfg, enc);
  // Depth to disparity: fx and baseline as given, or the rectified rig of a calibration file
  // read by the camera's parser (geometry/calib.h), whose doffs = cx1 - cx0 is subtracted.
  double fx = cfg.fx, baseline = cfg.baseline, doffs = 0.0;
  if (enc == DispEncoding::Depth && !cfg.calib.empty()) {
    const geom::RectifiedIntrinsics r = detail::load_rectified_rig(name, cfg.calib, "calib");
    fx = r.fx, baseline = r.baseline_m, doffs = r.doffs();
  }
  for (SampleFiles& s : samples) {
    if (enc == DispEncoding::Depth) {
      s.depth_to_disp = fx * baseline * cfg.depth_scale;
      s.depth_doffs = doffs;
      s.calib = cfg.calib;  // the sample's rig too (metric depth of predictions)
    }
    s.valid_mask_nonzero = !s.mask.empty() && cfg.mask_use == "valid";
  }
  // The list's own order (globs: sorted), not re-sorted: the user chose it.
  return std::make_unique<ListDataset>(name, cfg.sparse, std::move(samples));
}

}  // namespace defom::data
