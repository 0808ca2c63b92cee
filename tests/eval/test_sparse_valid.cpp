// Valid pixels of sparse PFM ground truth (ETH3D, Middlebury) as the reference counts them:
// its StereoDataset's `valid = disp < 1024` (the readers give no mask), then the evaluator's
// own bounds (ETH3D gt < 1024, Middlebury gt < 1000). Zero and negative disparities are valid;
// real benchmark files hold none, a user's own ground truth can.
#include <gtest/gtest.h>

#include <limits>
#include <opencv2/core.hpp>
#include <string>

#include "data/datasets.h"
#include "data/datasets_test_util.h"
#include "eval/metrics.h"

namespace {

using defom::data::testing::kH;
using defom::data::testing::known_disp;
using defom::data::testing::kW;
using defom::data::testing::TempTree;

constexpr float kInf = std::numeric_limits<float>::infinity();

struct Probe {
  int y, x;
  float value;
  bool eth3d, middlebury;  // valid for the evaluation of each
};

// Zeros, negatives, the bounds of both evaluators, and non-finite values.
const Probe kProbes[] = {
    {1, 1, 0.0f, true, true},
    {1, 2, -0.25f, true, true},
    {1, 3, -40.0f, true, true},
    {2, 1, 999.5f, true, true},
    {2, 2, 1000.0f, true, false},
    {2, 3, 1023.5f, true, false},
    {3, 1, 1024.0f, false, false},
    {3, 2, 5000.0f, false, false},
    {3, 3, kInf, false, false},
    {4, 1, -kInf, false, false},
    {4, 2, std::numeric_limits<float>::quiet_NaN(), false, false},
};

cv::Mat probe_disp() {
  cv::Mat d = known_disp();
  for (const auto& p : kProbes) d.at<float>(p.y, p.x) = p.value;
  return d;
}

void expect_probes(const cv::Mat& mask, bool eth3d, int valid_elsewhere) {
  ASSERT_EQ(mask.type(), CV_8UC1);
  int n_valid = 0;
  for (const auto& p : kProbes) {
    const bool want = eth3d ? p.eth3d : p.middlebury;
    EXPECT_EQ(mask.at<unsigned char>(p.y, p.x) != 0, want)
        << (eth3d ? "ETH3D" : "Middlebury") << " gt " << p.value;
    n_valid += want;
  }
  EXPECT_EQ(cv::countNonZero(mask), n_valid + valid_elsewhere);
}

}  // namespace

TEST(SparseValid, Eth3dZerosAndNegativesAreValidAsInTheReference) {
  TempTree t;
  const std::string scene = "ETH3D/two_view_training/delivery_area_1l/";
  t.image(scene + "im0.png", 1);
  t.image(scene + "im1.png", 2);
  t.pfm("ETH3D/two_view_training_gt/delivery_area_1l/disp0GT.pfm", probe_disp());
  auto ds = defom::data::make_eth3d(t.path("ETH3D"));
  ASSERT_EQ(ds->size(), 1u);
  const auto s = ds->load(0);
  const cv::Mat mask = defom::eval::valid_mask(s.disp, s.valid, defom::eval::eth3d_protocol());
  expect_probes(mask, true, kW * kH - static_cast<int>(std::size(kProbes)));
}

TEST(SparseValid, MiddEval3ZerosAndNegativesAreValidAsInTheReference) {
  TempTree t;
  const std::string dir = "Middlebury/MiddEval3/trainingH/Adirondack/";
  t.image(dir + "im0.png", 1);
  t.image(dir + "im1.png", 2);
  t.pfm(dir + "disp0GT.pfm", probe_disp());
  cv::Mat nocc(kH, kW, CV_8UC1, cv::Scalar(255));
  nocc.row(kH - 1).setTo(128);  // occluded: valid in evaluation, not in training
  t.png8(dir + "mask0nocc.png", nocc);
  const int rest = kW * kH - static_cast<int>(std::size(kProbes));

  // Evaluation listing: every pixel the bounds admit, occluded ones included.
  auto eval_ds = defom::data::make_middlebury_eval3(t.path("Middlebury"), "H",
                                                    defom::data::Split::Train, false, true);
  ASSERT_EQ(eval_ds->size(), 1u);
  auto s = eval_ds->load(0);
  const auto protocol = defom::eval::middlebury_protocol('H');
  expect_probes(defom::eval::valid_mask(s.disp, s.valid, protocol), false, rest);

  // Training listing: the same rule within mask0nocc == 255 (before the loss's own bound).
  auto train_ds = defom::data::make_middlebury_eval3(t.path("Middlebury"), "H");
  s = train_ds->load(0);
  cv::Mat train_valid;
  s.valid.convertTo(train_valid, CV_8UC1, 255.0);
  for (const auto& p : kProbes) {
    const bool want = std::isfinite(p.value) && p.value < 1024.0f;
    EXPECT_EQ(train_valid.at<unsigned char>(p.y, p.x) != 0, want) << "training gt " << p.value;
  }
  EXPECT_EQ(cv::countNonZero(train_valid.row(kH - 1)), 0);
}
