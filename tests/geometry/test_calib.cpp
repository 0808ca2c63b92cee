// Calibration formats: every layout parses its committed real-layout example
// (tests/data/calib/), and each kind of bad input is an error naming the file and the key.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <opencv2/calib3d.hpp>
#include <regex>
#include <string>

#include "geometry/calib.h"
#include "test_util.h"

using namespace defom::geom;
using defom::testing::slurp;
using defom::testing::TempDir;

namespace {

std::string data(const std::string& name) {
  return std::string(DEFOM_SOURCE_DIR) + "/tests/data/calib/" + name;
}

// The message of the CalibError `f` throws ("" and a failure when it does not throw one).
template <typename F>
std::string calib_error_of(F&& f) {
  try {
    f();
  } catch (const CalibError& e) {
    return e.what();
  } catch (const std::exception& e) {
    ADD_FAILURE() << "not a CalibError: " << e.what();
    return "";
  }
  ADD_FAILURE() << "no error";
  return "";
}

// `text` of `file` with the first match of `re` replaced by `with`, written to dir/name.
std::string edited(const TempDir& dir, const std::string& file, const std::string& re,
                   const std::string& with, const std::string& name) {
  const std::string text = slurp(data(file));
  const std::string out =
      std::regex_replace(text, std::regex(re), with, std::regex_constants::format_first_only);
  EXPECT_NE(out, text) << re << " not found in " << file;
  const std::string path = dir.file(name);
  std::ofstream(path, std::ios::binary) << out;
  return path;
}

}  // namespace

TEST(Calib, OpenCVYamlRawRig) {
  const auto c = load_calibration(data("opencv_stereo.yml"));
  EXPECT_EQ(c.format, CalibFormat::kOpenCV);
  EXPECT_EQ(c.model, DistortionModel::kPinhole);
  EXPECT_FALSE(c.is_rectified);
  EXPECT_EQ(c.image_size, cv::Size(1280, 720));
  EXPECT_DOUBLE_EQ(c.K1.at<double>(0, 0), 702.31);
  EXPECT_DOUBLE_EQ(c.K2.at<double>(1, 2), 362.11);
  EXPECT_EQ(c.D1.total(), 5u);
  EXPECT_DOUBLE_EQ(c.T.at<double>(0), -119.83);
  EXPECT_DOUBLE_EQ(c.units_to_m, 0.001);
  EXPECT_TRUE(c.P1.empty());
}

TEST(Calib, OpenCVSampleIntrinsicsPlusExtrinsicsMerge) {
  // OpenCV's stereo_calib sample writes M1 D1 M2 D2 and R T R1 R2 P1 P2 Q to two files.
  const auto c =
      load_calibration(data("opencv_intrinsics.yml") + "," + data("opencv_extrinsics.yml"));
  EXPECT_DOUBLE_EQ(c.K1.at<double>(0, 0), 702.31);  // from M1
  ASSERT_FALSE(c.P2.empty());
  EXPECT_NEAR(c.rectified.fx, 700.785, 1e-9);
  EXPECT_NEAR(c.rectified.baseline_m, 83978.297107879145 / 700.785 * 1e-3, 1e-12);
  EXPECT_NEAR(c.rectified.cx0, 630.77110290527344, 1e-9);
  EXPECT_EQ(c.rectified.units, "mm");
}

TEST(Calib, OpenCVXmlRationalModel) {
  const auto c = load_calibration(data("opencv_stereo.xml"));
  EXPECT_EQ(c.model, DistortionModel::kRational);
  EXPECT_EQ(c.image_size, cv::Size(1280, 720));
  EXPECT_EQ(c.D2.total(), 8u);
  EXPECT_NEAR(c.T.at<double>(0), -0.11983, 1e-12);
  EXPECT_DOUBLE_EQ(c.units_to_m, 1.0);
}

TEST(Calib, RosCameraInfoPair) {
  const auto c = load_calibration(data("ros_left.yaml") + "," + data("ros_right.yaml"));
  EXPECT_EQ(c.format, CalibFormat::kRos);
  EXPECT_FALSE(c.is_rectified);
  EXPECT_EQ(c.image_size, cv::Size(640, 480));
  EXPECT_DOUBLE_EQ(c.rectified.fx, 427.51);
  EXPECT_DOUBLE_EQ(c.rectified.cx0, 318.74);
  EXPECT_NEAR(c.rectified.baseline_m, 0.0708, 1e-9);
  EXPECT_DOUBLE_EQ(c.K2.at<double>(0, 2), 316.37);
  // One ROS file alone is one camera.
  EXPECT_NE(calib_error_of([] { load_calibration(data("ros_left.yaml")); }).find("give both"),
            std::string::npos);
  // Swapped order: the "left" has a baseline term.
  EXPECT_NE(calib_error_of([] {
              load_calibration(data("ros_right.yaml") + "," + data("ros_left.yaml"));
            }).find("ros_right.yaml: key 'projection_matrix'"),
            std::string::npos);
}

TEST(Calib, KittiCamToCam) {
  const auto c = load_calibration(data("kitti_calib_cam_to_cam.txt"));
  EXPECT_EQ(c.format, CalibFormat::kKitti);
  EXPECT_TRUE(c.is_rectified);
  EXPECT_EQ(c.image_size, cv::Size(1242, 375));
  EXPECT_DOUBLE_EQ(c.rectified.fx, 721.5377);
  // Baseline between cams 2 and 3 from their P_rect translations: the devkit's 0.532 m.
  EXPECT_NEAR(c.rectified.baseline_m, (44.85728 + 339.5242) / 721.5377, 1e-9);
  EXPECT_NEAR(c.rectified.baseline_m, 0.5327, 1e-3);
  EXPECT_DOUBLE_EQ(c.rectified.doffs(), 0.0);
}

TEST(Calib, KittiObjectLayout) {
  const auto c = load_calibration(data("kitti_object_calib.txt"));
  EXPECT_TRUE(c.is_rectified);
  EXPECT_TRUE(c.image_size.empty());
  EXPECT_NEAR(c.rectified.baseline_m, (45.75831 + 334.1081) / 707.0493, 1e-9);
}

TEST(Calib, MiddleburyAndEth3d) {
  const auto m = load_calibration(data("middlebury_calib.txt"));
  EXPECT_EQ(m.format, CalibFormat::kMiddlebury);
  EXPECT_TRUE(m.is_rectified);
  EXPECT_EQ(m.image_size, cv::Size(2880, 1988));
  EXPECT_NEAR(m.rectified.doffs(), 209.059, 1e-9);
  EXPECT_NEAR(m.rectified.baseline_m, 0.176252, 1e-12);
  EXPECT_EQ(m.rectified.units, "mm");
  const auto e = load_calibration(data("eth3d_calib.txt"));
  EXPECT_EQ(e.image_size, cv::Size(942, 489));
  EXPECT_DOUBLE_EQ(e.rectified.doffs(), 0.0);
  EXPECT_NEAR(e.rectified.baseline_m, 0.0599602, 1e-12);
}

TEST(Calib, RawRigWithoutDistortionOrRotationIsPassThrough) {
  TempDir dir("calib");
  const std::string p = dir.file("ideal.yml");
  cv::FileStorage fs(p, cv::FileStorage::WRITE);
  const cv::Mat K = (cv::Mat_<double>(3, 3) << 500, 0, 320, 0, 500, 240, 0, 0, 1);
  fs << "K1" << K << "D1" << cv::Mat::zeros(1, 5, CV_64F) << "K2" << K << "D2"
     << cv::Mat::zeros(1, 5, CV_64F) << "R" << cv::Mat::eye(3, 3, CV_64F) << "T"
     << (cv::Mat_<double>(3, 1) << -0.1, 0, 0);
  fs.release();
  const auto c = load_calibration(p);
  EXPECT_TRUE(c.is_rectified);
  EXPECT_NEAR(c.rectified.baseline_m, 0.1, 1e-12);
}

TEST(Calib, ErrorsNameTheFileAndTheKey) {
  TempDir dir("calib");
  struct Case {
    std::string file, re, with, expect;
  };
  const std::vector<Case> cases = {
      // missing keys
      {"opencv_stereo.yml", "T: !!opencv-matrix", "Tx: !!opencv-matrix", "key 'T' missing"},
      {"opencv_stereo.yml", "K2: !!opencv", "X2: !!opencv", "key 'K2' missing"},
      {"middlebury_calib.txt", "baseline=176.252\n", "", "key 'baseline' missing"},
      {"middlebury_calib.txt", "cam1=", "camX=", "key 'cam1' missing"},
      {"kitti_calib_cam_to_cam.txt", "P_rect_03:", "P_rect_33:", "key 'P_rect_03' missing"},
      {"ros_left.yaml",
       "projection_matrix:", "projection_matri:", "key 'projection_matrix' missing"},
      // non-invertible / invalid matrices
      {"opencv_stereo.yml", "data: \\[ 702.31, 0, 641.27", "data: [ 0, 0, 641.27",
       "key 'K1': focal lengths must be positive"},
      {"middlebury_calib.txt", "0 0 1\\]", "0 0 0]", "key 'cam0': matrix is not invertible"},
      {"opencv_stereo.yml",
       "R: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: \\[ [^\\]]*\\]",
       "R: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1, 0, 0, 0, 1, 0, 0, 0, 0 "
       "]",
       "key 'R': matrix is not invertible"},
      // baseline of 0
      {"middlebury_calib.txt", "baseline=176.252", "baseline=0",
       "key 'baseline': must be positive"},
      {"kitti_calib_cam_to_cam.txt",
       "-3.395242e\\+02 0.000000e\\+00 7.215377e\\+02 1.728540e\\+02 2.199936e\\+00",
       "4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01",
       "key 'P2': baseline is 0"},
      {"opencv_stereo.yml", "data: \\[ -119.83, 0.412, -0.967 \\]", "data: [ 0, 0, 0 ]",
       "key 'T': baseline is 0"},
      // malformed values
      {"middlebury_calib.txt", "doffs=209.059", "doffs=abc",
       "key 'doffs': 'abc' is not a finite number"},
      {"middlebury_calib.txt", "doffs=209.059", "doffs=10", "key 'doffs': 10 differs"},
      {"kitti_calib_cam_to_cam.txt", "P_rect_02: 7.215377e\\+02 ",
       "P_rect_02: ", "key 'P_rect_02': expected 12 values, got 11"},
      {"ros_left.yaml", "distortion_model: plumb_bob", "distortion_model: unicorn",
       "key 'distortion_model': unknown distortion model 'unicorn'"},
      {"opencv_stereo.yml", "units: mm", "units: furlongs", "key 'units': unknown units"},
      {"middlebury_calib.txt", "width=2880", "width=-5",
       "key 'width': not a valid image dimension"},
  };
  int i = 0;
  for (const auto& c : cases) {
    const std::string name = "case" + std::to_string(i++) + "_" + c.file;
    std::string path = edited(dir, c.file, c.re, c.with, name);
    std::string spec = path;
    if (c.file == "ros_left.yaml") spec += "," + data("ros_right.yaml");
    const std::string msg = calib_error_of([&] { load_calibration(spec); });
    EXPECT_NE(msg.find(name), std::string::npos) << "file not named: " << msg;
    EXPECT_NE(msg.find(c.expect), std::string::npos) << c.expect << " not in: " << msg;
  }
  // Unknown layout and missing file.
  const std::string junk = dir.file("junk.txt");
  std::ofstream(junk) << "hello world\n";
  EXPECT_NE(
      calib_error_of([&] { load_calibration(junk); }).find("junk.txt: unknown calibration layout"),
      std::string::npos);
  EXPECT_NE(calib_error_of([&] { load_calibration(dir.file("absent.yml")); }).find("absent.yml"),
            std::string::npos);
}
