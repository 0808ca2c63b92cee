#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <limits>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "eval/eval_test_util.h"
#include "test_util.h"
#include "viz/visualize.h"

using namespace defom::viz;

namespace {

using defom::testing::kInf;
using defom::testing::kNaN;
using defom::testing::row;

cv::Vec3b px(const cv::Mat& m, int x, int y = 0) { return m.at<cv::Vec3b>(y, x); }

void expect_near_color(const cv::Vec3b& got, const cv::Vec3b& want, int tol, const char* what) {
  for (int c = 0; c < 3; ++c) {
    EXPECT_NEAR(got[c], want[c], tol) << what << " channel " << c;
  }
}

cv::Vec3b turbo(int idx) {
  cv::Mat v(1, 1, CV_8UC1, cv::Scalar(idx)), c;
  cv::applyColorMap(v, c, cv::COLORMAP_TURBO);
  return c.at<cv::Vec3b>(0, 0);
}

}  // namespace

TEST(Visualize, TurboEndpointsClampingAndInvalidPixels) {
  const cv::Mat d = row({0, 10, 20, -1, 5, kNaN, kInf, 7});
  const cv::Mat valid = row({1, 1, 1, 1, 1, 1, 1, 0});
  const cv::Mat c = colorize_disparity(d, 10.f, valid);
  ASSERT_EQ(c.type(), CV_8UC3);
  ASSERT_EQ(c.size(), d.size());
  EXPECT_EQ(px(c, 0), turbo(0));            // 0 -> first entry
  EXPECT_EQ(px(c, 1), turbo(255));          // max -> last entry
  EXPECT_EQ(px(c, 2), turbo(255));          // above max: clamped
  EXPECT_EQ(px(c, 3), turbo(0));            // negative: clamped
  EXPECT_EQ(px(c, 4), turbo(128));          // round(127.5) = 128
  EXPECT_EQ(px(c, 5), cv::Vec3b(0, 0, 0));  // NaN
  EXPECT_EQ(px(c, 6), cv::Vec3b(0, 0, 0));  // inf
  EXPECT_EQ(px(c, 7), cv::Vec3b(0, 0, 0));  // mask not set
  // Turbo's ends (BGR): dark blue-violet RGB(48, 18, 59) and dark red RGB(122, 4, 3).
  expect_near_color(px(c, 0), cv::Vec3b(59, 18, 48), 2, "turbo(0)");
  expect_near_color(px(c, 1), cv::Vec3b(3, 4, 122), 2, "turbo(255)");
  EXPECT_EQ(colormap_color(0.0), turbo(0));
  EXPECT_EQ(colormap_color(1.0), turbo(255));
  EXPECT_EQ(colormap_color(std::nan("")), turbo(0));
  EXPECT_THROW(colorize_disparity(d, 0.f), std::invalid_argument);
  EXPECT_THROW(colorize_disparity(d, kInf), std::invalid_argument);
}

TEST(Visualize, KittiColorMapEndpoints) {
  const cv::Mat c = colorize_disparity(row({0, 100, 50, kNaN}), 100.f, {}, ColorMap::kKitti);
  EXPECT_EQ(px(c, 0), cv::Vec3b(0, 0, 0));                       // the devkit's map starts black
  for (int k = 0; k < 3; ++k) EXPECT_GE(px(c, 1)[k], 250) << k;  // ... and ends white
  EXPECT_EQ(px(c, 3), cv::Vec3b(0, 0, 0));
  EXPECT_EQ(colormap_color(1.0, ColorMap::kKitti), px(c, 1));
  // 0.5 lies in the devkit's magenta -> green segment [0.413, 0.587).
  const cv::Vec3b mid = px(c, 2);
  EXPECT_EQ(mid, colormap_color(0.5, ColorMap::kKitti));
  EXPECT_GT(mid[1], 0);
}

TEST(Visualize, AutoMaxIs99thPercentileOfValidValues) {
  std::vector<float> v;
  for (int i = 1; i <= 100; ++i) v.push_back(static_cast<float>(i));
  v.push_back(kInf);
  v.push_back(kNaN);
  v.push_back(-5.f);
  v.push_back(0.f);
  const cv::Mat d = row(v);
  EXPECT_FLOAT_EQ(auto_max_disparity(d), 99.f);  // ceil(0.99 * 100) - 1 -> 99
  EXPECT_FLOAT_EQ(auto_max_disparity(d, {}, 100.0), 100.f);
  cv::Mat valid(d.size(), CV_8UC1, cv::Scalar(0));
  valid.at<unsigned char>(0, 9) = 1;  // only the value 10
  EXPECT_FLOAT_EQ(auto_max_disparity(d, valid), 10.f);
  EXPECT_FLOAT_EQ(auto_max_disparity(row({kNaN, 0, -1})), 1.f);
}

TEST(Visualize, KittiLogErrorColors) {
  // BGR of the devkit's first, sixth and last bins.
  EXPECT_EQ(error_color(0.0), cv::Vec3b(149, 54, 49));
  EXPECT_EQ(error_color(0.999), cv::Vec3b(248, 243, 224));
  EXPECT_EQ(error_color(1.0), cv::Vec3b(144, 224, 254));
  EXPECT_EQ(error_color(16.0), cv::Vec3b(38, 0, 165));
  EXPECT_EQ(error_color(std::numeric_limits<double>::infinity()), cv::Vec3b(38, 0, 165));
  EXPECT_EQ(error_color(std::nan("")), cv::Vec3b(38, 0, 165));

  // e = 0; e = 3.5 at gt 10 (n = min(3.5/3, 3.5/0.5) = 1.17); e = 2 (n = 0.67);
  // invalid; e = 6 at gt 200 (n = min(2, 0.6) = 0.6); NaN prediction.
  const cv::Mat gt = row({10, 10, 10, 10, 200, 10});
  const cv::Mat pred = row({10, 13.5f, 12, 10, 206, kNaN});
  const cv::Mat valid = row({1, 1, 1, 0, 1, 1});
  const cv::Mat e = colorize_error(pred, gt, valid);
  EXPECT_EQ(px(e, 0), error_color(0.0));
  EXPECT_EQ(px(e, 1), error_color(1.5));
  EXPECT_EQ(px(e, 2), error_color(0.7));
  EXPECT_EQ(px(e, 3), cv::Vec3b(0, 0, 0));
  EXPECT_EQ(px(e, 4), error_color(0.6));
  EXPECT_EQ(px(e, 5), error_color(100.0));
  // Without the relative term (Middlebury-style, 2 px): e = 6 -> n = 3.
  ErrorMapOptions o;
  o.abs_thresh = 2.0;
  o.rel_thresh = 0.0;
  EXPECT_EQ(px(colorize_error(pred, gt, valid, {}, o), 4), error_color(3.0));
  // Outside the region: half intensity.
  const cv::Mat region = row({0, 1, 1, 1, 1, 1});
  EXPECT_EQ(px(colorize_error(pred, gt, valid, region), 0), cv::Vec3b(74, 27, 24));
  EXPECT_THROW(colorize_error(pred, row({1}), valid), std::invalid_argument);
}

TEST(Visualize, ErrorMapDilationLikeTheDevkit) {
  cv::Mat gt(3, 3, CV_32FC1, cv::Scalar(5.f));
  cv::Mat valid(3, 3, CV_8UC1, cv::Scalar(0));
  valid.at<unsigned char>(1, 1) = 1;
  ErrorMapOptions o;
  const cv::Mat plain = colorize_error(gt, gt, valid, {}, o);
  EXPECT_EQ(cv::countNonZero(plain.reshape(1)), 3);  // one pixel, three channels
  o.dilate = true;
  const cv::Mat dil = colorize_error(gt, gt, valid, {}, o);
  for (int y = 0; y < 3; ++y) {
    for (int x = 0; x < 3; ++x) EXPECT_EQ(px(dil, x, y), error_color(0.0)) << y << "," << x;
  }
}
