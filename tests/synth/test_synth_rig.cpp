// defom_synth --rig (synth/synth.h write_synthetic_rig): the TEST pairs as the raw images of a
// calibrated camera. Rectifying them with their rig.yml (what defom_infer --calib does) gives the
// rendered pairs back, and the depth files are fx * B / d of the rectified ground truth.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <opencv2/imgproc.hpp>

#include "data/datasets_test_util.h"
#include "geometry/calib.h"
#include "geometry/rectify.h"
#include "io/formats.h"
#include "synth/synth.h"
#include "synth_util.h"

namespace defom::synth {
namespace {

using data::testing::TempTree;

// Mean absolute difference over the pixels where `mask` is set (CV_8U), all channels.
double mean_abs_diff(const cv::Mat& a, const cv::Mat& b, const cv::Mat& mask) {
  cv::Mat d;
  cv::absdiff(a, b, d);
  return cv::mean(d, mask)[0] / 3 + cv::mean(d, mask)[1] / 3 + cv::mean(d, mask)[2] / 3;
}

}  // namespace

TEST(SynthRig, RawPairsRectifyBackToTheRenderedPairs) {
  for (const char* layout : {"sceneflow", "list"}) {
    SCOPED_TRACE(layout);
    TempTree t;
    SynthOptions o = defom::testing::small_synth(t.path("S"), 3, 2, 24, layout);
    o.height = 96;
    o.width = 160;
    o.seed = 3;
    o.rig = true;
    const SynthReport r = generate_synthetic(o);
    EXPECT_EQ(r.files, 5u * (o.layout == "list" ? 3u : 6u) + 1u + 2u * 4u);

    const geom::StereoCalibration c = geom::load_calibration(t.path("S/rig/rig.yml"));
    ASSERT_FALSE(c.is_rectified);  // a raw rig: defom_infer rectifies it
    EXPECT_EQ(c.image_size, cv::Size(o.width, o.height));
    const geom::Rectifier rect(c, c.image_size, 0.0);
    const auto& in = rect.intrinsics();
    EXPECT_NEAR(in.baseline_m, 0.12, 0.001);

    std::vector<SynthPair> test;
    for (const SynthPair& p : synthetic_layout(o))
      if (p.part == SynthPart::ThingsTest) test.push_back(p);
    ASSERT_EQ(test.size(), 2u);
    for (int k = 0; k < 2; ++k) {
      const std::string n = "00000" + std::to_string(k);
      const std::string rendered_left = o.layout == "list"
                                            ? t.path("S/test/left/" + n + ".png")
                                            : t.path("S/" + test[k].image("final", "left"));
      const cv::Mat want = io::read_image_rgb(rendered_left);
      const cv::Mat raw_l = io::read_image_rgb(t.path("S/rig/raw/left/" + n + ".png"));
      const cv::Mat raw_r = io::read_image_rgb(t.path("S/rig/raw/right/" + n + ".png"));
      cv::Mat got_l, got_r;
      rect.rectify(raw_l, raw_r, got_l, got_r);
      // The inner 80 % of the view (the raw image's distorted border does not reach the edges).
      cv::Mat inner(want.size(), CV_8U, cv::Scalar(0));
      inner(cv::Rect(o.width / 10, o.height / 10, o.width * 8 / 10, o.height * 8 / 10)) = 255;
      // Two bilinear resamplings and 8-bit rounding apart, against a raw image that is not the
      // rendered one (the distortion and the rotation moved it). The scale of a
      // misregistration: the rendered view against itself moved by one pixel.
      cv::Mat shifted;
      const cv::Mat move = (cv::Mat_<double>(2, 3) << 1, 0, 1, 0, 1, 0);
      cv::warpAffine(want, shifted, move, want.size());
      const double back = mean_abs_diff(got_l, want, inner);
      const double moved = mean_abs_diff(raw_l, want, inner);
      const double one_px = mean_abs_diff(shifted, want, inner);
      // Measured: round trip 1.3 and 2.4 against 4.6 and 8.8 for one pixel (the resamplings
      // blur); the raw views lie 2.0 of that away.
      EXPECT_LT(back, 0.5 * one_px)
          << "round trip " << back << ", raw vs rendered " << moved << ", 1 px " << one_px;
      EXPECT_GT(moved, one_px);
      const std::string rendered_right = o.layout == "list"
                                             ? t.path("S/test/right/" + n + ".png")
                                             : t.path("S/" + test[k].image("final", "right"));
      const cv::Mat want_r = io::read_image_rgb(rendered_right);
      EXPECT_LT(mean_abs_diff(got_r, want_r, inner), 0.5 * one_px);

      const cv::Mat d = io::read_pfm(t.path("S/rig/disparity/" + n + ".pfm"));
      const cv::Mat z = io::read_pfm(t.path("S/rig/depth/" + n + ".pfm"));
      ASSERT_EQ(z.size(), d.size());
      for (int i = 0; i < static_cast<int>(d.total()); i += 37) {
        const double want_z = in.fx * in.baseline_m / d.at<float>(i);
        EXPECT_NEAR(z.at<float>(i), want_z, 1e-5 * want_z);
      }
    }
  }
}

}  // namespace defom::synth
