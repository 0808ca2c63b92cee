// The paper's sets ship a calibration per sample (Middlebury and ETH3D calib.txt, KITTI's
// calibration download): the readers list it and load_sample reads it with the camera's parser
// (geometry/calib.h) into StereoSample::rig; a broken file is a DatasetError naming it.
#include <gtest/gtest.h>

#include <fstream>
#include <regex>
#include <sstream>
#include <string>

#include "data/datasets_test_util.h"

using namespace defom::data;
using namespace defom::data::testing;

namespace {

// A Middlebury/ETH3D calib.txt of a kW x kH pair: fx 50, cx0 11.5, cx1 13.5 (doffs 2), 120 mm.
std::string middlebury_calib(int width = kW, const std::string& baseline = "120") {
  return "cam0=[50 0 11.5; 0 50 7.5; 0 0 1]\ncam1=[50 0 13.5; 0 50 7.5; 0 0 1]\ndoffs=2\n"
         "baseline=" +
         baseline + "\nwidth=" + std::to_string(width) + "\nheight=" + std::to_string(kH) +
         "\nndisp=32\nisint=0\nvmin=1\nvmax=20\ndyavg=0\ndymax=0\n";
}

// The committed real-layout KITTI file (tests/data/calib/), its rectified size set to `size`.
std::string kitti_calib(const std::string& size) {
  std::ifstream in(std::string(DEFOM_SOURCE_DIR) + "/tests/data/calib/kitti_calib_cam_to_cam.txt");
  std::stringstream ss;
  ss << in.rdbuf();
  return std::regex_replace(ss.str(), std::regex("S_rect_02: [^\n]*"), "S_rect_02: " + size);
}

std::string read_file(const std::string& name) {
  std::ifstream in(std::string(DEFOM_SOURCE_DIR) + "/tests/data/calib/" + name);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

void middeval3_pair(const TempTree& t, const std::string& scene) {
  const std::string d = "Middlebury/MiddEval3/trainingH/" + scene;
  t.image(d + "/im0.png", 1);
  t.image(d + "/im1.png", 2);
  t.pfm(d + "/disp0GT.pfm", known_disp());
  t.png8(d + "/mask0nocc.png", cv::Mat(kH, kW, CV_8UC1, cv::Scalar(255)));
}

}  // namespace

TEST(DatasetCalib, MiddleburyAndEth3dSamplesCarryTheirCalibTxt) {
  TempTree t;
  middeval3_pair(t, "Adirondack");
  middeval3_pair(t, "Jadeplant");
  t.text("Middlebury/MiddEval3/trainingH/Adirondack/calib.txt", middlebury_calib());
  auto mb = make_middlebury_eval3(t.path("Middlebury"), "H");
  ASSERT_EQ(mb->size(), 2u);
  EXPECT_EQ(mb->sample(0).calib, t.path("Middlebury/MiddEval3/trainingH/Adirondack/calib.txt"));
  EXPECT_TRUE(mb->sample(1).calib.empty());  // no file, no rig
  const StereoSample a = mb->load(0);
  ASSERT_TRUE(a.has_rig());
  EXPECT_DOUBLE_EQ(a.rig.fx, 50.0);
  EXPECT_DOUBLE_EQ(a.rig.cx0, 11.5);
  EXPECT_DOUBLE_EQ(a.rig.doffs(), 2.0);
  EXPECT_DOUBLE_EQ(a.rig.baseline_m, 0.12);  // calib.txt is in millimetres
  EXPECT_FALSE(mb->load(1).has_rig());

  // Middlebury 2014: every exposure variant of the scene has the scene's calibration.
  const std::string d14 = "Middlebury/2014/Piano-perfect";
  t.image(d14 + "/im0.png", 1);
  t.image(d14 + "/im1.png", 2);
  t.image(d14 + "/im1E.png", 3);
  t.pfm(d14 + "/disp0.pfm", known_disp());
  t.text(d14 + "/calib.txt", middlebury_calib());
  auto m14 = make_middlebury_collection(t.path("Middlebury"), 2014);
  ASSERT_EQ(m14->size(), 2u);
  for (size_t i = 0; i < 2; ++i) EXPECT_DOUBLE_EQ(m14->load(i).rig.baseline_m, 0.12) << i;

  // ETH3D two-view: calib.txt beside the images, in the training and the test split.
  for (const char* set : {"two_view_training", "two_view_testing"}) {
    const std::string d = std::string("ETH3D/") + set + "/delivery_area_1l";
    t.image(d + "/im0.png", 1);
    t.image(d + "/im1.png", 2);
    t.text(d + "/calib.txt",
           std::regex_replace(read_file("eth3d_calib.txt"), std::regex("width=942\nheight=489"),
                              "width=" + std::to_string(kW) + "\nheight=" + std::to_string(kH)));
  }
  t.pfm("ETH3D/two_view_training_gt/delivery_area_1l/disp0GT.pfm", known_disp());
  for (Split split : {Split::Train, Split::Test}) {
    const StereoSample e = make_eth3d(t.path("ETH3D"), split)->load(0);
    EXPECT_DOUBLE_EQ(e.rig.fx, 541.764);
    EXPECT_DOUBLE_EQ(e.rig.baseline_m, 0.0599602);
    EXPECT_DOUBLE_EQ(e.rig.doffs(), 0.0);
  }
}

TEST(DatasetCalib, KittiCalibrationDownloadBesideTheImages) {
  TempTree t;
  for (const char* dir : {"KITTI15", "KITTI12"}) {
    const bool k15 = std::string(dir) == "KITTI15";
    const std::string l = k15 ? "image_2" : "colored_0", r = k15 ? "image_3" : "colored_1";
    const std::string gt = k15 ? "disp_occ_0" : "disp_occ";
    for (int i : {0, 1}) {
      const std::string frame = "00000" + std::to_string(i) + "_10.png";
      t.image(std::string(dir) + "/training/" + l + "/" + frame, i);
      t.image(std::string(dir) + "/training/" + r + "/" + frame, i + 1);
      t.png16(std::string(dir) + "/training/" + gt + "/" + frame, known_disp(), 256.0);
    }
  }
  // KITTI 2015: data_scene_flow_calib's calib_cam_to_cam/<frame>.txt (cameras 2 and 3).
  t.text("KITTI15/training/calib_cam_to_cam/000000.txt",
         kitti_calib(std::to_string(kW) + ".0 " + std::to_string(kH) + ".0"));
  auto k15 = make_kitti(t.path("KITTI15"), 2015);
  const StereoSample s = k15->load(0);
  ASSERT_TRUE(s.has_rig());
  EXPECT_DOUBLE_EQ(s.rig.fx, 721.5377);
  EXPECT_NEAR(s.rig.baseline_m, (44.85728 + 339.5242) / 721.5377, 1e-9);
  EXPECT_FALSE(k15->load(1).has_rig());  // frame 1 has no file
  // KITTI 2012: data_stereo_flow_calib's calib/<frame>.txt (P0..P3; colored_0/1 are P2/P3).
  t.text("KITTI12/training/calib/000001.txt", read_file("kitti_object_calib.txt"));
  auto k12 = make_kitti(t.path("KITTI12"), 2012);
  EXPECT_FALSE(k12->load(0).has_rig());
  EXPECT_NEAR(k12->load(1).rig.baseline_m, (45.75831 + 334.1081) / 707.0493, 1e-9);

  // The calibration of a 1242x375 frame beside 24x16 images: refused, naming both.
  t.text("KITTI15/training/calib_cam_to_cam/000001.txt", kitti_calib("1.242000e+03 3.750000e+02"));
  expect_dataset_error([&] { make_kitti(t.path("KITTI15"), 2015)->load(1); },
                       {"kitti15: ", "calib_cam_to_cam/000001.txt: calibrated for 1242x375 images",
                        "image_2/000001_10.png is 24x16"});
}

TEST(DatasetCalib, BrokenCalibrationIsAnErrorNamingTheFileAndKey) {
  TempTree t;
  middeval3_pair(t, "Adirondack");
  const std::string calib = "Middlebury/MiddEval3/trainingH/Adirondack/calib.txt";
  const std::string path = t.path(calib);
  auto load = [&] { make_middlebury_eval3(t.path("Middlebury"), "H")->load(0); };
  t.text(calib, middlebury_calib(kW, "0"));
  expect_dataset_error(load, {"middlebury_H: ", path, "key 'baseline'"});
  t.text(calib, middlebury_calib(kW + 6));
  expect_dataset_error(load, {"middlebury_H: ", path, "calibrated for 30x16 images but",
                              "Adirondack/im0.png is 24x16"});
  t.text(calib, "not a calibration\n");
  expect_dataset_error(load, {"middlebury_H: ", path});
  t.text(calib, middlebury_calib());
  EXPECT_NO_THROW(load());
}
