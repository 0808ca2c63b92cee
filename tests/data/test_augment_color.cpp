// The photometric steps of the augmentation (src/data/augment_color.cpp): PIL-exact primitives,
// colour-jitter ranges and draws, and the eraser.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <set>
#include <string>
#include <vector>

#include "data/augment.h"
#include "data/augment_test_util.h"
#include "io/config.h"

using namespace defom::data;
using defom::data::testing::constant_pair;
using defom::data::testing::expect_integer_rgb;
using defom::data::testing::same;

TEST(Augment, PhotometricPrimitivesFollowPil) {
  cv::Mat img(4, 4, CV_8UC3);
  cv::randu(img, 0, 256);
  img.at<cv::Vec3b>(0, 0) = cv::Vec3b(255, 0, 0);
  // PIL "L": (255, 0, 0) -> 76.
  EXPECT_EQ(pil_grayscale(img).at<std::uint8_t>(0, 0), 76);
  {
    cv::Mat m = img.clone();
    adjust_brightness(m, 0.0);
    EXPECT_EQ(cv::countNonZero(m.reshape(1)), 0);
    m = img.clone();
    adjust_brightness(m, 1.0);
    EXPECT_TRUE(same(m, img));
    m = img.clone();
    adjust_brightness(m, 0.5);  // truncation: 255 * 0.5 = 127.5 -> 127
    EXPECT_EQ(m.at<cv::Vec3b>(0, 0), cv::Vec3b(127, 0, 0));
  }
  {
    cv::Mat m = img.clone();
    adjust_contrast(m, 0.0);
    const cv::Mat g = pil_grayscale(img);
    const int mean = static_cast<int>(cv::mean(g)[0] + 0.5);
    for (int i = 0; i < 16; ++i) EXPECT_EQ(m.at<cv::Vec3b>(i / 4, i % 4), cv::Vec3b::all(mean));
  }
  {
    cv::Mat m = img.clone();
    adjust_saturation(m, 0.0);
    const cv::Mat g = pil_grayscale(img);
    for (int i = 0; i < 16; ++i)
      EXPECT_EQ(m.at<cv::Vec3b>(i / 4, i % 4), cv::Vec3b::all(g.at<std::uint8_t>(i / 4, i % 4)));
  }
  {
    cv::Mat red(1, 1, CV_8UC3, cv::Scalar(255, 0, 0));
    adjust_hue(red, 0.5);  // half way round: cyan
    const cv::Vec3b c = red.at<cv::Vec3b>(0, 0);
    EXPECT_LT(c[0], 5);
    EXPECT_EQ(c[1], 255);
    EXPECT_GT(c[2], 240);
    cv::Mat m = img.clone();
    adjust_hue(m, 0.0);  // PIL's 8-bit HSV round trip: close to identity
    cv::Mat diff;
    cv::absdiff(m, img, diff);
    double hi;
    cv::minMaxLoc(diff.reshape(1), nullptr, &hi);
    EXPECT_LE(hi, 8.0);
  }
  {
    cv::Mat m = img.clone();
    adjust_gamma(m, 1.0, 1.0);
    EXPECT_TRUE(same(m, img));
    m = img.clone();
    adjust_gamma(m, 2.0, 1.0);
    EXPECT_EQ(m.at<cv::Vec3b>(0, 0)[0], 255);
  }
}

TEST(Augment, ColorJitterStaysInRangeAndDrawsFromTheReferenceRanges) {
  AugmentParams p;
  const ColorJitterRanges dense = dense_jitter_ranges(p);
  const ColorJitterRanges sparse = sparse_jitter_ranges(p);
  EXPECT_DOUBLE_EQ(dense.brightness[0], 0.6);
  EXPECT_DOUBLE_EQ(dense.brightness[1], 1.4);
  EXPECT_DOUBLE_EQ(dense.saturation[0], 0.0);
  EXPECT_DOUBLE_EQ(dense.saturation[1], 1.4);
  EXPECT_DOUBLE_EQ(dense.hue[1], 0.5 / 3.14);
  EXPECT_DOUBLE_EQ(sparse.contrast[0], 0.7);
  EXPECT_DOUBLE_EQ(sparse.saturation[0], 0.7);
  EXPECT_DOUBLE_EQ(sparse.saturation[1], 1.3);
  EXPECT_DOUBLE_EQ(sparse.hue[0], -0.3 / 3.14);
  Rng rng(3);
  cv::Mat img(24, 24, CV_8UC3);
  cv::randu(img, 0, 256);
  std::set<std::array<int, 4>> orders;
  for (int i = 0; i < 200; ++i) {
    ColorJitterRanges r = dense;
    r.gamma = {0.5, 2.0, 0.8, 1.2};
    const ColorJitterDraw d = draw_color_jitter(r, rng);
    orders.insert(d.order);
    ASSERT_GE(d.brightness, 0.6);
    ASSERT_LT(d.brightness, 1.4);
    ASSERT_GE(d.contrast, 0.6);
    ASSERT_LT(d.saturation, 1.4);
    ASSERT_LE(std::fabs(d.hue), 0.5 / 3.14);
    ASSERT_TRUE(d.use_gamma);
    ASSERT_GE(d.gamma, 0.5);
    ASSERT_LT(d.gain, 1.2);
    std::array<int, 4> sorted = d.order;
    std::sort(sorted.begin(), sorted.end());
    ASSERT_EQ(sorted, (std::array<int, 4>{0, 1, 2, 3}));
    cv::Mat a = img.clone(), b = img.clone();
    apply_color_jitter({&a, &b}, d);  // 8-bit: always within 0..255
    EXPECT_TRUE(same(a, b));          // same draw, same input -> same output
  }
  EXPECT_GT(orders.size(), 15u);  // random order of the four adjustments
}

TEST(Augment, SymmetricJitterUsesThePairMean) {
  // Contrast 0 turns both images into the mean gray of the stacked pair.
  cv::Mat a(8, 8, CV_8UC3, cv::Scalar::all(40)), b(8, 8, CV_8UC3, cv::Scalar::all(200));
  ColorJitterDraw d;
  d.order = {1, 0, 2, 3};
  d.contrast = 0.0;
  d.hue = 0.0;
  apply_color_jitter({&a, &b}, d);
  EXPECT_EQ(a.at<cv::Vec3b>(0, 0), cv::Vec3b::all(120));
  EXPECT_EQ(b.at<cv::Vec3b>(0, 0), cv::Vec3b::all(120));
}

TEST(Augment, PhotometricAndEraserProbabilities) {
  // Tiny images: counts over many draws stay cheap.
  const StereoSample s = constant_pair(40, 60, 2, 5);
  AugmentParams p;
  p.crop_size = {16, 24};
  int asym = 0, erased = 0, n = 400;
  for (int seed = 0; seed < n; ++seed) {
    Rng rng = make_rng(8, 0, seed);
    AugmentTrace t;
    const StereoSample o = augment_sample(s, false, p, rng, &t);
    asym += t.asymmetric_color;
    erased += t.erased_rects > 0;
    if (t.erased_rects > 0) {
      EXPECT_GE(t.erased_rects, 1);
      EXPECT_LE(t.erased_rects, 2);
    }
    if (seed < 20) {
      expect_integer_rgb(o.left);
      expect_integer_rgb(o.right);
    }
  }
  EXPECT_NEAR(asym / static_cast<double>(n), 0.2, 0.07);
  EXPECT_NEAR(erased / static_cast<double>(n), 0.5, 0.08);
  // Sparse: symmetric only.
  for (int seed = 0; seed < 50; ++seed) {
    Rng rng = make_rng(8, 0, seed);
    AugmentTrace t;
    augment_sample(s, true, p, rng, &t);
    EXPECT_FALSE(t.asymmetric_color);
  }
}

TEST(Augment, EraserFillsRectanglesWithTheMeanColour) {
  cv::Mat img(200, 300, CV_8UC3);
  cv::randu(img, 0, 256);
  const cv::Scalar m = cv::mean(img);
  const cv::Vec3b fill(static_cast<std::uint8_t>(m[0]), static_cast<std::uint8_t>(m[1]),
                       static_cast<std::uint8_t>(m[2]));
  int applied = 0;
  for (int seed = 0; seed < 40; ++seed) {
    cv::Mat r = img.clone();
    Rng rng = make_rng(2, 1, seed);
    const int n = eraser_transform(r, rng);
    ASSERT_GE(n, 0);
    ASSERT_LE(n, 2);
    cv::Mat diff;
    cv::compare(r.reshape(1), img.reshape(1), diff, cv::CMP_NE);
    if (n == 0) {
      EXPECT_EQ(cv::countNonZero(diff), 0);
      continue;
    }
    ++applied;
    int changed = 0;
    for (int y = 0; y < r.rows; ++y)
      for (int x = 0; x < r.cols; ++x)
        if (r.at<cv::Vec3b>(y, x) != img.at<cv::Vec3b>(y, x)) {
          ++changed;
          ASSERT_EQ(r.at<cv::Vec3b>(y, x), fill);
        }
    EXPECT_GT(changed, 0);
    EXPECT_LE(changed, 2 * 99 * 99);
  }
  EXPECT_GT(applied, 10);
  EXPECT_LT(applied, 30);
}
