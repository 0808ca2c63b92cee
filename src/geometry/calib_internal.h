// Internal to the calibration readers (geometry/calib.cpp, geometry/calib_formats.cpp): the
// parsers of each file layout and the content detection that picks one.
#pragma once

#include <map>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <utility>

#include "geometry/calib.h"
#include "util/strings.h"

namespace defom::geom::calib_detail {

// Throws CalibError("<name>: <what>").
[[noreturn]] void fail(const std::string& name, const std::string& what);
// `s` without leading and trailing whitespace.
using util::trim;

// OpenCV FileStorage: the keys of one or more files (merged), then the rig.
struct OpenCVKeys {
  std::map<std::string, std::pair<cv::Mat, std::string>> mats;  // key -> (matrix, file)
  std::optional<std::string> model, units;
  int width = 0, height = 0;
};
void read_opencv_file(const std::string& text, const std::string& name, OpenCVKeys& keys);
StereoCalibration finish_opencv(const OpenCVKeys& keys, const std::string& name);

// ROS camera_info: one file per camera.
struct RosCamera {
  cv::Mat K, D, R, P;
  DistortionModel model = DistortionModel::kPinhole;
  cv::Size size;
};
RosCamera parse_ros(const std::string& text, const std::string& name);
StereoCalibration finish_ros(const RosCamera& l, const RosCamera& r, const std::string& lname,
                             const std::string& rname);

// KITTI calib_cam_to_cam.txt and Middlebury / ETH3D calib.txt.
StereoCalibration parse_kitti(const std::string& text, const std::string& name);
StereoCalibration parse_middlebury(const std::string& text, const std::string& name);

// The layout of a calibration file, by content.
enum class Layout { kOpenCV, kRos, kKitti, kMiddlebury, kUnknown };
Layout detect(const std::string& text);

}  // namespace defom::geom::calib_detail
