// Left-right consistency on disparities of a known occluding scene, the mirrored-pair
// bookkeeping, and the sparsification curve.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "geometry/confidence.h"

using namespace defom::geom;

namespace {

// One row repeated: background at disparity 5, a box at disparity 15 over left x in [40, 60)
// (right x in [25, 45)). Background left pixels x in [30, 40) see, in the right view, the box:
// they are occluded. Left x < 5 match outside the right image.
void occluding_scene(cv::Mat& dl, cv::Mat& dr) {
  dl.create(4, 100, CV_32FC1);
  dr.create(4, 100, CV_32FC1);
  for (int y = 0; y < 4; ++y) {
    for (int x = 0; x < 100; ++x) {
      dl.at<float>(y, x) = x >= 40 && x < 60 ? 15.f : 5.f;
      dr.at<float>(y, x) = x >= 25 && x < 45 ? 15.f : 5.f;
    }
  }
}

}  // namespace

TEST(LRConsistency, FlagsOcclusionsAndOutOfViewOnly) {
  cv::Mat dl, dr;
  occluding_scene(dl, dr);
  const auto c = lr_consistency(dl, dr, 1.0);
  for (int x = 0; x < 100; ++x) {
    const bool occluded = (x >= 30 && x < 40) || x < 5;
    EXPECT_EQ(c.occlusion.at<uint8_t>(2, x) != 0, occluded) << "x " << x;
    if (x >= 30 && x < 40) {
      EXPECT_NEAR(c.difference.at<float>(2, x), 10.0f, 1e-5) << x;
    }
    if (!occluded) {
      EXPECT_FLOAT_EQ(c.confidence.at<float>(2, x), 1.0f) << x;
    }
    if (x < 5) {
      EXPECT_EQ(c.confidence.at<float>(2, x), 0.0f);
    }
  }
  // A sub-pixel disparity error below tau passes, above fails; the confidence falls with it.
  cv::Mat dl2 = dl + 0.6f;
  const auto c2 = lr_consistency(dl2, dr, 1.0);
  EXPECT_EQ(c2.occlusion.at<uint8_t>(1, 80), 0);
  EXPECT_NEAR(c2.confidence.at<float>(1, 80), std::exp(-0.6f), 1e-6);
  const auto c3 = lr_consistency(dl2, dr, 0.5);
  EXPECT_NE(c3.occlusion.at<uint8_t>(1, 80), 0);
}

TEST(LRConsistency, MirroredPairGivesTheRightViewDisparity) {
  // A matcher that is exact on this scene returns, for the mirrored swapped pair, the right
  // view's disparity mirrored: flipping it back must give dR. Simulate it: the "left" of the
  // mirrored pair is flip(right), whose disparity is flip(dR).
  cv::Mat dl, dr, mirrored;
  occluding_scene(dl, dr);
  cv::flip(dr, mirrored, 1);
  EXPECT_EQ(cv::norm(right_disparity_from_mirrored(mirrored), dr, cv::NORM_INF), 0.0);
  cv::Mat l(2, 3, CV_32FC1), r(2, 3, CV_32FC1), lm, rm;
  cv::randu(l, 0, 1);
  cv::randu(r, 0, 1);
  mirror_swap(l, r, lm, rm);
  EXPECT_FLOAT_EQ(lm.at<float>(0, 0), r.at<float>(0, 2));
  EXPECT_FLOAT_EQ(rm.at<float>(1, 2), l.at<float>(1, 0));
}

TEST(Sparsification, ExactSmallCase) {
  cv::Mat e = (cv::Mat_<float>(1, 5) << 1, 2, 3, 4, 100);
  cv::Mat conf = (cv::Mat_<float>(1, 5) << 0.4f, 0.3f, 0.2f, 0.1f, 0.9f);
  cv::Mat valid = (cv::Mat_<uint8_t>(1, 5) << 1, 1, 1, 1, 0);
  const std::vector<double> f = {0.25, 0.5, 1.0};
  const auto c = sparsification_curve(e, conf, valid, f);
  ASSERT_EQ(c.size(), 3u);
  EXPECT_DOUBLE_EQ(c[0], 1.0);
  EXPECT_DOUBLE_EQ(c[1], 1.5);
  EXPECT_DOUBLE_EQ(c[2], 2.5);
  const auto o = sparsification_oracle(e, valid, f);
  EXPECT_DOUBLE_EQ(o[0], 1.0);
  EXPECT_DOUBLE_EQ(sparsification_area(c, f), 0.5 * (1 + 1.5) * 0.25 + 0.5 * (1.5 + 2.5) * 0.5);
}

TEST(Sparsification, InformativeConfidenceBeatsRandom) {
  std::mt19937 rng(3);
  std::exponential_distribution<float> err(1.0f);
  std::normal_distribution<float> noise(0.f, 0.5f);
  std::uniform_real_distribution<float> uni(0.f, 1.f);
  cv::Mat e(50, 50, CV_32FC1), good(50, 50, CV_32FC1), rnd(50, 50, CV_32FC1);
  for (int i = 0; i < 2500; ++i) {
    e.at<float>(i) = err(rng);
    good.at<float>(i) = std::exp(-(e.at<float>(i) + noise(rng)));
    rnd.at<float>(i) = uni(rng);
  }
  const auto f = default_fractions();
  const auto cg = sparsification_curve(e, good, {}, f);
  const auto cr = sparsification_curve(e, rnd, {}, f);
  const auto co = sparsification_oracle(e, {}, f);
  for (size_t i = 1; i < f.size(); ++i) EXPECT_GT(cg[i], cg[i - 1]);
  EXPECT_DOUBLE_EQ(cg.back(), cr.back());  // all pixels: the same mean
  const double ag = sparsification_area(cg, f), ar = sparsification_area(cr, f),
               ao = sparsification_area(co, f);
  EXPECT_LT(ao, ag);
  EXPECT_LT(ag, 0.8 * ar);
  EXPECT_NEAR(ar, 0.9 * cr.back(), 0.1 * ar);
}
