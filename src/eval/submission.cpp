#include "eval/submission.h"

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <limits>
#include <stdexcept>

#include "eval/metrics.h"
#include "io/formats.h"
#include "util/atomic_file.h"
#include "util/strings.h"

namespace defom::eval {

namespace fs = std::filesystem;
using util::join_path;

namespace {

void check_name(const std::string& what, const std::string& name) {
  if (name.empty() || name == "." || name == ".." || name.find('/') != std::string::npos ||
      name.find('\\') != std::string::npos || name.find('\0') != std::string::npos) {
    throw std::invalid_argument(what + " \"" + name +
                                "\" is not a plain file name (empty, '.', '..' or contains a "
                                "path separator)");
  }
}

void check_method(const std::string& method) {
  check_name("Middlebury method name", method);
  for (char c : method) {
    const bool ok = (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') ||
                    c == '_' || c == '-';
    if (!ok) {
      throw std::invalid_argument("Middlebury method name \"" + method +
                                  "\" must consist of letters, digits, '_' and '-'");
    }
  }
}

void check_runtime(double runtime_s) {
  if (!std::isfinite(runtime_s) || runtime_s < 0.0) {
    throw std::invalid_argument(
        "submission runtime must be a finite, non-negative number of "
        "seconds");
  }
}

cv::Mat single_channel_float(const cv::Mat& disp, const std::string& what) {
  if (disp.empty() || disp.dims != 2 || disp.channels() != 1 ||
      (disp.depth() != CV_32F && disp.depth() != CV_64F)) {
    throw std::invalid_argument(what +
                                ": expected a non-empty single-channel CV_32F or CV_64F "
                                "disparity map");
  }
  cv::Mat f;
  disp.convertTo(f, CV_32F);
  return f;
}

// NaN -> inf ("unknown" in the Middlebury/ETH3D formats).
cv::Mat nan_to_inf(cv::Mat f) {
  for (int y = 0; y < f.rows; ++y) {
    float* p = f.ptr<float>(y);
    for (int x = 0; x < f.cols; ++x) {
      if (std::isnan(p[x])) p[x] = std::numeric_limits<float>::infinity();
    }
  }
  return f;
}

double parse_seconds(const std::string& text, const std::string& path) {
  const char* begin = text.c_str();
  char* end = nullptr;
  const double v = std::strtod(begin, &end);
  if (end == begin) throw io::FormatError(path + ": no runtime number in \"" + text + "\"");
  for (const char* p = end; *p; ++p) {
    if (*p != ' ' && *p != '\n' && *p != '\r' && *p != '\t') {
      throw io::FormatError(path + ": trailing characters after the runtime in \"" + text + "\"");
    }
  }
  return v;
}

void check_split_res(const std::string& split, char res) {
  if (split != "training" && split != "test") {
    throw std::invalid_argument("Middlebury split must be \"training\" or \"test\", got \"" +
                                split + "\"");
  }
  if (res != 'F' && res != 'H' && res != 'Q') {
    throw std::invalid_argument(std::string("Middlebury resolution must be F, H or Q, got '") +
                                res + "'");
  }
}

}  // namespace

// ---- KITTI -------------------------------------------------------------------------------

std::string kitti_submission_path(const std::string& out_dir, const std::string& name) {
  check_name("KITTI image name", name);
  return join_path(join_path(out_dir, "disp_0"), name + ".png");
}

void write_kitti_submission(const std::string& out_dir, const std::string& name,
                            const cv::Mat& disp) {
  const std::string path = kitti_submission_path(out_dir, name);
  io::write_disparity_png16(path, single_channel_float(disp, path), 256.0);
}

cv::Mat read_kitti_submission(const std::string& out_dir, const std::string& name) {
  return io::read_disparity_png16(kitti_submission_path(out_dir, name), 256.0);
}

// ---- Middlebury --------------------------------------------------------------------------

SubmissionPaths middlebury_submission_paths(const std::string& out_dir, const std::string& split,
                                            char res, const std::string& scene,
                                            const std::string& method) {
  check_split_res(split, res);
  check_name("Middlebury scene", scene);
  check_method(method);
  const std::string dir = join_path(join_path(out_dir, split + res), scene);
  return {join_path(dir, "disp0" + method + ".pfm"), join_path(dir, "time" + method + ".txt")};
}

void write_middlebury_submission(const std::string& out_dir, const std::string& split, char res,
                                 const std::string& scene, const std::string& method,
                                 const cv::Mat& disp, double runtime_s) {
  const SubmissionPaths p = middlebury_submission_paths(out_dir, split, res, scene, method);
  check_runtime(runtime_s);
  const cv::Mat f = nan_to_inf(single_channel_float(disp, p.disparity));
  io::write_pfm(p.disparity, f);
  util::write_file_atomic(p.time, format_python_float(runtime_s));
}

SubmissionEntry read_middlebury_submission(const std::string& out_dir, const std::string& split,
                                           char res, const std::string& scene,
                                           const std::string& method) {
  const SubmissionPaths p = middlebury_submission_paths(out_dir, split, res, scene, method);
  SubmissionEntry e;
  e.disparity = io::read_pfm(p.disparity);
  e.runtime_s = parse_seconds(io::read_file_bytes(p.time, 4096), p.time);
  return e;
}

// ---- ETH3D -------------------------------------------------------------------------------

SubmissionPaths eth3d_submission_paths(const std::string& out_dir, const std::string& scene) {
  check_name("ETH3D scene", scene);
  const std::string dir = join_path(out_dir, "low_res_two_view");
  return {join_path(dir, scene + ".pfm"), join_path(dir, scene + ".txt")};
}

void write_eth3d_submission(const std::string& out_dir, const std::string& scene,
                            const cv::Mat& disp, double runtime_s) {
  const SubmissionPaths p = eth3d_submission_paths(out_dir, scene);
  check_runtime(runtime_s);
  const cv::Mat f = nan_to_inf(single_channel_float(disp, p.disparity));
  io::write_pfm(p.disparity, f);
  util::write_file_atomic(p.time, "runtime " + format_python_float(runtime_s));
}

SubmissionEntry read_eth3d_submission(const std::string& out_dir, const std::string& scene) {
  const SubmissionPaths p = eth3d_submission_paths(out_dir, scene);
  SubmissionEntry e;
  e.disparity = io::read_pfm(p.disparity);
  const std::string text = io::read_file_bytes(p.time, 4096);
  const std::string key = "runtime ";
  if (text.compare(0, key.size(), key) != 0) {
    throw io::FormatError(p.time + ": expected \"runtime <seconds>\", got \"" + text + "\"");
  }
  e.runtime_s = parse_seconds(text.substr(key.size()), p.time);
  return e;
}

}  // namespace defom::eval
