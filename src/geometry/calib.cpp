#include "geometry/calib.h"

#include <algorithm>
#include <opencv2/calib3d.hpp>
#include <sstream>
#include <vector>

#include "geometry/calib_internal.h"
#include "io/formats.h"
#include "util/atomic_file.h"

namespace defom::geom {

using namespace calib_detail;

namespace {

constexpr std::size_t kMaxCalibBytes = 16u << 20;  // calibration files are a few KB

std::vector<std::string> split(const std::string& s, char sep) {
  std::vector<std::string> out;
  std::string cur;
  std::istringstream in(s);
  while (std::getline(in, cur, sep)) out.push_back(trim(cur));
  return out;
}

}  // namespace

const char* to_string(CalibFormat f) {
  switch (f) {
    case CalibFormat::kOpenCV:
      return "OpenCV FileStorage";
    case CalibFormat::kRos:
      return "ROS camera_info";
    case CalibFormat::kKitti:
      return "KITTI";
    case CalibFormat::kMiddlebury:
      return "Middlebury";
  }
  return "?";
}

const char* to_string(DistortionModel m) {
  switch (m) {
    case DistortionModel::kPinhole:
      return "plumb_bob";
    case DistortionModel::kRational:
      return "rational_polynomial";
    case DistortionModel::kFisheye:
      return "equidistant";
  }
  return "?";
}

const char* units_name(double units_to_m) {
  return units_to_m == 1.0 ? "m" : units_to_m == 0.01 ? "cm" : "mm";
}

RectifiedIntrinsics RectifiedIntrinsics::scaled(double s) const {
  RectifiedIntrinsics r = *this;
  r.fx *= s, r.fy *= s;
  r.cx0 = (cx0 + 0.5) * s - 0.5;
  r.cx1 = (cx1 + 0.5) * s - 0.5;
  r.cy = (cy + 0.5) * s - 0.5;
  r.size = cv::Size(static_cast<int>(std::lround(size.width * s)),
                    static_cast<int>(std::lround(size.height * s)));
  return r;
}

RectifiedIntrinsics intrinsics_from_projections(const cv::Mat& P1, const cv::Mat& P2,
                                                double units_to_m, const std::string& units,
                                                cv::Size size, const std::string& name) {
  if (P1.rows != 3 || P1.cols != 4 || P2.rows != 3 || P2.cols != 4)
    fail(name, "key 'P1'/'P2': expected 3x4 projection matrices");
  RectifiedIntrinsics r;
  r.fx = P1.at<double>(0, 0), r.fy = P1.at<double>(1, 1);
  r.cx0 = P1.at<double>(0, 2), r.cx1 = P2.at<double>(0, 2), r.cy = P1.at<double>(1, 2);
  if (!(r.fx > 0) || !(r.fy > 0)) fail(name, "key 'P1': focal lengths must be positive");
  if (std::abs(P2.at<double>(0, 0) - r.fx) > 1e-6 * r.fx ||
      std::abs(P2.at<double>(1, 2) - r.cy) > 1e-3)
    fail(name, "key 'P2': focal length or cy differs from P1's (not a rectified pair)");
  const double tx = P1.at<double>(0, 3) - P2.at<double>(0, 3);
  const double ty = P1.at<double>(1, 3) - P2.at<double>(1, 3);
  // KITTI's P_rect_0x carry small y/z offsets (mm) of each camera from cam0: tolerated.
  if (std::abs(ty) > 0.02 * std::abs(tx))
    fail(name, "key 'P2': a vertical stereo rig (P2[1][3] != 0) is not supported");
  if (std::abs(tx) < 1e-12 * r.fx) fail(name, "key 'P2': baseline is 0 (P2[0][3] = 0)");
  if (tx < 0)
    fail(name,
         "key 'P2': the second camera is left of the first (baseline < 0): swap left and "
         "right");
  r.baseline_m = tx / r.fx * units_to_m;
  r.units = units;
  r.size = size;
  return r;
}

StereoCalibration parse_calibration_text(const std::string& text, const std::string& name) {
  switch (detect(text)) {
    case Layout::kOpenCV: {
      OpenCVKeys keys;
      read_opencv_file(text, name, keys);
      return finish_opencv(keys, name);
    }
    case Layout::kMiddlebury:
      return parse_middlebury(text, name);
    case Layout::kKitti:
      return parse_kitti(text, name);
    case Layout::kRos:
      fail(name,
           "a ROS camera_info file describes one camera: give both, --calib left.yaml,right.yaml");
    case Layout::kUnknown:
      break;
  }
  fail(name,
       "unknown calibration layout (expected OpenCV FileStorage YAML/XML, ROS camera_info, "
       "KITTI calib_cam_to_cam.txt or Middlebury/ETH3D calib.txt)");
}

StereoCalibration load_calibration(const std::string& spec) {
  const auto files = split(spec, ',');
  if (files.empty() || std::any_of(files.begin(), files.end(), [](auto& f) { return f.empty(); }))
    throw CalibError("--calib '" + spec + "': empty file name");
  std::vector<std::string> texts;
  for (const auto& f : files) {
    try {
      texts.push_back(io::read_file_bytes(f, kMaxCalibBytes));
    } catch (const io::FormatError& e) {
      throw CalibError(e.what());
    }
  }
  if (files.size() == 1) {
    auto c = parse_calibration_text(texts[0], files[0]);
    c.source = files[0];
    return c;
  }
  const Layout first = detect(texts[0]);
  if (first == Layout::kRos) {
    if (files.size() != 2)
      throw CalibError("--calib '" + spec + "': ROS camera_info takes two files, left,right");
    if (detect(texts[1]) != Layout::kRos) fail(files[1], "not a ROS camera_info file");
    return finish_ros(parse_ros(texts[0], files[0]), parse_ros(texts[1], files[1]), files[0],
                      files[1]);
  }
  if (first == Layout::kOpenCV) {
    OpenCVKeys keys;
    for (size_t i = 0; i < files.size(); ++i) {
      if (detect(texts[i]) != Layout::kOpenCV) fail(files[i], "not an OpenCV FileStorage file");
      read_opencv_file(texts[i], files[i], keys);
    }
    auto c = finish_opencv(keys, spec);
    c.source = spec;
    return c;
  }
  throw CalibError("--calib '" + spec +
                   "': several files are only for OpenCV FileStorage (merged) or ROS camera_info "
                   "(left,right)");
}

StereoCalibration example_raw_rig(cv::Size size) {
  StereoCalibration c;
  c.source = "example rig";
  c.format = CalibFormat::kOpenCV;
  c.model = DistortionModel::kPinhole;
  c.image_size = size;
  const double w = size.width, h = size.height, f = 0.75 * w;
  c.K1 = (cv::Mat_<double>(3, 3) << f, 0, 0.5 * w + 0.011 * w, 0, 0.998 * f, 0.5 * h - 0.009 * h, 0,
          0, 1);
  c.K2 = (cv::Mat_<double>(3, 3) << 0.99 * f, 0, 0.5 * w - 0.008 * w, 0, 0.991 * f,
          0.5 * h + 0.012 * h, 0, 0, 1);
  c.D1 = (cv::Mat_<double>(1, 5) << -0.12, 0.03, 0.0008, -0.0006, 0.0);
  c.D2 = (cv::Mat_<double>(1, 5) << -0.11, 0.025, -0.0005, 0.0004, 0.0);
  cv::Mat rvec = (cv::Mat_<double>(3, 1) << 0.004, -0.008, 0.003);
  cv::Rodrigues(rvec, c.R);
  c.T = (cv::Mat_<double>(3, 1) << -0.12, 0.0015, -0.001);
  c.units_to_m = 1.0;
  return c;
}

void write_opencv_calibration(const std::string& path, const StereoCalibration& c) {
  cv::FileStorage fs(".yml", cv::FileStorage::WRITE | cv::FileStorage::MEMORY);
  fs << "image_width" << c.image_size.width << "image_height" << c.image_size.height;
  fs << "distortion_model" << to_string(c.model);
  fs << "units" << units_name(c.units_to_m);
  fs << "K1" << c.K1 << "D1" << c.D1 << "K2" << c.K2 << "D2" << c.D2 << "R" << c.R << "T" << c.T;
  util::write_file_atomic(path, fs.releaseAndGetString());
}

}  // namespace defom::geom
