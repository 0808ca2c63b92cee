// Augmentation invariants (src/data/augment.h): geometry stays consistent with the disparity,
// sparse scattering, crop sizes, seeding, flips and swaps, parameters. The photometric steps:
// test_augment_color.cpp.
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

namespace {

AugmentParams geometry_only(int ch, int cw) {
  AugmentParams p;
  p.crop_size = {ch, cw};
  p.photometric = false;
  p.eraser = false;
  return p;
}

float bilinear(const cv::Mat& img, float y, float x, int c) {
  const int x0 = static_cast<int>(std::floor(x)), y0 = static_cast<int>(std::floor(y));
  const float fx = x - x0, fy = y - y0;
  auto at = [&](int yy, int xx) { return img.at<cv::Vec3f>(yy, xx)[c]; };
  return (1 - fy) * ((1 - fx) * at(y0, x0) + fx * at(y0, x0 + 1)) +
         fy * ((1 - fx) * at(y0 + 1, x0) + fx * at(y0 + 1, x0 + 1));
}

// Mean |left(y, x) - right(y + dy, x - disp(y, x) + shift)| over valid pixels that land inside.
double warp_error(const StereoSample& s, int dy, float shift = 0.0f) {
  double sum = 0;
  long n = 0;
  for (int y = 4; y < s.left.rows - 4; ++y)
    for (int x = 0; x < s.left.cols; ++x) {
      if (s.valid.at<float>(y, x) < 0.5f) continue;
      const float xr = x - s.disp.at<float>(y, x) + shift;
      const int yr = y + dy;
      if (xr < 1 || xr > s.right.cols - 2 || yr < 0 || yr >= s.right.rows - 1) continue;
      for (int c = 0; c < 3; ++c)
        sum += std::fabs(s.left.at<cv::Vec3f>(y, x)[c] - bilinear(s.right, yr, xr, c));
      n += 3;
    }
  return n > 0 ? sum / n : 1e9;
}

bool same_sample(const StereoSample& a, const StereoSample& b) {
  return same(a.left, b.left) && same(a.right, b.right) && same(a.disp, b.disp) &&
         same(a.valid, b.valid);
}

}  // namespace

TEST(Augment, RandomHelpersAreSeededAndInRange) {
  Rng a = make_rng(1, 2, 3), b = make_rng(1, 2, 3), c = make_rng(1, 2, 4);
  EXPECT_EQ(a(), b());
  EXPECT_NE(make_rng(1, 2, 3)(), c());
  EXPECT_NE(sample_seed(1, 0, 5), sample_seed(1, 1, 5));
  EXPECT_NE(sample_seed(1, 0, 5), sample_seed(2, 0, 5));
  Rng r(7);
  std::set<std::int64_t> seen;
  for (int i = 0; i < 2000; ++i) {
    const std::int64_t v = randint(r, -2, 3);
    ASSERT_GE(v, -2);
    ASSERT_LT(v, 3);
    seen.insert(v);
    const double u = uniform(r, 0.6, 1.4);
    ASSERT_GE(u, 0.6);
    ASSERT_LT(u, 1.4);
  }
  EXPECT_EQ(seen.size(), 5u);
  EXPECT_EQ(randint(r, 4, 4), 4);
  const std::vector<std::size_t> p = random_permutation(50, r);
  EXPECT_EQ(std::set<std::size_t>(p.begin(), p.end()).size(), 50u);
}

TEST(Augment, DenseOutputHasCropSizeAndTypes) {
  const StereoSample s = constant_pair(200, 400, 10, 1);
  AugmentParams p;
  p.crop_size = {96, 160};
  for (int seed = 0; seed < 10; ++seed) {
    Rng rng = make_rng(42, 0, seed);
    const StereoSample o = augment_sample(s, false, p, rng);
    EXPECT_EQ(o.left.size(), cv::Size(160, 96));
    EXPECT_EQ(o.right.size(), cv::Size(160, 96));
    EXPECT_EQ(o.disp.size(), cv::Size(160, 96));
    EXPECT_EQ(o.valid.size(), cv::Size(160, 96));
    EXPECT_EQ(o.disp.type(), CV_32FC1);
    EXPECT_EQ(o.valid.type(), CV_32FC1);
    expect_integer_rgb(o.left);
    expect_integer_rgb(o.right);
    EXPECT_EQ(o.files.left, "mem/left.png");
  }
}

TEST(Augment, DenseScalingKeepsThePairConsistent) {
  const int d = 12;
  const StereoSample s = constant_pair(200, 400, d, 3);
  for (bool yjitter : {false, true}) {
    AugmentParams p = geometry_only(96, 160);
    p.yjitter = yjitter;
    bool stretched = false;
    for (int seed = 0; seed < 12; ++seed) {
      Rng rng = make_rng(5, 0, seed);
      AugmentTrace t;
      const StereoSample o = DispAugmentor(p)(s, rng, &t);
      ASSERT_TRUE(t.scaled);  // dense_spatial_prob is 1 as in the reference
      // min_scale = max(104/200, 168/400) = 0.52; factors clipped to [min, 2 min].
      EXPECT_GE(t.scale_x, 0.52 - 1e-12);
      EXPECT_LE(t.scale_x, 1.04 + 1e-12);
      EXPECT_GE(t.scale_y, 0.52 - 1e-12);
      EXPECT_LE(t.scale_y, 1.04 + 1e-12);
      if (std::fabs(t.scale_x - t.scale_y) > 1e-6) stretched = true;
      // Disparity multiplied by the x factor only.
      double lo, hi;
      cv::minMaxLoc(o.disp, &lo, &hi);
      EXPECT_NEAR(lo, d * t.scale_x, 1e-3);
      EXPECT_NEAR(hi, d * t.scale_x, 1e-3);
      EXPECT_EQ(cv::countNonZero(o.valid), o.valid.rows * o.valid.cols);
      const int dy = t.crop_y - t.crop_y_right;
      if (!yjitter) {
        EXPECT_EQ(dy, 0);
      }
      EXPECT_LE(std::abs(dy), 2);
      const double err = warp_error(o, dy);
      const double wrong = warp_error(o, dy, 3.0f);
      EXPECT_LT(err, 2.0) << "seed " << seed;
      EXPECT_GT(wrong, 3 * err + 1.0) << "seed " << seed;
    }
    EXPECT_TRUE(stretched);
  }
}

TEST(Augment, SmallImagesAreAlwaysScaledUp) {
  const StereoSample s = constant_pair(60, 100, 4, 9);
  AugmentParams p = geometry_only(64, 128);
  p.dense_spatial_prob = 0.0;
  for (int seed = 0; seed < 5; ++seed) {
    Rng rng = make_rng(1, 0, seed);
    AugmentTrace t;
    const StereoSample o = augment_sample(s, false, p, rng, &t);
    EXPECT_TRUE(t.scaled);
    EXPECT_EQ(o.left.size(), cv::Size(128, 64));
    EXPECT_GE(t.scaled_size.width, 128 + 8);
    EXPECT_GE(t.scaled_size.height, 64 + 8);
  }
}

TEST(Augment, DenseValidIsDisparityBelow512AndDispIsFinite) {
  StereoSample s = constant_pair(120, 200, 6, 2);
  s.disp(cv::Rect(0, 0, 200, 40)).setTo(std::numeric_limits<float>::infinity());
  s.disp(cv::Rect(0, 80, 200, 40)).setTo(900.0f);
  AugmentParams p = geometry_only(64, 96);
  p.yjitter = false;
  p.min_scale = p.max_scale = 0.0;
  Rng rng = make_rng(3, 0, 0);
  const StereoSample o = augment_sample(s, false, p, rng);
  int invalid = 0;
  for (int y = 0; y < o.disp.rows; ++y)
    for (int x = 0; x < o.disp.cols; ++x) {
      const float d = o.disp.at<float>(y, x);
      ASSERT_TRUE(std::isfinite(d));
      const bool v = o.valid.at<float>(y, x) > 0.5f;
      if (v) {
        EXPECT_LT(std::fabs(d), 512.0f);
      }
      if (!v) ++invalid;
      if (d > 0 && d < 512) {
        EXPECT_TRUE(v);
      }
    }
  EXPECT_GT(invalid, 0);
}

TEST(Augment, ResizeSparseDispScattersToNearestPixel) {
  const int h = 40, w = 60;
  cv::Mat disp(h, w, CV_32FC1), valid(h, w, CV_32FC1, cv::Scalar(0));
  cv::RNG rng(11);
  int n_valid = 0;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      disp.at<float>(y, x) = static_cast<float>(1 + x + 100 * y);  // encodes the source
      if (rng.uniform(0.0, 1.0) < 0.3) valid.at<float>(y, x) = 1, ++n_valid;
    }
  for (double f : {1.5, 0.7}) {
    cv::Mat vout;
    const cv::Mat out = resize_sparse_disp(disp, valid, f, f, &vout);
    ASSERT_EQ(out.size(), cv::Size(static_cast<int>(std::nearbyint(w * f)),
                                   static_cast<int>(std::nearbyint(h * f))));
    // Expected targets by the reference rule.
    std::set<std::pair<int, int>> targets;
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        if (valid.at<float>(y, x) < 1) continue;
        const int xx = static_cast<int>(std::nearbyint(x * f)),
                  yy = static_cast<int>(std::nearbyint(y * f));
        if (xx > 0 && xx < out.cols && yy > 0 && yy < out.rows) targets.insert({yy, xx});
      }
    int count = 0;
    for (int y = 0; y < out.rows; ++y)
      for (int x = 0; x < out.cols; ++x) {
        if (vout.at<float>(y, x) < 0.5f) {
          EXPECT_EQ(out.at<float>(y, x), 0.0f);
          continue;
        }
        ++count;
        EXPECT_TRUE(targets.count({y, x}));
        // Decode the source pixel: value = (1 + sx + 100 sy) * f.
        const long src = std::lrint(out.at<float>(y, x) / f) - 1;
        const int sx = static_cast<int>(src % 100), sy = static_cast<int>(src / 100);
        ASSERT_GE(sx, 0);
        ASSERT_LT(sy, h);
        EXPECT_EQ(valid.at<float>(sy, sx), 1.0f) << "an invalid point was scattered";
        EXPECT_EQ(std::nearbyint(sx * f), x);
        EXPECT_EQ(std::nearbyint(sy * f), y);
      }
    EXPECT_EQ(count, static_cast<int>(targets.size()));
    EXPECT_LE(count, n_valid);
    if (f > 1) {
      EXPECT_GT(count, n_valid * 0.85);  // no collisions, only row/col 0 lost
    }
    if (f < 1) {
      EXPECT_GT(count, n_valid * 0.5);
    }
  }
}

TEST(Augment, SparseAugmentorKeepsOnlyScatteredValidPoints) {
  const int d = 8;
  StereoSample s = constant_pair(200, 400, d, 21);
  cv::RNG rng(5);
  const double density = 0.25;
  for (int y = 0; y < s.valid.rows; ++y)
    for (int x = 0; x < s.valid.cols; ++x)
      if (rng.uniform(0.0, 1.0) >= density) {
        s.valid.at<float>(y, x) = 0;
        s.disp.at<float>(y, x) = std::numeric_limits<float>::infinity();
      }
  AugmentParams p = geometry_only(96, 160);
  int scaled = 0;
  for (int seed = 0; seed < 20; ++seed) {
    Rng r = make_rng(9, 0, seed);
    AugmentTrace t;
    const StereoSample o = SparseDispAugmentor(p)(s, r, &t);
    ASSERT_EQ(o.left.size(), cv::Size(160, 96));
    ASSERT_EQ(o.valid.size(), cv::Size(160, 96));
    EXPECT_DOUBLE_EQ(t.scale_x, t.scale_y);  // no stretch for sparse ground truth
    int n = 0;
    for (int y = 0; y < o.disp.rows; ++y)
      for (int x = 0; x < o.disp.cols; ++x) {
        const float v = o.valid.at<float>(y, x), dd = o.disp.at<float>(y, x);
        ASSERT_TRUE(std::isfinite(dd));
        if (v > 0.5f) {
          ++n;
          EXPECT_NEAR(dd, d * t.scale_x, 1e-3);
        } else {
          EXPECT_EQ(dd, 0.0f);
        }
      }
    const double frac = static_cast<double>(n) / (160 * 96);
    const double s2 = t.scale_x * t.scale_y;
    // Upscaling spreads the points (density / s^2); downscaling merges about 1/s^2 sources
    // into each pixel, which is valid when any of them is.
    const double expected = s2 >= 1 ? density / s2 : 1 - std::pow(1 - density, 1 / s2);
    EXPECT_LT(frac, expected * 1.15) << "seed " << seed;
    EXPECT_GT(frac, expected * 0.6) << "seed " << seed;
    if (t.scaled) ++scaled;
    // Geometry: valid pixels still match.
    EXPECT_LT(warp_error(o, 0), 2.0);
  }
  EXPECT_GT(scaled, 10);  // p 0.8
  EXPECT_LT(scaled, 20);
}

TEST(Augment, SameSeedSameSampleDifferentSeedDifferent) {
  const StereoSample s = constant_pair(150, 260, 7, 4, true);
  AugmentParams p;
  p.crop_size = {64, 128};
  p.do_flip = "v";
  for (bool sparse : {false, true}) {
    Rng a = make_rng(1234, 3, 17), b = make_rng(1234, 3, 17), c = make_rng(1234, 3, 18);
    const StereoSample oa = augment_sample(s, sparse, p, a);
    const StereoSample ob = augment_sample(s, sparse, p, b);
    const StereoSample oc = augment_sample(s, sparse, p, c);
    EXPECT_TRUE(same_sample(oa, ob));
    EXPECT_FALSE(same_sample(oa, oc));
  }
  // The input is not modified.
  const StereoSample fresh = constant_pair(150, 260, 7, 4, true);
  EXPECT_TRUE(same_sample(s, fresh));
  EXPECT_TRUE(same(s.disp_right, fresh.disp_right));
}

TEST(Augment, SwapUsesTheMirroredRightViewAndStaysConsistent) {
  // Consistent pair: both views have disparity d.
  const int d = 9;
  StereoSample s = constant_pair(120, 220, d, 6, true);
  AugmentParams p = geometry_only(64, 128);
  int swapped = 0;
  const int trials = 40;
  for (int seed = 0; seed < trials; ++seed) {
    Rng rng = make_rng(77, 0, seed);
    AugmentTrace t;
    const StereoSample o = augment_sample(s, false, p, rng, &t);
    swapped += t.swapped;
    EXPECT_LT(warp_error(o, t.crop_y - t.crop_y_right), 2.0);
  }
  EXPECT_GT(swapped, trials / 5);
  EXPECT_LT(swapped, trials * 4 / 5);

  // The swapped disparity is the right-view one (marker values 5 vs 7).
  s.disp.setTo(5.0f);
  s.disp_right.setTo(7.0f);
  int seen7 = 0, seen5 = 0;
  for (int seed = 0; seed < 20; ++seed) {
    Rng rng = make_rng(78, 0, seed);
    AugmentTrace t;
    const StereoSample o = augment_sample(s, false, p, rng, &t);
    const float expect = static_cast<float>((t.swapped ? 7.0 : 5.0) * t.scale_x);
    EXPECT_NEAR(o.disp.at<float>(10, 10), expect, 1e-3);
    (t.swapped ? seen7 : seen5)++;
  }
  EXPECT_GT(seen7, 0);
  EXPECT_GT(seen5, 0);
  // lr_swap off: never.
  p.lr_swap = false;
  for (int seed = 0; seed < 10; ++seed) {
    Rng rng = make_rng(78, 0, seed);
    AugmentTrace t;
    augment_sample(s, false, p, rng, &t);
    EXPECT_FALSE(t.swapped);
  }
}

TEST(Augment, FlipsKeepDisparityConsistent) {
  const int d = 10;
  const StereoSample with_right = constant_pair(120, 220, d, 8, true);
  const StereoSample without = constant_pair(120, 220, d, 8, false);
  for (const std::string flip : {"v", "h"}) {
    AugmentParams p = geometry_only(64, 128);
    p.do_flip = flip;
    p.lr_swap = false;
    int flipped = 0;
    const int trials = flip == "v" ? 120 : 30;
    for (int seed = 0; seed < trials; ++seed) {
      for (bool sparse : {false, true}) {
        Rng rng = make_rng(31, 0, seed);
        AugmentTrace t;
        const StereoSample o = augment_sample(with_right, sparse, p, rng, &t);
        const bool f = flip == "v" ? t.v_flipped : t.h_flipped;
        if (!sparse) flipped += f;
        if (f) {
          EXPECT_LT(warp_error(o, t.crop_y - t.crop_y_right), 2.0);
        }
      }
      if (flip == "h") {
        // Without a right-view disparity the h-flip cannot keep the ground truth: skipped.
        Rng rng = make_rng(31, 0, seed);
        AugmentTrace t;
        augment_sample(without, false, p, rng, &t);
        EXPECT_FALSE(t.h_flipped);
      }
    }
    if (flip == "v") {
      EXPECT_GT(flipped, 3);  // p 0.1
      EXPECT_LT(flipped, 30);
    } else {
      EXPECT_GT(flipped, 5);  // p 0.5
      EXPECT_LT(flipped, 25);
    }
  }
}

TEST(Augment, VerticalFlipMirrorsRows) {
  // A disparity that varies by row shows the flip.
  StereoSample s = constant_pair(100, 200, 5, 12);
  for (int y = 0; y < s.disp.rows; ++y) s.disp.row(y).setTo(static_cast<float>(1 + y));
  AugmentParams p = geometry_only(50, 100);
  p.do_flip = "v";
  p.yjitter = false;
  p.min_scale = p.max_scale = 0.0;
  int flipped = 0;
  for (int seed = 0; seed < 80; ++seed) {
    Rng rng = make_rng(4, 0, seed);
    AugmentTrace t;
    const StereoSample o = augment_sample(s, false, p, rng, &t);
    const float top = o.disp.at<float>(0, 50), bottom = o.disp.at<float>(49, 50);
    if (t.v_flipped) {
      ++flipped;
      EXPECT_GT(top, bottom);
    } else {
      EXPECT_LT(top, bottom);
    }
  }
  EXPECT_GT(flipped, 0);
}

TEST(Augment, ParamsFromConfigAndValidation) {
  defom::TrainConfig t;
  t.image_size = {256, 512};
  t.spatial_scale = {-0.1, 0.3};
  t.saturation_range = {0.2, 1.2};
  t.img_gamma = {0.8, 1.2};
  t.do_flip = "v";
  t.noyjitter = true;
  const AugmentParams p = AugmentParams::from_config(t);
  EXPECT_EQ(p.crop_size[0], 256);
  EXPECT_EQ(p.crop_size[1], 512);
  EXPECT_DOUBLE_EQ(p.min_scale, -0.1);
  EXPECT_DOUBLE_EQ(p.max_scale, 0.3);
  EXPECT_DOUBLE_EQ(p.saturation_range[0], 0.2);
  EXPECT_EQ(p.gamma.size(), 2u);
  EXPECT_EQ(p.do_flip, "v");
  EXPECT_FALSE(p.yjitter);
  AugmentParams bad;
  bad.do_flip = "hf";
  EXPECT_THROW(bad.validate(), std::invalid_argument);
  bad = AugmentParams();
  bad.gamma = {1.0, 2.0, 3.0};
  EXPECT_THROW(bad.validate(), std::invalid_argument);
  // No ground truth: a DatasetError naming the file.
  StereoSample s = constant_pair(50, 60, 2, 1);
  s.disp = cv::Mat();
  Rng rng(1);
  try {
    augment_sample(s, false, AugmentParams(), rng);
    FAIL() << "expected DatasetError";
  } catch (const DatasetError& e) {
    EXPECT_NE(std::string(e.what()).find("mem/left.png"), std::string::npos);
  }
}
