// --dav2-affine: the least-squares scale/shift alignment and the EPE/STD of the aligned DAv2
// depth (synthetic maps with known answers), and one run through a filled ViT-S DAv2 model.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <filesystem>
#include <limits>
#include <memory>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <sstream>
#include <string>

#include "data/datasets_test_util.h"
#include "eval/dav2_affine.h"
#include "infer/predictor.h"
#include "io/checkpoint.h"
#include "io/formats.h"
#include "models/dpt.h"
#include "models/fill.h"
#include "models/ops.h"
#include "models/padder.h"
#include "models/runtime.h"
#include "models/weights.h"

namespace fs = std::filesystem;
using defom::Config;
using defom::ModelConfig;
using defom::data::testing::TempTree;
using namespace defom::eval;
namespace infer = defom::infer;

namespace {

constexpr float kInf = std::numeric_limits<float>::infinity();
constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

cv::Mat random_map(int h, int w, float lo, float hi, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(lo, hi);
  cv::Mat m(h, w, CV_32FC1);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) m.at<float>(y, x) = u(rng);
  return m;
}

// Independent reference: normal equations from raw sums (long double, Cramer's rule).
struct Expected {
  double scale, shift, epe, std_ratio;
  std::int64_t n;
};
Expected expected(const cv::Mat& x, const cv::Mat& gt, const cv::Mat& valid01) {
  long double n = 0, sx = 0, sy = 0, sxx = 0, sxy = 0;
  for (int r = 0; r < x.rows; ++r)
    for (int c = 0; c < x.cols; ++c) {
      if (valid01.at<float>(r, c) < 0.5f) continue;
      const long double a = x.at<float>(r, c), b = gt.at<float>(r, c);
      n += 1;
      sx += a;
      sy += b;
      sxx += a * a;
      sxy += a * b;
    }
  const long double det = n * sxx - sx * sx;
  Expected e;
  e.n = static_cast<std::int64_t>(n);
  e.scale = static_cast<double>((n * sxy - sx * sy) / det);
  e.shift = static_cast<double>((sxx * sy - sx * sxy) / det);
  double se = 0, sr = 0, srr = 0;
  for (int r = 0; r < x.rows; ++r)
    for (int c = 0; c < x.cols; ++c) {
      if (valid01.at<float>(r, c) < 0.5f) continue;
      const double a = e.scale * x.at<float>(r, c) + e.shift;
      const double g = gt.at<float>(r, c);
      se += std::fabs(a - g);
      const double ratio = g / (a > 0.05 ? a : 0.05);
      sr += ratio;
      srr += ratio * ratio;
    }
  e.epe = se / e.n;
  const double mean = sr / e.n;
  e.std_ratio = std::sqrt(std::max(0.0, srr / e.n - mean * mean));
  return e;
}

}  // namespace

TEST(Dav2Affine, ExactAffineRelationIsRecovered) {
  const cv::Mat x = random_map(48, 80, 0.1f, 1.0f, 1);
  cv::Mat gt(x.size(), CV_32FC1), valid(x.size(), CV_32FC1);
  for (int r = 0; r < x.rows; ++r)
    for (int c = 0; c < x.cols; ++c) {
      const bool ok = (r * 7 + c) % 5 != 0;
      valid.at<float>(r, c) = ok ? 1.0f : 0.0f;
      // Invalid pixels hold garbage that must not enter the fit.
      gt.at<float>(r, c) = ok ? 37.5f * x.at<float>(r, c) + 4.25f : ((r + c) % 2 ? 1e6f : kNaN);
    }
  const auto fit = fit_scale_shift(x, gt, valid);
  ASSERT_TRUE(fit);
  EXPECT_NEAR(fit->scale, 37.5, 1e-4);
  EXPECT_NEAR(fit->shift, 4.25, 1e-4);
  EXPECT_FALSE(fit->degenerate);
  const auto r = evaluate_dav2_image(x, gt, valid, eth3d_protocol(), "exact");
  ASSERT_TRUE(r.ok());
  EXPECT_LT(r.epe, 1e-5);
  EXPECT_LT(r.std_ratio, 1e-6);  // gt >= 4.25 > 0.05 everywhere: ratio 1
  EXPECT_NEAR(r.mean_ratio, 1.0, 1e-6);
  EXPECT_EQ(r.pixels, cv::countNonZero(valid));
  // An inverse-depth map off by any affine map gives the same result (up to the float
  // rounding of x2: 3 +- 2.4e-7, times 3750).
  cv::Mat x2 = x * 0.01 + 3.0;
  const auto r2 = evaluate_dav2_image(x2, gt, valid, eth3d_protocol(), "exact2");
  EXPECT_NEAR(r2.fit.scale, 3750.0, 0.1);
  EXPECT_LT(r2.epe, 1e-3);
}

TEST(Dav2Affine, NoisyMapsMatchNormalEquations) {
  const cv::Mat x = random_map(40, 60, 0.0f, 2.0f, 2);
  const cv::Mat noise = random_map(40, 60, -3.0f, 3.0f, 3);
  cv::Mat gt = x * 20.0 - 1.0 + noise;  // includes values below the 0.05 ratio floor
  cv::Mat valid(x.size(), CV_32FC1, cv::Scalar(1.0f));
  for (int c = 0; c < x.cols; c += 3) valid.at<float>(7, c) = 0.0f;
  // KITTI's rule additionally drops gt <= 0: apply it on our side.
  for (int r = 0; r < x.rows; ++r)
    for (int c = 0; c < x.cols; ++c)
      if (!(gt.at<float>(r, c) > 0.0f)) valid.at<float>(r, c) = 0.0f;
  const Expected e = expected(x, gt, valid);
  const auto r = evaluate_dav2_image(x, gt, valid, kitti_protocol("2015"), "noisy");
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r.pixels, e.n);
  EXPECT_NEAR(r.fit.scale, e.scale, 1e-6 * std::fabs(e.scale));
  EXPECT_NEAR(r.fit.shift, e.shift, 1e-5);
  EXPECT_NEAR(r.epe, e.epe, 1e-6);
  EXPECT_NEAR(r.std_ratio, e.std_ratio, 1e-6);
  EXPECT_GT(r.std_ratio, 0.01);
  // The least-squares optimum: any perturbation increases the squared error.
  const auto sse = [&](double s, double t) {
    double acc = 0;
    for (int rr = 0; rr < x.rows; ++rr)
      for (int c = 0; c < x.cols; ++c)
        if (valid.at<float>(rr, c) >= 0.5f) {
          const double d = s * x.at<float>(rr, c) + t - gt.at<float>(rr, c);
          acc += d * d;
        }
    return acc;
  };
  const double best = sse(r.fit.scale, r.fit.shift);
  for (double ds : {-1e-3, 1e-3})
    for (double dt : {-1e-3, 0.0, 1e-3}) EXPECT_GT(sse(r.fit.scale + ds, r.fit.shift + dt), best);
  // The aligned map is scale * x + shift.
  cv::Mat aligned;
  evaluate_dav2_image(x, gt, valid, kitti_protocol("2015"), "noisy", &aligned);
  EXPECT_NEAR(aligned.at<float>(3, 4), r.fit.scale * x.at<float>(3, 4) + r.fit.shift, 1e-4);
}

TEST(Dav2Affine, RatioFloorAndDegenerateCases) {
  // Aligned values below 0.05 use the floor: x = 0/1, gt = 0.01 / 1.0 -> aligned = gt exactly,
  // ratios 0.01/0.05 = 0.2 and 1.
  cv::Mat x = (cv::Mat_<float>(1, 4) << 0, 1, 0, 1);
  cv::Mat gt = (cv::Mat_<float>(1, 4) << 0.01f, 1.0f, 0.01f, 1.0f);
  const auto r = evaluate_dav2_image(x, gt, {}, eth3d_protocol());
  ASSERT_TRUE(r.ok());
  EXPECT_NEAR(r.epe, 0.0, 1e-7);
  EXPECT_NEAR(r.mean_ratio, 0.6, 1e-6);
  EXPECT_NEAR(r.std_ratio, 0.4, 1e-6);  // population std of {0.2, 1, 0.2, 1}
  // Constant depth: scale 0, shift = mean(gt).
  cv::Mat c(2, 3, CV_32FC1, cv::Scalar(0.7f));
  cv::Mat g = (cv::Mat_<float>(2, 3) << 1, 2, 3, 4, 5, 6);
  const auto fit = fit_scale_shift(c, g);
  ASSERT_TRUE(fit);
  EXPECT_TRUE(fit->degenerate);
  EXPECT_EQ(fit->scale, 0.0);
  EXPECT_NEAR(fit->shift, 3.5, 1e-12);
  // No valid pixels; a non-finite depth at a valid pixel.
  cv::Mat all_inf(2, 3, CV_32FC1, cv::Scalar(kInf));
  EXPECT_EQ(evaluate_dav2_image(c, all_inf, {}, eth3d_protocol()).status,
            RegionStatus::kNoValidPixels);
  cv::Mat bad = c.clone();
  bad.at<float>(1, 1) = kNaN;
  EXPECT_EQ(evaluate_dav2_image(bad, g, {}, eth3d_protocol()).status,
            RegionStatus::kNonFinitePrediction);
  EXPECT_FALSE(fit_scale_shift(c, all_inf).has_value());
  EXPECT_THROW(evaluate_dav2_image(c, cv::Mat(3, 2, CV_32FC1, cv::Scalar(1)), {}, eth3d_protocol()),
               std::invalid_argument);

  // Dataset means skip the n/a images.
  Dav2Accumulator acc(eth3d_protocol());
  acc.add(r);
  acc.add(evaluate_dav2_image(c, all_inf, {}, eth3d_protocol()));
  Dav2ImageResult r3 = r;
  r3.epe = 1.0;
  r3.std_ratio = 0.2;
  acc.add(r3);
  const auto s = acc.summary();
  EXPECT_EQ(s.images, 3);
  EXPECT_EQ(s.images_used, 2);
  EXPECT_EQ(s.images_skipped, 1);
  EXPECT_NEAR(*s.epe, 0.5, 1e-7);
  EXPECT_NEAR(*s.std_ratio, 0.3, 1e-6);
  const std::string table = dav2_markdown_table({s});
  EXPECT_NE(table.find("| dataset | images | skipped | EPE | STD |"), std::string::npos) << table;
  EXPECT_NE(table.find("| ETH3D | 2 | 1 | 0.500 | 0.3000 |"), std::string::npos) << table;
  EXPECT_EQ(acc.to_json()["per_image"].size(), 3u);
}

// ---- through the model -------------------------------------------------------------------

namespace {

ModelConfig vits_dav2() {
  ModelConfig c;  // full DEFOM ViT-S: depth_head present
  return c;
}

cv::Mat textured_bgr(int h, int w, int seed, int shift) {
  cv::Mat m(h, w, CV_8UC3);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const int xs = x + shift;
      m.at<cv::Vec3b>(y, x) = cv::Vec3b(static_cast<uchar>((xs * 9 + y * 4 + seed * 40) % 256),
                                        static_cast<uchar>((xs * xs + y * 7 + seed) % 256),
                                        static_cast<uchar>((y * y * 3 + xs * 2) % 256));
    }
  return m;
}

cv::Mat textured_rgb_float(int h, int w, int seed, int shift) {
  cv::Mat f;
  textured_bgr(h, w, seed, shift).convertTo(f, CV_32FC3);
  return f;
}

class Dav2Model : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    infer::PredictorOptions o;
    o.fill_deterministic = true;
    predictor_ = std::make_unique<Dav2DepthPredictor>(vits_dav2(), o);
  }
  static void TearDownTestSuite() { predictor_.reset(); }
  static std::unique_ptr<Dav2DepthPredictor> predictor_;
};
std::unique_ptr<Dav2DepthPredictor> Dav2Model::predictor_;

}  // namespace

TEST_F(Dav2Model, DepthIsTheFullModelsIdepthUpsampled) {
  // 61x94 is padded to 64x96; the DAv2 depth comes at 16x24 and is brought back to 61x94.
  const int h = 61, w = 94;
  TempTree t;
  ASSERT_TRUE(cv::imwrite(t.prepare("l.png"), textured_bgr(h, w, 1, 0)));
  ASSERT_TRUE(cv::imwrite(t.prepare("r.png"), textured_bgr(h, w, 1, 2)));
  const cv::Mat left = defom::io::read_image_rgb(t.path("l.png"));
  const cv::Mat right = defom::io::read_image_rgb(t.path("r.png"));
  const cv::Mat d = predictor_->predict(left, right);
  ASSERT_EQ(d.size(), cv::Size(w, h));
  ASSERT_TRUE(cv::checkRange(d));
  double mn = 0, mx = 0;
  cv::minMaxLoc(d, &mn, &mx);
  EXPECT_LT(mn, mx) << "a constant depth map";
  // Only DINOv2 + depth_head were built.
  EXPECT_FALSE(predictor_->model()->defomencoder->depth_anything->depth_feat);
  EXPECT_EQ(predictor_->weights(), "fill-deterministic");

  // The same idepth as inside the full filled DEFOM-Stereo forward.
  defom::models::DEFOMStereo full(vits_dav2());
  defom::models::fill_deterministic(*full);
  full->eval();
  torch::InferenceMode guard;
  defom::models::InputPadder padder(h, w, 32);
  const auto lt = padder.pad(infer::image_to_tensor(left)),
             rt = padder.pad(infer::image_to_tensor(right));
  defom::models::Trace trace;
  full->forward(lt, rt, /*iters=*/1, /*scale_iters=*/0, /*test_mode=*/true, &trace);
  ASSERT_TRUE(trace.count("dav2.idepth"));
  const auto idepth = trace.at("dav2.idepth");
  EXPECT_EQ(idepth.size(2), 16);
  EXPECT_EQ(idepth.size(3), 24);
  const auto want = padder.unpad(defom::models::resize_bilinear_ac(idepth, 64, 96));
  const cv::Mat w_mat = infer::tensor_to_mat(want);
  EXPECT_LE(cv::norm(w_mat, d, cv::NORM_INF), 1e-4 * (1.0 + std::fabs(mx)));
}

TEST_F(Dav2Model, RunOnTinyDatasetsMatchesIndependentFit) {
  TempTree t;
  // ETH3D (two scenes) and KITTI 2015 (one frame), ground truth an affine map of a pattern.
  const std::vector<std::string> scenes = {"sceneA", "sceneB"};
  std::vector<cv::Mat> gts;
  int seed = 3;
  for (const auto& s : scenes) {
    ASSERT_TRUE(cv::imwrite(t.prepare("ETH3D/two_view_training/" + s + "/im0.png"),
                            textured_bgr(64, 96, seed, 0)));
    ASSERT_TRUE(cv::imwrite(t.prepare("ETH3D/two_view_training/" + s + "/im1.png"),
                            textured_bgr(64, 96, seed, 2)));
    cv::Mat gt = random_map(64, 96, 1.0f, 40.0f, seed);
    gt.at<float>(0, 0) = kInf;
    gt.at<float>(1, 0) = 5000.0f;  // >= 1024: invalid
    t.pfm("ETH3D/two_view_training_gt/" + s + "/disp0GT.pfm", gt);
    gts.push_back(gt);
    ++seed;
  }
  ASSERT_TRUE(
      cv::imwrite(t.prepare("KITTI15/training/image_2/000000_10.png"), textured_bgr(64, 96, 9, 0)));
  ASSERT_TRUE(
      cv::imwrite(t.prepare("KITTI15/training/image_3/000000_10.png"), textured_bgr(64, 96, 9, 2)));
  cv::Mat kgt(64, 96, CV_16UC1);
  for (int y = 0; y < 64; ++y)
    for (int x = 0; x < 96; ++x)
      kgt.at<std::uint16_t>(y, x) =
          (x + y) % 4 == 0 ? 0 : static_cast<std::uint16_t>(256 * (x % 30 + 1) + y);
  t.raw16("KITTI15/training/disp_occ_0/000000_10.png", kgt);

  Config cfg;
  cfg.data.datasets_root = t.root();
  cfg.eval.datasets = {"eth3d", "kitti15"};
  Dav2RunOptions o;
  o.save_dir = t.path("out");
  o.json_out = t.path("out/dav2.json");
  std::ostringstream log;
  o.log = &log;
  const auto doc = run_dav2_affine(*predictor_, cfg, o, log);
  ASSERT_TRUE(fs::exists(o.json_out));

  // ETH3D: the saved raw depth, fitted here.
  double epe_sum = 0, std_sum = 0;
  for (size_t i = 0; i < scenes.size(); ++i) {
    const std::string stem = t.path("out/eth3d/" + std::to_string(i) + "_" + scenes[i]);
    const cv::Mat idepth = defom::io::read_pfm(stem + "_idepth.pfm");
    ASSERT_TRUE(fs::exists(stem + "_aligned.pfm"));
    cv::Mat valid(gts[i].size(), CV_32FC1);
    for (int y = 0; y < valid.rows; ++y)
      for (int x = 0; x < valid.cols; ++x) {
        const float g = gts[i].at<float>(y, x);
        valid.at<float>(y, x) = std::isfinite(g) && g < 1024.0f ? 1.0f : 0.0f;
      }
    const Expected e = expected(idepth, gts[i], valid);
    const auto& im = doc["datasets"]["eth3d"]["per_image"][i];
    EXPECT_EQ(im["pixels"].get<std::int64_t>(), e.n);
    EXPECT_NEAR(im["epe"].get<double>(), e.epe, 1e-5 * (1 + e.epe));
    EXPECT_NEAR(im["std"].get<double>(), e.std_ratio, 1e-5);
    epe_sum += e.epe;
    std_sum += e.std_ratio;
  }
  const auto& eth = doc["datasets"]["eth3d"];
  EXPECT_EQ(eth["images_used"].get<int>(), 2);
  EXPECT_NEAR(eth["epe"].get<double>(), epe_sum / 2, 1e-5);
  EXPECT_NEAR(eth["std"].get<double>(), std_sum / 2, 1e-5);
  EXPECT_EQ(doc["datasets"]["kitti15"]["images_used"].get<int>(), 1);
  const std::string table = doc["table"].get<std::string>();
  EXPECT_NE(table.find("| ETH3D | 2 | 0 |"), std::string::npos) << table;
  EXPECT_NE(table.find("| KITTI2015 | 1 | 0 |"), std::string::npos) << table;
  EXPECT_NE(log.str().find("DAv2 affine ETH3D: EPE "), std::string::npos) << log.str();
}

TEST(Dav2ModelCheckpoint, TakesTheDav2PartOfAnyVariantsCheckpoint) {
  // The DAv2 entries of a full DEFOM-Stereo checkpoint (the shared loader, models/weights.h):
  // the depth equals the saved model's own relative_depth; the predictor starts from its own
  // random initialisation, so a skipped load would not.
  const int h = 61, w = 94;
  TempTree t;
  defom::models::DEFOMStereo full(vits_dav2());
  defom::models::fill_deterministic(*full);
  full->eval();
  defom::models::save_checkpoint(full, t.path("full.pth"));
  infer::PredictorOptions o;
  o.ckpt = t.path("full.pth");
  const Dav2DepthPredictor from_ckpt(vits_dav2(), o);
  EXPECT_EQ(from_ckpt.weights(), o.ckpt);
  const auto left = infer::image_to_tensor(textured_rgb_float(h, w, 1, 0));
  const auto right = infer::image_to_tensor(textured_rgb_float(h, w, 1, 2));
  const auto got = from_ckpt.predict(left, right);
  torch::Tensor want;
  {
    torch::InferenceMode guard;
    defom::models::InputPadder padder(h, w, 32);
    if (defom::models::channels_last_is_faster()) full->to_channels_last();  // as the predictor
    want = padder.unpad(full->relative_depth(padder.pad(left), padder.pad(right)));
  }
  ASSERT_EQ(got.sizes(), want.sizes());
  // The same weights, layout and operations: bit-identical (measured).
  EXPECT_TRUE(torch::equal(got, want)) << (got - want).abs().max().item<double>();

  // A variant without DAv2 has nothing to give; one without the depth head lacks its keys.
  ModelConfig baseline;
  baseline.use_defom_context = baseline.use_defom_feature = baseline.depth_init = false;
  baseline.scale_update = false;
  defom::models::DEFOMStereo b(baseline);
  defom::models::save_checkpoint(b, t.path("baseline.pth"));
  o.ckpt = t.path("baseline.pth");
  EXPECT_THROW(Dav2DepthPredictor(vits_dav2(), o), defom::io::CheckpointError);
  ModelConfig no_head;
  no_head.depth_init = false;
  no_head.scale_update = false;
  defom::models::DEFOMStereo n(no_head);
  defom::models::save_checkpoint(n, t.path("no_head.pth"));
  o.ckpt = t.path("no_head.pth");
  try {
    Dav2DepthPredictor p(vits_dav2(), o);
    ADD_FAILURE() << "a checkpoint without depth_head was accepted";
  } catch (const defom::io::CheckpointError& e) {
    EXPECT_NE(std::string(e.what()).find("depth_head"), std::string::npos) << e.what();
  }
}

TEST(Dav2ModelErrors, NeedsDepthHeadAndWeights) {
  ModelConfig no_di;
  no_di.depth_init = false;
  infer::PredictorOptions fill;
  fill.fill_deterministic = true;
  EXPECT_THROW(Dav2DepthPredictor(no_di, fill), std::invalid_argument);
  ModelConfig c;
  c.dav2_checkpoint.clear();
  EXPECT_THROW(Dav2DepthPredictor(c, infer::PredictorOptions{}), std::invalid_argument);
  infer::PredictorOptions both = fill;
  both.ckpt = "x.pth";
  EXPECT_THROW(Dav2DepthPredictor(c, both), std::invalid_argument);
}
