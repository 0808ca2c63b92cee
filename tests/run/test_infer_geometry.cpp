// defom_infer's calibrated path end to end (run_inference with a small deterministic model):
// rectification, depth files against the disparity written beside them, the PLY's point count,
// the left-right confidence, sequence naming, and the option errors.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "geometry/calib.h"
#include "geometry/depth.h"
#include "infer/predictor_test_util.h"
#include "io/formats.h"
#include "run/infer.h"
#include "test_util.h"

namespace infer = defom::infer;
namespace run = defom::run;
using defom::testing::slurp;
using defom::testing::TempDir;

namespace {

class InferGeometry : public ::testing::Test {
 protected:
  void SetUp() override {
    predictor_ = defom::testing::tiny_baseline_predictor();
    // Two textured pairs, the right shifted by 4 px.
    for (int i = 0; i < 2; ++i) {
      cv::Mat l(64, 96, CV_8UC3);
      cv::randu(l, 0, 255);
      cv::GaussianBlur(l, l, cv::Size(5, 5), 1.0);
      cv::Mat r;
      const cv::Mat shift = (cv::Mat_<double>(2, 3) << 1, 0, -4, 0, 1, 0);
      cv::warpAffine(l, r, shift, l.size(), cv::INTER_LINEAR, cv::BORDER_REFLECT);
      defom::io::write_png(dir_.file("L/f" + std::to_string(i) + ".png"), l);
      defom::io::write_png(dir_.file("R/f" + std::to_string(i) + ".png"), r);
    }
    std::ofstream(dir_.file("calib.txt"))
        << "cam0=[80 0 47.5; 0 80 31.5; 0 0 1]\ncam1=[80 0 49.5; 0 80 31.5; 0 0 1]\n"
           "doffs=2\nbaseline=120\nwidth=96\nheight=64\nndisp=32\n";
  }

  TempDir dir_{"infer_geom"};
  std::unique_ptr<infer::Predictor> predictor_;
};

}  // namespace

TEST_F(InferGeometry, DepthCloudAndConfidenceAgreeWithTheDisparity) {
  run::InferOptions o;
  o.out = dir_.file("out/d.pfm");
  o.depth = {dir_.file("out/z.pfm"), dir_.file("out/z.png")};
  o.cloud = dir_.file("out/c.ply");
  o.cloud_preview = dir_.file("out/top.png");
  // The geometry as a config's camera: section gives it (defom_infer's flags set the same keys).
  o.camera.calib = dir_.file("calib.txt");
  o.camera.confidence = true;
  o.camera.max_depth = 2.0;  // cuts part of the depths (d > 2.8 px kept): checked below
  o.save_rectified = dir_.file("rect");
  std::ostringstream log;
  const auto pairs = run::expand_pairs(dir_.file("L/f0.png"), dir_.file("R/f0.png"));
  const auto res = run::run_inference(*predictor_, pairs, o, log);
  ASSERT_EQ(res.size(), 1u);
  const cv::Mat d = defom::io::read_pfm(o.out), z = defom::io::read_pfm(o.depth[0]);
  const cv::Mat mm = defom::io::read_disparity_png16(o.depth[1], 1.0);
  int finite = 0, kept = 0;
  for (int i = 0; i < int(d.total()); ++i) {
    const double den = d.at<float>(i) + 2.0;  // doffs = cx1 - cx0
    if (den > 0) {
      const double expect = 80 * 0.12 / den;
      EXPECT_NEAR(z.at<float>(i), expect, 1e-5 * expect);
      if (expect * 1000 < 65535) {
        EXPECT_NEAR(mm.at<float>(i), std::round(expect * 1000), 1.0);
      }
      ++finite;
      kept += expect <= 2.0;
    } else {
      EXPECT_TRUE(std::isinf(z.at<float>(i)));
      EXPECT_EQ(mm.at<float>(i), 0.0f);
    }
  }
  EXPECT_GT(finite, 0);
  EXPECT_GT(kept, 0);
  EXPECT_LT(kept, finite);  // the filter dropped points
  const std::string ply = slurp(o.cloud);
  EXPECT_NE(ply.find("element vertex " + std::to_string(kept) + "\n"), std::string::npos)
      << ply.substr(0, 300);
  EXPECT_TRUE(defom::io::file_exists(dir_.file("out/z_color.png")));
  EXPECT_TRUE(defom::io::file_exists(o.cloud_preview));
  const cv::Mat conf = defom::io::read_pfm(dir_.file("out/d_conf.pfm"));
  double lo, hi;
  cv::minMaxLoc(conf, &lo, &hi);
  EXPECT_GE(lo, 0.0);
  EXPECT_LE(hi, 1.0);
  EXPECT_TRUE(defom::io::file_exists(dir_.file("out/d_occ.png")));
  EXPECT_GT(res[0].lr_seconds, 0.0);
  EXPECT_NE(log.str().find("left-right check"), std::string::npos) << log.str();
  const auto j = nlohmann::json::parse(slurp(dir_.file("rect/rectified.json")));
  EXPECT_DOUBLE_EQ(j["baseline"].get<double>(), 0.12);
  EXPECT_DOUBLE_EQ(j["doffs"].get<double>(), 2.0);
  EXPECT_TRUE(j["passthrough"].get<bool>());
  EXPECT_TRUE(defom::io::file_exists(dir_.file("rect/f0_left_rect.png")));
}

TEST_F(InferGeometry, SequenceWritesOneOutputPerFrameWithEta) {
  run::InferOptions o;
  o.out = dir_.file("seq");
  o.camera.calib = dir_.file("calib.txt");
  o.depth = {dir_.file("seq/depth.pfm")};
  std::ostringstream log;
  run::run_inference(*predictor_, run::expand_pairs(dir_.file("L"), dir_.file("R")), o, log);
  for (const char* f : {"f0_depth.pfm", "f1_depth.pfm", "f0_disp.pfm", "f1_disp.pfm"})
    EXPECT_TRUE(defom::io::file_exists(dir_.file(std::string("seq/") + f))) << f;
  EXPECT_NE(log.str().find("ETA"), std::string::npos);
}

TEST_F(InferGeometry, RawCalibrationRectifiesAndMapsDepthBack) {
  // A raw OpenCV rig with distortion for the 96x64 images.
  cv::FileStorage fs(dir_.file("rig.yml"), cv::FileStorage::WRITE);
  const cv::Mat K = (cv::Mat_<double>(3, 3) << 80, 0, 48, 0, 80, 32, 0, 0, 1);
  cv::Mat R;
  cv::Rodrigues(cv::Vec3d(0.01, -0.02, 0.005), R);
  fs << "image_width" << 96 << "image_height" << 64 << "K1" << K << "D1"
     << (cv::Mat_<double>(1, 5) << -0.1, 0.01, 0, 0, 0) << "K2" << K << "D2"
     << (cv::Mat_<double>(1, 5) << -0.1, 0.01, 0, 0, 0) << "R" << R << "T"
     << (cv::Mat_<double>(3, 1) << -0.1, 0.001, 0);
  fs.release();
  run::InferOptions o;
  o.out = dir_.file("raw/d.pfm");
  o.camera.calib = dir_.file("rig.yml");
  o.depth = {dir_.file("raw/z.pfm")};
  o.raw_frame = true;
  std::ostringstream log;
  run::run_inference(*predictor_, run::expand_pairs(dir_.file("L/f0.png"), dir_.file("R/f0.png")),
                     o, log);
  EXPECT_NE(log.str().find("plumb_bob model, rectified with OpenCV"), std::string::npos)
      << log.str();
  const cv::Mat raw = defom::io::read_pfm(dir_.file("raw/z_raw.pfm"));
  EXPECT_EQ(raw.size(), cv::Size(96, 64));
  // Wrong image size for the calibration: an error naming the file and the key.
  std::ofstream(dir_.file("calib_big.txt"))
      << "cam0=[80 0 47.5; 0 80 31.5; 0 0 1]\ncam1=[80 0 49.5; 0 80 31.5; 0 0 1]\n"
         "baseline=120\nwidth=640\nheight=480\n";
  o.camera.calib = dir_.file("calib_big.txt");
  o.raw_frame = false;
  try {
    run::run_inference(*predictor_, run::expand_pairs(dir_.file("L/f0.png"), dir_.file("R/f0.png")),
                       o, log);
    FAIL() << "no error";
  } catch (const defom::geom::CalibError& e) {
    EXPECT_NE(std::string(e.what()).find("calib_big.txt: key 'width/height'"), std::string::npos)
        << e.what();
  }
}

TEST_F(InferGeometry, OptionErrors) {
  const auto pairs = run::expand_pairs(dir_.file("L/f0.png"), dir_.file("R/f0.png"));
  std::ostringstream log;
  auto err = [&](run::InferOptions o) {
    o.out = dir_.file("e/d.pfm");
    try {
      run::run_inference(*predictor_, pairs, o, log);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  run::InferOptions a;
  a.depth = {dir_.file("z.pfm")};
  EXPECT_NE(err(a).find("need --calib"), std::string::npos);
  run::InferOptions b;
  b.camera.calib = dir_.file("calib.txt");
  b.depth = {dir_.file("z.tif")};
  EXPECT_NE(err(b).find("expected a .pfm or .png"), std::string::npos);
  run::InferOptions c;
  c.camera.calib = dir_.file("calib.txt");
  c.cloud = dir_.file("c.ply");
  c.camera.min_confidence = 0.5;
  EXPECT_NE(err(c).find("--min-confidence needs --confidence"), std::string::npos);
  EXPECT_FALSE(defom::io::file_exists(dir_.file("e/d.pfm")));  // checked before any work
}
