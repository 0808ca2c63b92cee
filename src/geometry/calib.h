// Stereo calibration files in the formats people have, read into one description of the rig
// (torch-free: OpenCV and yaml-cpp only). The format is detected by content, not by name:
//  - OpenCV FileStorage YAML/XML as cv::stereoCalibrate and OpenCV's stereo samples write them:
//    K1 D1 K2 D2 R T (M1/M2 accepted for K1/K2), optionally R1 R2 P1 P2 Q already computed,
//    the image size as image_width/image_height, width/height or imageSize/image_size ([w, h]).
//    Several files ("intrinsics.yml,extrinsics.yml", as OpenCV's stereo_calib sample writes
//    them) are merged. Optional `distortion_model` (plumb_bob, rational_polynomial, equidistant
//    or fisheye) and `units` (m, cm, mm) keys; without them the model follows D's length and
//    the units are metres.
//  - Two ROS camera_info YAML files "left.yaml,right.yaml" (camera_matrix,
//    distortion_coefficients, rectification_matrix, projection_matrix, distortion_model
//    plumb_bob / rational_polynomial / equidistant, image_width/image_height). As ROS'
//    image_proc does, the images are rectified with the files' own R and P (metres, the ROS
//    convention: P_right[0][3] = -fx * baseline).
//  - KITTI calib_cam_to_cam.txt (P_rect_02, P_rect_03, S_rect_02) or the stereo benchmarks'
//    P2:/P3: files: already rectified, metres.
//  - Middlebury calib.txt (cam0, cam1, doffs, baseline in mm, width, height, ndisp); ETH3D's
//    two-view scenes use the same layout. Already rectified, millimetres.
// Every problem (missing key, wrong shape, non-invertible matrix, zero baseline, unknown layout)
// is a CalibError whose message names the file and the key.
#pragma once

#include <opencv2/core.hpp>
#include <stdexcept>
#include <string>

namespace defom::geom {

class CalibError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

enum class CalibFormat { kOpenCV, kRos, kKitti, kMiddlebury };
enum class DistortionModel {
  kPinhole,
  kRational,
  kFisheye
};  // kPinhole = plumb_bob (k1 k2 p1 p2 [k3])

const char* to_string(CalibFormat f);
const char* to_string(DistortionModel m);
// "m", "cm" or "mm" for StereoCalibration::units_to_m 1, 0.01, 0.001.
const char* units_name(double units_to_m);

// The rectified rig in which disparity, depth and points are reported: left camera
// x = fx * X / Z + cx0, right camera x = fx * (X - baseline) / Z + cx1, rows y = fy * Y / Z + cy.
// Depth from disparity d = x_left - x_right: Z = fx * baseline / (d + doffs), doffs = cx1 - cx0.
struct RectifiedIntrinsics {
  double fx = 0, fy = 0, cx0 = 0, cx1 = 0, cy = 0;
  double baseline_m = 0;    // metres, always (the source's units are in `units`)
  std::string units = "m";  // units of the calibration file: m, cm or mm
  cv::Size size;            // image size the intrinsics refer to
  double doffs() const { return cx1 - cx0; }
  // The intrinsics of the images resized by `s` (cv::resize maps pixel centres:
  // c' = (c + 0.5) * s - 0.5).
  RectifiedIntrinsics scaled(double s) const;
};

struct StereoCalibration {
  std::string source;  // the file(s) as given, for messages
  CalibFormat format = CalibFormat::kOpenCV;
  DistortionModel model = DistortionModel::kPinhole;
  cv::Size image_size;  // empty = not in the file (taken from the images)
  // Already rectified (KITTI, Middlebury, or a raw calibration without distortion whose
  // rectification is the identity): the images pass through untouched and `rectified` holds
  // the rig.
  bool is_rectified = false;
  RectifiedIntrinsics rectified;
  // The raw rig (CV_64F): K1 K2 3x3, D1 D2 1xN, R 3x3, T 3x1 (left -> right camera, in the file's
  // units), and when the file has them the rectification R1 R2 (3x3), P1 P2 (3x4).
  cv::Mat K1, D1, K2, D2, R, T, R1, R2, P1, P2;
  double units_to_m = 1.0;
};

// Reads `spec` (one file, or comma-separated files: several OpenCV files or two ROS files).
StereoCalibration load_calibration(const std::string& spec);

// The same from the text of one file (`name` in messages); for tests and dataset readers.
StereoCalibration parse_calibration_text(const std::string& text, const std::string& name);

// Intrinsics from the rectified projection matrices P1, P2 (3x4, CV_64F) of a horizontal rig,
// in `units` (`units_to_m` converts P2's translation to metres). CalibError naming `name` when
// the rig is not horizontal, fx is not positive or the baseline is 0.
RectifiedIntrinsics intrinsics_from_projections(const cv::Mat& P1, const cv::Mat& P2,
                                                double units_to_m, const std::string& units,
                                                cv::Size size, const std::string& name);

// A raw calibrated rig for examples and tests (`size` images, metres): pinhole cameras with
// radial-tangential distortion (barrel, k1 ~ -0.12), slightly different intrinsics, rotated a
// few milliradians against each other, 12 cm apart; fx = 0.75 * width.
StereoCalibration example_raw_rig(cv::Size size);

// The raw rig of `c` (K1 D1 K2 D2 R T, the image size, distortion_model and units) as OpenCV
// FileStorage YAML, as cv::stereoCalibrate's users save it; load_calibration reads it back.
// Atomic.
void write_opencv_calibration(const std::string& path, const StereoCalibration& c);

}  // namespace defom::geom
