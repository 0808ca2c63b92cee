// Helpers of the augmentation tests (test_augment*.cpp): textured pairs of known disparity and
// exact image comparisons.
#pragma once

#include <gtest/gtest.h>

#include <cstdint>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "data/augment.h"

namespace defom::data::testing {

// A smooth random texture (CV_32FC3, 20..235), wide enough to shift by `pad` columns.
inline cv::Mat texture(int h, int w, std::uint64_t seed) {
  cv::RNG rng(seed);
  cv::Mat small(h / 10 + 2, w / 10 + 2, CV_32FC3);
  rng.fill(small, cv::RNG::UNIFORM, cv::Scalar::all(20), cv::Scalar::all(235));
  cv::Mat big;
  cv::resize(small, big, cv::Size(w, h), 0, 0, cv::INTER_CUBIC);
  cv::max(big, 0.0, big);
  cv::min(big, 255.0, big);
  return big;
}

// Left/right pair of a fronto-parallel scene with integer disparity d: right(x) = left(x + d),
// i.e. left pixel x is seen at x - d in the right image.
inline StereoSample constant_pair(int h, int w, int d, std::uint64_t seed,
                                  bool with_right = false) {
  cv::Mat wide = texture(h, w + d, seed);
  StereoSample s;
  s.left = wide(cv::Rect(0, 0, w, h)).clone();
  s.right = wide(cv::Rect(d, 0, w, h)).clone();
  s.disp = cv::Mat(h, w, CV_32FC1, cv::Scalar(static_cast<float>(d)));
  s.valid = cv::Mat(h, w, CV_32FC1, cv::Scalar(1.0f));
  if (with_right) s.disp_right = cv::Mat(h, w, CV_32FC1, cv::Scalar(static_cast<float>(d)));
  s.files.left = "mem/left.png";
  s.files.right = "mem/right.png";
  return s;
}

inline bool same(const cv::Mat& a, const cv::Mat& b) {
  if (a.size() != b.size() || a.type() != b.type()) return false;
  if (a.empty()) return true;
  cv::Mat diff;
  cv::compare(a, b, diff, cv::CMP_NE);
  return cv::countNonZero(diff.reshape(1)) == 0;
}

inline void expect_integer_rgb(const cv::Mat& img) {
  ASSERT_EQ(img.type(), CV_32FC3);
  double lo, hi;
  cv::minMaxLoc(img.reshape(1), &lo, &hi);
  EXPECT_GE(lo, 0.0);
  EXPECT_LE(hi, 255.0);
  cv::Mat r;
  img.convertTo(r, CV_8U);
  cv::Mat back;
  r.convertTo(back, CV_32F);
  EXPECT_TRUE(same(back, img)) << "pixel values are not integers";
}

}  // namespace defom::data::testing
