// The reference's evaluation protocols as data, and the protocol of any dataset name.
#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "eval/metrics.h"
#include "eval/metrics_internal.h"
#include "io/formats.h"

namespace defom::eval {

using detail::printf_string;

namespace {

// Python's "{}".format(t) of a float threshold: 1.0 -> "1.0".
std::string python_threshold(double t) { return format_python_float(t); }

}  // namespace

// ---- protocols ---------------------------------------------------------------------------

const char* averaging_name(Averaging a) {
  return a == Averaging::kPooled ? "pooled" : "per_image_mean";
}

const char* status_name(RegionStatus s) {
  switch (s) {
    case RegionStatus::kOk:
      return "ok";
    case RegionStatus::kNoValidPixels:
      return "no_valid_pixels";
    case RegionStatus::kNonFinitePrediction:
      return "non_finite_prediction";
  }
  return "?";
}

bool Protocol::is_valid(float gt, bool mask_set) const {
  if (!mask_set || !std::isfinite(gt)) return false;
  const double g = abs_gt ? std::fabs(static_cast<double>(gt)) : static_cast<double>(gt);
  if (gt_greater_than && !(g > *gt_greater_than)) return false;
  if (gt_less_than && !(g < *gt_less_than)) return false;
  return true;
}

std::string Protocol::valid_rule() const {
  std::string r = "valid >= 0.5";
  const std::string g = abs_gt ? "|gt|" : "gt";
  if (gt_greater_than) r += " && " + g + " > " + printf_string("%g", *gt_greater_than);
  if (gt_less_than) r += " && " + g + " < " + printf_string("%g", *gt_less_than);
  return r + " && isfinite(gt)";
}

nlohmann::json Protocol::to_json() const {
  nlohmann::json j;
  j["name"] = name;
  j["display_name"] = display_name;
  j["valid_rule"] = valid_rule();
  j["bad_threshold"] = bad_threshold;
  j["bad_thresholds"] = bad_thresholds;
  j["bad_label"] = bad_label;
  j["bad_averaging"] = averaging_name(bad_averaging);
  j["epe_averaging"] = averaging_name(epe_averaging);
  return j;
}

Protocol things_protocol() {
  Protocol p;
  p.name = "things";
  p.display_name = "FlyingThings";
  p.abs_gt = true;
  p.gt_less_than = 192.0;
  p.bad_threshold = 1.0;
  p.bad_averaging = Averaging::kPooled;
  p.bad_label = "Out" + python_threshold(p.bad_threshold);  // f"Out{bad_threshold}" = "Out1.0"
  p.print_fps = true;
  return p;
}

Protocol kitti_protocol(const std::string& split) {
  if (split != "2012" && split != "2015") {
    throw std::invalid_argument("kitti_protocol: split must be \"2012\" or \"2015\", got \"" +
                                split + "\"");
  }
  Protocol p;
  p.name = "kitti";
  p.display_name = "KITTI" + split;
  p.gt_greater_than = 0.0;
  p.bad_threshold = 3.0;
  p.bad_averaging = Averaging::kPooled;
  p.bad_label = "Out3";
  p.print_fps = true;
  return p;
}

Protocol middlebury_protocol(char res) {
  if (res != 'F' && res != 'H' && res != 'Q') {
    throw std::invalid_argument(std::string("middlebury_protocol: resolution must be F, H or Q, "
                                            "got '") +
                                res + "'");
  }
  Protocol p;
  p.name = "middlebury";
  p.display_name = std::string("Middlebury") + res;
  p.gt_less_than = 1000.0;
  p.bad_threshold = 2.0;
  p.bad_averaging = Averaging::kPerImageMean;
  p.bad_label = "Out2";
  return p;
}

Protocol eth3d_protocol() {
  Protocol p;
  p.name = "eth3d";
  p.display_name = "ETH3D";
  p.gt_less_than = 1024.0;
  p.bad_threshold = 1.0;
  p.bad_averaging = Averaging::kPerImageMean;
  p.bad_label = "Out1";
  p.line_style = LineStyle::kPrintfF;
  return p;
}

Protocol protocol_by_name(const std::string& name) {
  if (name == "things") return things_protocol();
  if (name == "kitti12" || name == "kitti2012") return kitti_protocol("2012");
  if (name == "kitti15" || name == "kitti2015" || name == "kitti") return kitti_protocol("2015");
  if (name == "eth3d") return eth3d_protocol();
  for (const char* prefix : {"middlebury_", "middlebury"}) {
    const std::string pre = prefix;
    if (name.size() == pre.size() + 1 && name.compare(0, pre.size(), pre) == 0) {
      const char r = name.back();
      if (r == 'F' || r == 'H' || r == 'Q') return middlebury_protocol(r);
    }
  }
  throw std::invalid_argument("unknown evaluation dataset \"" + name +
                              "\" (expected things, kitti12, kitti15, middlebury_F, "
                              "middlebury_H, middlebury_Q or eth3d)");
}

Protocol custom_protocol(const std::string& name, const CustomDatasetConfig& cfg) {
  Protocol p;
  p.name = "custom";
  p.display_name = name;
  if (cfg.sparse) {
    p.gt_greater_than = 0.0;  // KITTI: gt > 0
    p.bad_threshold = 3.0;
    if (cfg.max_disparity > 0) p.gt_less_than = cfg.max_disparity;
  } else {
    p.abs_gt = true;  // FlyingThings3D: |gt| < 192
    p.gt_less_than = cfg.max_disparity > 0 ? cfg.max_disparity : 192.0;
    p.bad_threshold = 1.0;
  }
  if (cfg.bad_threshold > 0) p.bad_threshold = cfg.bad_threshold;
  if (!cfg.bad_thresholds.empty()) p.bad_thresholds = cfg.bad_thresholds;
  p.bad_averaging = Averaging::kPooled;
  char label[32];
  std::snprintf(label, sizeof label, "Out%g", p.bad_threshold);
  p.bad_label = label;
  p.print_fps = true;
  return p;
}

Protocol protocol_for_dataset(const std::string& name, const DataConfig& data,
                              MiddleburyRes middlebury_res) {
  if (is_custom_dataset(name)) {
    const auto it = data.custom.find(custom_dataset_key(name));
    if (it == data.custom.end())
      throw std::invalid_argument("unknown dataset '" + name + "': declare it as data.custom." +
                                  custom_dataset_key(name));
    return custom_protocol(name, it->second);
  }
  return protocol_by_name(eval_dataset_name(name, middlebury_res));
}

}  // namespace defom::eval
