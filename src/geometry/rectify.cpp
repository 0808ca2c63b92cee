#include "geometry/rectify.h"

#include <cmath>
#include <limits>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <vector>

namespace defom::geom {

namespace {

std::string size_key(CalibFormat f) {
  switch (f) {
    case CalibFormat::kKitti:
      return "S_rect_02";
    case CalibFormat::kMiddlebury:
      return "width/height";
    default:
      return "image_width/image_height";
  }
}

std::string size_str(cv::Size s) {
  return std::to_string(s.width) + "x" + std::to_string(s.height);
}

// Where each raw pixel of a camera lies in its rectified image (CV_32FC2): the rig's own
// undistortion, then the rectifying rotation and projection.
cv::Mat raw_to_rectified(const StereoCalibration& c, bool left, const cv::Mat& R, const cv::Mat& P,
                         cv::Size size) {
  std::vector<cv::Point2f> raw;
  raw.reserve(static_cast<size_t>(size.area()));
  for (int y = 0; y < size.height; ++y) {
    for (int x = 0; x < size.width; ++x) raw.emplace_back(float(x), float(y));
  }
  const cv::Mat& K = left ? c.K1 : c.K2;
  const cv::Mat& D = left ? c.D1 : c.D2;
  const cv::Mat Pk = P(cv::Rect(0, 0, 3, 3));
  std::vector<cv::Point2f> rect;
  if (c.model == DistortionModel::kFisheye) {
    cv::fisheye::undistortPoints(raw, rect, K, D, R, Pk);
  } else {
    cv::undistortPoints(raw, rect, K, D, R, Pk);
  }
  return cv::Mat(rect, true).reshape(2, size.height);
}

}  // namespace

Rectifier::Rectifier(const StereoCalibration& calib, cv::Size image_size, double alpha)
    : source_(calib.source), size_(image_size) {
  if (image_size.width <= 0 || image_size.height <= 0)
    throw CalibError(source_ + ": empty image size");
  if (!calib.image_size.empty() && calib.image_size != image_size) {
    throw CalibError(source_ + ": key '" + size_key(calib.format) + "': the calibration is for " +
                     size_str(calib.image_size) + " images but the images are " +
                     size_str(image_size));
  }
  if (!(alpha >= 0 && alpha <= 1) && alpha != -1)
    throw CalibError(source_ + ": --rectify-alpha must be in [0, 1] (or -1, OpenCV's default)");
  if (calib.is_rectified) {
    passthrough_ = true;
    intr_ = calib.rectified;
    intr_.size = image_size;
    R1_ = cv::Mat::eye(3, 3, CV_64F);
    R2_ = R1_.clone();
    return;
  }
  cv::Mat R1 = calib.R1, R2 = calib.R2, P1 = calib.P1, P2 = calib.P2;
  const bool fisheye = calib.model == DistortionModel::kFisheye;
  if (P1.empty()) {
    cv::Mat Q;
    try {
      if (fisheye) {
        cv::fisheye::stereoRectify(calib.K1, calib.D1, calib.K2, calib.D2, image_size, calib.R,
                                   calib.T, R1, R2, P1, P2, Q, cv::CALIB_ZERO_DISPARITY, image_size,
                                   alpha < 0 ? 0.0 : alpha, 1.0);
      } else {
        cv::stereoRectify(calib.K1, calib.D1, calib.K2, calib.D2, image_size, calib.R, calib.T, R1,
                          R2, P1, P2, Q, cv::CALIB_ZERO_DISPARITY, alpha, image_size);
      }
    } catch (const cv::Exception& e) {
      throw CalibError(source_ + ": stereo rectification failed: " + e.err);
    }
  }
  intr_ = intrinsics_from_projections(P1, P2, calib.units_to_m, units_name(calib.units_to_m),
                                      image_size, source_);
  R1_ = R1.clone(), R2_ = R2.clone(), P1_ = P1.clone(), P2_ = P2.clone();
  const cv::Mat P1k = P1(cv::Rect(0, 0, 3, 3)), P2k = P2(cv::Rect(0, 0, 3, 3));
  if (fisheye) {
    cv::fisheye::initUndistortRectifyMap(calib.K1, calib.D1, R1, P1k, image_size, CV_32FC1, map1x_,
                                         map1y_);
    cv::fisheye::initUndistortRectifyMap(calib.K2, calib.D2, R2, P2k, image_size, CV_32FC1, map2x_,
                                         map2y_);
  } else {
    cv::initUndistortRectifyMap(calib.K1, calib.D1, R1, P1k, image_size, CV_32FC1, map1x_, map1y_);
    cv::initUndistortRectifyMap(calib.K2, calib.D2, R2, P2k, image_size, CV_32FC1, map2x_, map2y_);
  }
  // Raw left pixel -> rectified left position (the inverse of map1).
  raw_to_rect_ = raw_to_rectified(calib, true, R1, P1, image_size);
  calib_ = calib;  // the right camera's inverse map is built only by unrectify()
}

void Rectifier::rectify(const cv::Mat& left, const cv::Mat& right, cv::Mat& left_rect,
                        cv::Mat& right_rect) const {
  for (const auto* m : {&left, &right}) {
    if (m->size() != size_) {
      throw CalibError(source_ + ": the images are " + size_str(m->size()) +
                       " but the rectification maps were built for " + size_str(size_) +
                       " (every frame of a sequence must have the same size)");
    }
  }
  if (passthrough_) {
    left_rect = left;
    right_rect = right;
    return;
  }
  cv::remap(left, left_rect, map1x_, map1y_, cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar());
  cv::remap(right, right_rect, map2x_, map2y_, cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar());
}

void Rectifier::unrectify(const cv::Mat& left_rect, const cv::Mat& right_rect, cv::Mat& left_raw,
                          cv::Mat& right_raw) const {
  for (const auto* m : {&left_rect, &right_rect}) {
    if (m->size() != size_) {
      throw CalibError(source_ + ": the rectified images are " + size_str(m->size()) +
                       " but the rig's images are " + size_str(size_));
    }
  }
  if (passthrough_) {
    left_raw = left_rect;
    right_raw = right_rect;
    return;
  }
  cv::remap(left_rect, left_raw, raw_to_rect_, cv::noArray(), cv::INTER_LINEAR, cv::BORDER_CONSTANT,
            cv::Scalar());
  const cv::Mat right_map = raw_to_rectified(calib_, false, R2_, P2_, size_);
  cv::remap(right_rect, right_raw, right_map, cv::noArray(), cv::INTER_LINEAR, cv::BORDER_CONSTANT,
            cv::Scalar());
}

cv::Mat Rectifier::depth_to_raw_left(const cv::Mat& depth_rect) const {
  CV_Assert(depth_rect.type() == CV_32FC1);
  if (passthrough_) return depth_rect.clone();
  const float inf = std::numeric_limits<float>::infinity();
  cv::Mat out(size_, CV_32FC1, cv::Scalar(inf));
  const double fx = intr_.fx, fy = intr_.fy, cx = intr_.cx0, cy = intr_.cy;
  // Third row of R1^T: z_raw = R1^T(2,:) . X_rect = R1(:,2) . X_rect.
  const double r0 = R1_.at<double>(0, 2), r1 = R1_.at<double>(1, 2), r2 = R1_.at<double>(2, 2);
  for (int y = 0; y < size_.height; ++y) {
    for (int x = 0; x < size_.width; ++x) {
      const auto p = raw_to_rect_.at<cv::Vec2f>(y, x);
      const int xi = static_cast<int>(std::lround(p[0])), yi = static_cast<int>(std::lround(p[1]));
      if (xi < 0 || yi < 0 || xi >= depth_rect.cols || yi >= depth_rect.rows) continue;
      const float z = depth_rect.at<float>(yi, xi);
      if (!std::isfinite(z) || z <= 0) continue;
      const double X = (p[0] - cx) / fx * z, Y = (p[1] - cy) / fy * z;
      out.at<float>(y, x) = static_cast<float>(r0 * X + r1 * Y + r2 * z);
    }
  }
  return out;
}

}  // namespace defom::geom
