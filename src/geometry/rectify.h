// Rectification of a raw calibrated pair with OpenCV (stereoRectify / fisheye::stereoRectify,
// initUndistortRectifyMap, bilinear remap). The maps are built once per rig and image size.
#pragma once

#include <opencv2/core.hpp>
#include <string>

#include "geometry/calib.h"

namespace defom::geom {

class Rectifier {
 public:
  // `image_size`: the size of the raw images; CalibError naming the calibration file and its size
  // key when the calibration gives a different one. `alpha`: stereoRectify's free scaling
  // (0 = only valid pixels, 1 = every raw pixel kept; the fisheye model's `balance`). A rig
  // whose file already gives R1 R2 P1 P2 (or a projection per camera, ROS) uses those.
  Rectifier(const StereoCalibration& calib, cv::Size image_size, double alpha = 0.0);

  // True when the calibration says the pair is already rectified: rectify() returns the
  // images untouched.
  bool passthrough() const { return passthrough_; }
  const RectifiedIntrinsics& intrinsics() const { return intr_; }
  cv::Size image_size() const { return size_; }

  // Rectified left/right images (any type cv::remap takes; pixels that map outside the raw image
  // are 0). CalibError when an image is not of the calibrated size.
  void rectify(const cv::Mat& left, const cv::Mat& right, cv::Mat& left_rect,
               cv::Mat& right_rect) const;

  // A map of the rectified left view (CV_32FC1 depth, Z along the rectified optical axis; inf =
  // invalid) brought back onto the raw left image: each raw pixel takes the depth of its
  // rectified position (nearest pixel, so holes stay holes), re-expressed as Z in the raw left
  // camera (the rectification rotates the camera). Pass-through rigs return the map itself.
  cv::Mat depth_to_raw_left(const cv::Mat& depth_rect) const;

  // The inverse of rectify(): the raw, distorted images the rig would take of a rectified pair
  // (bilinear; raw pixels whose rays leave the rectified view are 0). For example data and tests:
  // a rectified synthetic pair becomes the raw pair of this calibration. Pass-through rigs
  // return the images themselves. Builds the right camera's inverse map on each call (example
  // data only: defom_infer never needs it).
  void unrectify(const cv::Mat& left_rect, const cv::Mat& right_rect, cv::Mat& left_raw,
                 cv::Mat& right_raw) const;

  // Where each raw left pixel lies in the rectified left image (CV_32FC2), for tests and tools.
  const cv::Mat& raw_to_rect_left() const { return raw_to_rect_; }
  // The rectification (identity / the calibration's projections for pass-through rigs):
  // R1, R2 rotate the raw cameras into the rectified ones, P1, P2 (3x4) project from the
  // rectified left camera's frame, in the calibration's units.
  const cv::Mat& R1() const { return R1_; }
  const cv::Mat& R2() const { return R2_; }
  const cv::Mat& P1() const { return P1_; }
  const cv::Mat& P2() const { return P2_; }

 private:
  std::string source_;
  bool passthrough_ = false;
  cv::Size size_;
  RectifiedIntrinsics intr_;
  cv::Mat R1_, R2_, P1_, P2_;
  cv::Mat map1x_, map1y_, map2x_, map2y_;
  cv::Mat raw_to_rect_;
  StereoCalibration calib_;  // raw rigs: for unrectify()'s right-camera map
};

}  // namespace defom::geom
