// The calibration file layouts (geometry/calib.h): OpenCV FileStorage, ROS camera_info, KITTI
// and Middlebury / ETH3D text, with the checks they share.
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/persistence.hpp>
#include <optional>
#include <sstream>
#include <vector>

#include "geometry/calib.h"
#include "geometry/calib_internal.h"
#include "io/formats.h"

namespace defom::geom::calib_detail {

[[noreturn]] void fail(const std::string& name, const std::string& what) {
  throw CalibError(name + ": " + what);
}

namespace {

// Every parser's result starts here: the format and the file(s) it came from.
StereoCalibration new_calibration(CalibFormat format, std::string source) {
  StereoCalibration c;
  c.format = format;
  c.source = std::move(source);
  return c;
}

// Whitespace/`;`/`,`-separated numbers; CalibError naming the key when one is not a number.
std::vector<double> parse_numbers(const std::string& text, const std::string& name,
                                  const std::string& key) {
  std::string t = text;
  for (char& c : t) {
    if (c == ';' || c == ',' || c == '[' || c == ']') c = ' ';
  }
  std::istringstream in(t);
  std::vector<double> v;
  std::string tok;
  while (in >> tok) {
    char* end = nullptr;
    const double x = std::strtod(tok.c_str(), &end);
    if (end == tok.c_str() || *end != '\0' || !std::isfinite(x))
      fail(name, "key '" + key + "': '" + tok + "' is not a finite number");
    v.push_back(x);
  }
  return v;
}

cv::Mat to_mat(const std::vector<double>& v, int rows, int cols) {
  cv::Mat m(rows, cols, CV_64F);
  for (int i = 0; i < rows * cols; ++i) m.at<double>(i) = v[i];
  return m;
}

// ---- validation ---------------------------------------------------------------------------

void check_camera_matrix(const cv::Mat& K, const std::string& name, const std::string& key) {
  if (K.rows != 3 || K.cols != 3) fail(name, "key '" + key + "': expected a 3x3 matrix");
  const double fx = K.at<double>(0, 0), fy = K.at<double>(1, 1);
  if (!(fx > 0) || !(fy > 0))
    fail(name, "key '" + key + "': focal lengths must be positive (fx " + std::to_string(fx) +
                   ", fy " + std::to_string(fy) + ")");
  if (std::abs(cv::determinant(K)) < 1e-12)
    fail(name, "key '" + key + "': matrix is not invertible");
  if (std::abs(K.at<double>(2, 0)) > 1e-9 || std::abs(K.at<double>(2, 1)) > 1e-9 ||
      std::abs(K.at<double>(2, 2) - 1.0) > 1e-6)
    fail(name, "key '" + key + "': last row must be [0 0 1]");
}

void check_rotation(const cv::Mat& R, const std::string& name, const std::string& key) {
  if (R.rows != 3 || R.cols != 3) fail(name, "key '" + key + "': expected a 3x3 matrix");
  const double det = cv::determinant(R);
  if (std::abs(det) < 1e-9) fail(name, "key '" + key + "': matrix is not invertible");
  const double err = cv::norm(R.t() * R - cv::Mat::eye(3, 3, CV_64F), cv::NORM_INF);
  if (err > 1e-3 || det < 0)
    fail(name, "key '" + key + "': not a rotation matrix (|R^T R - I| = " + std::to_string(err) +
                   ", det " + std::to_string(det) + ")");
}

void check_distortion(const cv::Mat& D, DistortionModel model, const std::string& name,
                      const std::string& key) {
  const int n = static_cast<int>(D.total());
  if (model == DistortionModel::kFisheye) {
    if (n != 4)
      fail(name, "key '" + key + "': the fisheye (equidistant) model takes 4 coefficients, got " +
                     std::to_string(n));
  } else if (n != 0 && n != 4 && n != 5 && n != 8 && n != 12 && n != 14) {
    fail(name,
         "key '" + key + "': expected 4, 5, 8, 12 or 14 coefficients, got " + std::to_string(n));
  }
}

DistortionModel parse_model(const std::string& s, const std::string& name, const std::string& key) {
  if (s == "plumb_bob" || s == "radtan" || s == "pinhole") return DistortionModel::kPinhole;
  if (s == "rational_polynomial") return DistortionModel::kRational;
  if (s == "equidistant" || s == "fisheye" || s == "kannala_brandt")
    return DistortionModel::kFisheye;
  fail(name, "key '" + key + "': unknown distortion model '" + s +
                 "' (plumb_bob, rational_polynomial, equidistant)");
}

double parse_units(const std::string& s, const std::string& name) {
  if (s == "m" || s == "metres" || s == "meters") return 1.0;
  if (s == "cm") return 0.01;
  if (s == "mm" || s == "millimetres" || s == "millimeters") return 0.001;
  fail(name, "key 'units': unknown units '" + s + "' (m, cm, mm)");
}

bool is_zero(const cv::Mat& m) { return m.empty() || cv::countNonZero(cv::abs(m) > 1e-12) == 0; }

// A raw rig that needs no rectification: no distortion, parallel cameras, horizontal baseline,
// equal focal lengths and rows.
bool already_rectified(const StereoCalibration& c) {
  if (!is_zero(c.D1) || !is_zero(c.D2)) return false;
  if (cv::norm(c.R - cv::Mat::eye(3, 3, CV_64F), cv::NORM_INF) > 1e-9) return false;
  const double tx = c.T.at<double>(0), ty = c.T.at<double>(1), tz = c.T.at<double>(2);
  if (std::abs(ty) > 1e-9 * std::abs(tx) || std::abs(tz) > 1e-9 * std::abs(tx)) return false;
  const auto& a = c.K1;
  const auto& b = c.K2;
  return a.at<double>(0, 0) == b.at<double>(0, 0) && a.at<double>(1, 1) == b.at<double>(1, 1) &&
         a.at<double>(1, 2) == b.at<double>(1, 2) && a.at<double>(0, 1) == 0 &&
         b.at<double>(0, 1) == 0;
}

void finish_raw(StereoCalibration& c, const std::string& name) {
  check_camera_matrix(c.K1, name, "K1");
  check_camera_matrix(c.K2, name, "K2");
  check_distortion(c.D1, c.model, name, "D1");
  check_distortion(c.D2, c.model, name, "D2");
  check_rotation(c.R, name, "R");
  if (c.T.total() != 3) fail(name, "key 'T': expected 3 values");
  c.T = c.T.reshape(1, 3);
  if (cv::norm(c.T) < 1e-12) fail(name, "key 'T': baseline is 0");
  if (!c.P1.empty()) {
    c.rectified = intrinsics_from_projections(c.P1, c.P2, c.units_to_m, units_name(c.units_to_m),
                                              c.image_size, name);
  } else if (already_rectified(c)) {
    c.is_rectified = true;
    cv::Mat P1 = cv::Mat::zeros(3, 4, CV_64F), P2 = cv::Mat::zeros(3, 4, CV_64F);
    c.K1.copyTo(P1(cv::Rect(0, 0, 3, 3)));
    c.K2.copyTo(P2(cv::Rect(0, 0, 3, 3)));
    P2.at<double>(0, 3) = c.K2.at<double>(0, 0) * c.T.at<double>(0);
    c.rectified = intrinsics_from_projections(P1, P2, c.units_to_m, units_name(c.units_to_m),
                                              c.image_size, name);
  }
}

}  // namespace

// ---- OpenCV FileStorage --------------------------------------------------------------------

namespace {

// A matrix, a list or a number under `key` as a CV_64F matrix (empty when the key is absent).
cv::Mat read_matrix(const cv::FileStorage& fs, const std::string& key, const std::string& name) {
  cv::FileNode n = fs[key];
  if (n.empty() || n.isNone()) return {};
  cv::Mat m;
  try {
    if (n.isMap()) {
      n >> m;
    } else if (n.isSeq()) {
      std::vector<double> v;
      n >> v;
      m = cv::Mat(v, true).reshape(1, 1);
    } else if (n.isReal() || n.isInt()) {
      m = (cv::Mat_<double>(1, 1) << static_cast<double>(n));
    }
  } catch (const cv::Exception& e) {
    fail(name, "key '" + key + "': not a matrix (" + e.err + ")");
  }
  if (m.empty()) fail(name, "key '" + key + "': not a matrix");
  if (m.channels() != 1) m = m.reshape(1, m.rows);
  m.convertTo(m, CV_64F);
  for (int i = 0; i < static_cast<int>(m.total()); ++i) {
    if (!std::isfinite(m.at<double>(i))) fail(name, "key '" + key + "': non-finite value");
  }
  return m;
}

// An image dimension under `key` (0 when absent).
int read_dimension(const cv::FileStorage& fs, const std::string& key, const std::string& name) {
  cv::FileNode n = fs[key];
  if (n.empty() || n.isNone()) return 0;
  if (!n.isInt() && !n.isReal()) fail(name, "key '" + key + "': not a number");
  const double v = static_cast<double>(n);
  if (v <= 0 || v > io::kMaxDim || v != std::floor(v))
    fail(name, "key '" + key + "': not a valid image dimension");
  return static_cast<int>(v);
}

// The names OpenCV's samples and stereoCalibrate users give each matrix, and ours.
const std::vector<std::pair<std::string, std::string>>& matrix_aliases() {
  // clang-format off
  static const std::vector<std::pair<std::string, std::string>> aliases = {
      {"K1", "K1"}, {"M1", "K1"}, {"cameraMatrix1", "K1"},
      {"K2", "K2"}, {"M2", "K2"}, {"cameraMatrix2", "K2"},
      {"D1", "D1"}, {"distCoeffs1", "D1"}, {"D2", "D2"}, {"distCoeffs2", "D2"},
      {"R", "R"}, {"T", "T"}, {"R1", "R1"}, {"R2", "R2"}, {"P1", "P1"}, {"P2", "P2"}, {"Q", "Q"}};
  // clang-format on
  return aliases;
}

}  // namespace

void read_opencv_file(const std::string& text, const std::string& name, OpenCVKeys& keys) {
  cv::FileStorage fs;
  try {
    fs.open(text, cv::FileStorage::READ | cv::FileStorage::MEMORY);
  } catch (const cv::Exception& e) {
    fail(name, std::string("not a valid OpenCV FileStorage file: ") + e.err);
  }
  if (!fs.isOpened()) fail(name, "not a valid OpenCV FileStorage file");
  for (const auto& [key, canon] : matrix_aliases()) {
    cv::Mat m = read_matrix(fs, key, name);
    if (!m.empty()) keys.mats[canon] = {m, name};
  }
  for (const auto& [w, h] : std::vector<std::pair<std::string, std::string>>{
           {"image_width", "image_height"}, {"width", "height"}}) {
    const int wv = read_dimension(fs, w, name), hv = read_dimension(fs, h, name);
    if ((wv == 0) != (hv == 0)) fail(name, "key '" + (wv ? h : w) + "' missing");
    if (wv) keys.width = wv, keys.height = hv;
  }
  for (const std::string key : {"imageSize", "image_size"}) {
    cv::Mat s = read_matrix(fs, key, name);
    if (s.empty()) continue;
    if (s.total() != 2) fail(name, "key '" + key + "': expected [width, height]");
    const double w = s.at<double>(0), h = s.at<double>(1);
    if (w <= 0 || h <= 0 || w > io::kMaxDim || h > io::kMaxDim)
      fail(name, "key '" + key + "': not a valid image size");
    keys.width = static_cast<int>(w), keys.height = static_cast<int>(h);
  }
  for (const std::string key : {"distortion_model", "units"}) {
    cv::FileNode n = fs[key];
    if (n.empty() || n.isNone()) continue;
    if (!n.isString()) fail(name, "key '" + key + "': expected a string");
    (key == "units" ? keys.units : keys.model) = static_cast<std::string>(n);
  }
}

StereoCalibration finish_opencv(const OpenCVKeys& keys, const std::string& name) {
  StereoCalibration c = new_calibration(CalibFormat::kOpenCV, name);
  auto need = [&](const std::string& key) -> cv::Mat {
    auto it = keys.mats.find(key);
    if (it == keys.mats.end()) {
      fail(name, "key '" + key + "' missing" +
                     (key[0] == 'K' ? std::string(" (also looked for M") + key[1] + ")" : ""));
    }
    return it->second.first;
  };
  c.K1 = need("K1"), c.K2 = need("K2"), c.D1 = need("D1"), c.D2 = need("D2");
  c.R = need("R"), c.T = need("T");
  if (c.R.total() == 3) cv::Rodrigues(c.R.reshape(1, 3), c.R);  // a rotation vector
  if (keys.units) c.units_to_m = parse_units(*keys.units, name);
  if (keys.model) {
    c.model = parse_model(*keys.model, name, "distortion_model");
  } else {
    c.model = std::max(c.D1.total(), c.D2.total()) > 5 ? DistortionModel::kRational
                                                       : DistortionModel::kPinhole;
  }
  if (keys.width) c.image_size = cv::Size(keys.width, keys.height);
  int n_rect = 0;
  for (const std::string k : {"R1", "R2", "P1", "P2"}) n_rect += keys.mats.count(k);
  if (n_rect != 0 && n_rect != 4) {
    for (const std::string k : {"R1", "R2", "P1", "P2"}) {
      if (!keys.mats.count(k)) fail(name, "key '" + k + "' missing (R1 R2 P1 P2 go together)");
    }
  }
  if (n_rect == 4) {
    c.R1 = need("R1"), c.R2 = need("R2"), c.P1 = need("P1"), c.P2 = need("P2");
    check_rotation(c.R1, name, "R1");
    check_rotation(c.R2, name, "R2");
    for (const std::string k : {"P1", "P2"}) {
      const cv::Mat& P = k == "P1" ? c.P1 : c.P2;
      if (P.rows != 3 || P.cols != 4) fail(name, "key '" + k + "': expected a 3x4 matrix");
    }
  }
  finish_raw(c, name);
  return c;
}

// ---- ROS camera_info -----------------------------------------------------------------------

RosCamera parse_ros(const std::string& text, const std::string& name) {
  YAML::Node root;
  try {
    root = YAML::Load(text);
  } catch (const YAML::Exception& e) {
    fail(name, "YAML error at line " + std::to_string(e.mark.line + 1) + ": " + e.msg);
  }
  if (!root.IsMap()) fail(name, "not a camera_info YAML map");
  auto matrix = [&](const std::string& key, int rows, int cols, bool any_cols) -> cv::Mat {
    const YAML::Node n = root[key];
    if (!n) fail(name, "key '" + key + "' missing");
    const YAML::Node data = n.IsMap() ? n["data"] : n;
    if (!data || !data.IsSequence()) fail(name, "key '" + key + "': no 'data' list");
    std::vector<double> v;
    try {
      for (const auto& x : data) v.push_back(x.as<double>());
    } catch (const YAML::Exception&) {
      fail(name, "key '" + key + "': 'data' holds a value that is not a number");
    }
    for (double x : v) {
      if (!std::isfinite(x)) fail(name, "key '" + key + "': non-finite value");
    }
    if (any_cols) cols = static_cast<int>(v.size());
    if (static_cast<int>(v.size()) != rows * cols)
      fail(name, "key '" + key + "': expected " + std::to_string(rows * cols) + " values, got " +
                     std::to_string(v.size()));
    if (n.IsMap() && n["rows"] && n["cols"]) {
      int r = 0, cc = 0;
      try {
        r = n["rows"].as<int>(), cc = n["cols"].as<int>();
      } catch (const YAML::Exception&) {
        fail(name, "key '" + key + "': rows/cols are not integers");
      }
      if (r * cc != static_cast<int>(v.size()))
        fail(name, "key '" + key + "': rows x cols (" + std::to_string(r) + "x" +
                       std::to_string(cc) + ") does not match its " + std::to_string(v.size()) +
                       " values");
    }
    return to_mat(v, rows, cols);
  };
  RosCamera cam;
  cam.K = matrix("camera_matrix", 3, 3, false);
  cam.D = matrix("distortion_coefficients", 1, 0, true);
  cam.R = matrix("rectification_matrix", 3, 3, false);
  cam.P = matrix("projection_matrix", 3, 4, false);
  if (root["distortion_model"]) {
    std::string m;
    try {
      m = root["distortion_model"].as<std::string>();
    } catch (const YAML::Exception&) {
      fail(name, "key 'distortion_model': expected a string");
    }
    cam.model = parse_model(m, name, "distortion_model");
  }
  int w = 0, h = 0;
  try {
    if (root["image_width"]) w = root["image_width"].as<int>();
    if (root["image_height"]) h = root["image_height"].as<int>();
  } catch (const YAML::Exception&) {
    fail(name, "key 'image_width'/'image_height': not an integer");
  }
  if (w < 0 || h < 0 || w > io::kMaxDim || h > io::kMaxDim || ((w == 0) != (h == 0)))
    fail(name, "key '" + std::string(w <= 0 ? "image_width" : "image_height") +
                   "': missing or not a valid image dimension");
  if (w) cam.size = cv::Size(w, h);
  check_camera_matrix(cam.K, name, "camera_matrix");
  check_rotation(cam.R, name, "rectification_matrix");
  check_distortion(cam.D, cam.model, name, "distortion_coefficients");
  return cam;
}

StereoCalibration finish_ros(const RosCamera& l, const RosCamera& r, const std::string& lname,
                             const std::string& rname) {
  StereoCalibration c = new_calibration(CalibFormat::kRos, lname + "," + rname);
  if (l.model != r.model)
    fail(rname, "key 'distortion_model': differs from the left camera's (" + lname + ")");
  if (l.size != r.size)
    fail(rname, "key 'image_width'/'image_height': differs from the left camera's (" + lname + ")");
  c.model = l.model;
  c.image_size = l.size;
  c.K1 = l.K, c.D1 = l.D, c.K2 = r.K, c.D2 = r.D, c.R1 = l.R, c.R2 = r.R, c.P1 = l.P, c.P2 = r.P;
  if (std::abs(l.P.at<double>(0, 3)) > 1e-9)
    fail(lname,
         "key 'projection_matrix': the left camera's P[0][3] must be 0 (is this the right "
         "camera? give left,right)");
  c.rectified = intrinsics_from_projections(l.P, r.P, 1.0, "m", c.image_size, rname);
  // Stereo extrinsics of the raw rig, for completeness: R = R2^T R1, T from the baseline.
  c.R = r.R.t() * l.R;
  c.T = r.R.t() * (cv::Mat_<double>(3, 1) << -c.rectified.baseline_m, 0, 0);
  auto identity_cam = [](const RosCamera& cam) {
    return is_zero(cam.D) && cv::norm(cam.R - cv::Mat::eye(3, 3, CV_64F), cv::NORM_INF) < 1e-12 &&
           cv::norm(cam.K - cam.P(cv::Rect(0, 0, 3, 3)), cv::NORM_INF) < 1e-9;
  };
  c.is_rectified = identity_cam(l) && identity_cam(r);
  return c;
}

// ---- KITTI / Middlebury text layouts ------------------------------------------------------

namespace {

std::map<std::string, std::string> key_values(const std::string& text, char sep) {
  std::map<std::string, std::string> kv;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    const auto p = line.find(sep);
    if (p == std::string::npos) continue;
    kv[trim(line.substr(0, p))] = trim(line.substr(p + 1));
  }
  return kv;
}

cv::Mat kv_matrix(const std::map<std::string, std::string>& kv, const std::string& key, int rows,
                  int cols, const std::string& name) {
  auto it = kv.find(key);
  if (it == kv.end()) fail(name, "key '" + key + "' missing");
  const auto v = parse_numbers(it->second, name, key);
  if (static_cast<int>(v.size()) != rows * cols)
    fail(name, "key '" + key + "': expected " + std::to_string(rows * cols) + " values, got " +
                   std::to_string(v.size()));
  return to_mat(v, rows, cols);
}

std::optional<double> kv_number(const std::map<std::string, std::string>& kv,
                                const std::string& key, const std::string& name) {
  auto it = kv.find(key);
  if (it == kv.end()) return std::nullopt;
  const auto v = parse_numbers(it->second, name, key);
  if (v.size() != 1) fail(name, "key '" + key + "': expected one number");
  return v[0];
}

int kv_dim(const std::map<std::string, std::string>& kv, const std::string& key,
           const std::string& name) {
  const auto v = kv_number(kv, key, name);
  if (!v) fail(name, "key '" + key + "' missing");
  if (*v <= 0 || *v > io::kMaxDim || *v != std::floor(*v))
    fail(name, "key '" + key + "': not a valid image dimension");
  return static_cast<int>(*v);
}

}  // namespace

StereoCalibration parse_kitti(const std::string& text, const std::string& name) {
  const auto kv = key_values(text, ':');
  StereoCalibration c = new_calibration(CalibFormat::kKitti, name);
  c.is_rectified = true;
  const bool raw_layout = kv.count("P_rect_02") || kv.count("P_rect_03");
  const std::string k2 = raw_layout ? "P_rect_02" : "P2", k3 = raw_layout ? "P_rect_03" : "P3";
  c.P1 = kv_matrix(kv, k2, 3, 4, name);
  c.P2 = kv_matrix(kv, k3, 3, 4, name);
  if (kv.count("S_rect_02")) {
    const cv::Mat s = kv_matrix(kv, "S_rect_02", 1, 2, name);
    const double w = s.at<double>(0), h = s.at<double>(1);
    if (w <= 0 || h <= 0 || w > io::kMaxDim || h > io::kMaxDim)
      fail(name, "key 'S_rect_02': not a valid image size");
    c.image_size = cv::Size(static_cast<int>(w), static_cast<int>(h));
  }
  check_camera_matrix(c.P1(cv::Rect(0, 0, 3, 3)).clone(), name, k2);
  check_camera_matrix(c.P2(cv::Rect(0, 0, 3, 3)).clone(), name, k3);
  c.rectified = intrinsics_from_projections(c.P1, c.P2, 1.0, "m", c.image_size, name);
  return c;
}

StereoCalibration parse_middlebury(const std::string& text, const std::string& name) {
  const auto kv = key_values(text, '=');
  StereoCalibration c = new_calibration(CalibFormat::kMiddlebury, name);
  c.is_rectified = true;
  c.units_to_m = 0.001;
  const cv::Mat K0 = kv_matrix(kv, "cam0", 3, 3, name), K1 = kv_matrix(kv, "cam1", 3, 3, name);
  check_camera_matrix(K0, name, "cam0");
  check_camera_matrix(K1, name, "cam1");
  const auto baseline = kv_number(kv, "baseline", name);
  if (!baseline) fail(name, "key 'baseline' missing");
  if (!(*baseline > 0))
    fail(name, "key 'baseline': must be positive (mm), got " + trim(kv.at("baseline")));
  if (std::abs(K0.at<double>(0, 0) - K1.at<double>(0, 0)) > 1e-6 * K0.at<double>(0, 0) ||
      std::abs(K0.at<double>(1, 2) - K1.at<double>(1, 2)) > 1e-3)
    fail(name, "key 'cam1': focal length or cy differs from cam0's (not a rectified pair)");
  c.image_size = cv::Size(kv_dim(kv, "width", name), kv_dim(kv, "height", name));
  auto& r = c.rectified;
  r.fx = K0.at<double>(0, 0), r.fy = K0.at<double>(1, 1);
  r.cx0 = K0.at<double>(0, 2), r.cx1 = K1.at<double>(0, 2), r.cy = K0.at<double>(1, 2);
  r.baseline_m = *baseline * 0.001;
  r.units = "mm";
  r.size = c.image_size;
  // Middlebury defines doffs = cx1 - cx0; a file whose doffs says otherwise is inconsistent.
  if (const auto doffs = kv_number(kv, "doffs", name)) {
    if (std::abs(*doffs - r.doffs()) > 0.01)
      fail(name, "key 'doffs': " + trim(kv.at("doffs")) +
                     " differs from cam1 cx - cam0 cx = " + std::to_string(r.doffs()));
  }
  c.K1 = K0, c.K2 = K1;
  return c;
}

namespace {

bool has_line_starting(const std::string& text, const std::string& prefix) {
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    if (trim(line).rfind(prefix, 0) == 0) return true;
  }
  return false;
}

}  // namespace

Layout detect(const std::string& text) {
  const std::string head = trim(text.substr(0, 64));
  if (head.rfind("%YAML", 0) == 0 || text.find("<opencv_storage>") != std::string::npos ||
      text.find("!!opencv-matrix") != std::string::npos)
    return Layout::kOpenCV;
  if (has_line_starting(text, "cam0=") || has_line_starting(text, "cam0 ="))
    return Layout::kMiddlebury;
  if (has_line_starting(text, "P_rect_02:") || has_line_starting(text, "P2:"))
    return Layout::kKitti;
  if (text.find("camera_matrix") != std::string::npos) return Layout::kRos;
  // OpenCV's JSON/YAML without the header still has K1/M1.
  if (text.find("\"K1\"") != std::string::npos || has_line_starting(text, "K1:") ||
      has_line_starting(text, "M1:"))
    return Layout::kOpenCV;
  return Layout::kUnknown;
}

}  // namespace defom::geom::calib_detail
