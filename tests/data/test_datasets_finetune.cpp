// Listing and decoding of the fine-tuning datasets in their exact layouts (fake trees of 16x24
// images): Sintel, FallingThings, TartanAir, CARLA, IRS, CREStereo, InStereo2K, Booster,
// 3D Ken Burns, Virtual KITTI 2.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <set>

#include "datasets_test_util.h"

namespace defom::data {
namespace {

using testing::at;
using testing::expect_dataset_error;
using testing::expect_disp;
using testing::kH;
using testing::known_disp;
using testing::kW;
using testing::TempTree;

// ---- fine-tuning sets ------------------------------------------------------------------------

TEST(Sintel, BothPassesAndOcclusions) {
  TempTree t;
  for (const char* pass : {"clean", "final"}) {
    for (const char* f : {"alley_1/frame_0001.png", "alley_1/frame_0002.png"}) {
      t.image(std::string("SintelStereo/training/") + pass + "_left/" + f, 1);
      t.image(std::string("SintelStereo/training/") + pass + "_right/" + f, 2);
    }
  }
  for (const char* f : {"alley_1/frame_0001.png", "alley_1/frame_0002.png"}) {
    cv::Mat bgr(kH, kW, CV_8UC3, cv::Scalar(0, 32, 3));  // B, G, R: d = 12 + 0.5
    t.png8(std::string("SintelStereo/training/disparities/") + f, bgr);
    cv::Mat occ(kH, kW, CV_8UC1, cv::Scalar(0));
    occ.at<uchar>(0, 0) = 255;
    t.png8(std::string("SintelStereo/training/occlusions/") + f, occ);
  }
  const std::string root = t.path("SintelStereo");
  auto ds = make_sintel_stereo(root);
  EXPECT_EQ(ds->name(), "sintel_stereo");
  EXPECT_FALSE(ds->sparse());
  ASSERT_EQ(ds->size(), 4u);
  EXPECT_EQ(ds->sample(0).left, root + "/training/clean_left/alley_1/frame_0001.png");
  EXPECT_EQ(ds->sample(2).left, root + "/training/final_left/alley_1/frame_0001.png");
  EXPECT_EQ(ds->sample(2).right, root + "/training/final_right/alley_1/frame_0001.png");
  EXPECT_EQ(ds->sample(2).disp, root + "/training/disparities/alley_1/frame_0001.png");
  EXPECT_EQ(ds->sample(2).mask, root + "/training/occlusions/alley_1/frame_0001.png");
  const StereoSample s = ds->load(3);
  EXPECT_FLOAT_EQ(at(s.disp, 5, 5), 12.5f);
  EXPECT_EQ(at(s.valid, 0, 0), 0.0f);
  EXPECT_EQ(cv::countNonZero(s.valid), kW * kH - 1);
  EXPECT_EQ(make_sintel_stereo(root, "final")->size(), 2u);
  t.remove("SintelStereo/training/occlusions/alley_1/frame_0002.png");
  expect_dataset_error([&] { make_sintel_stereo(root); }, {"sintel_stereo: no occlusion mask for",
                                                           "occlusions/alley_1/frame_0002.png"});
}

TEST(FallingThings, SingleAndMixed) {
  TempTree t;
  const std::string json =
      R"({"camera_settings": [{"name": "Left", "intrinsic_settings": {"fx": 768.0, "fy": 768.0}}]})";
  cv::Mat depth(kH, kW, CV_16UC1, cv::Scalar(6144));  // disp = 768 * 600 / 6144 = 75
  for (const std::string dir : {"FallingThings/fat/single/002_master_chef_can_16k/kitchen_0",
                                "FallingThings/fat/mixed/kitchen_0"}) {
    t.image(dir + "/000000.left.jpg", 1);
    t.image(dir + "/000000.right.jpg", 2);
    t.raw16(dir + "/000000.left.depth.png", depth);
    t.text(dir + "/_camera_settings.json", json);
  }
  t.raw16("FallingThings/fat/mixed/kitchen_0/000000.right.depth.png", depth);
  const std::string root = t.path("FallingThings");
  auto ds = make_falling_things(root);
  EXPECT_FALSE(ds->sparse());
  ASSERT_EQ(ds->size(), 2u);
  EXPECT_EQ(ds->sample(0).left, root + "/fat/mixed/kitchen_0/000000.left.jpg");
  EXPECT_EQ(ds->sample(0).right, root + "/fat/mixed/kitchen_0/000000.right.jpg");
  EXPECT_EQ(ds->sample(0).disp, root + "/fat/mixed/kitchen_0/000000.left.depth.png");
  EXPECT_EQ(ds->sample(0).disp_right, root + "/fat/mixed/kitchen_0/000000.right.depth.png");
  EXPECT_EQ(ds->sample(0).meta, root + "/fat/mixed/kitchen_0/_camera_settings.json");
  EXPECT_TRUE(ds->sample(1).disp_right.empty());
  const StereoSample s = ds->load(0);
  EXPECT_FLOAT_EQ(at(s.disp, 3, 3), 75.0f);
  EXPECT_FLOAT_EQ(at(s.disp_right, 3, 3), 75.0f);
  t.remove("FallingThings/fat/mixed/kitchen_0/_camera_settings.json");
  expect_dataset_error(
      [&] { make_falling_things(root); },
      {"falling_things: no camera settings for", "mixed/kitchen_0/_camera_settings.json"});
}

TEST(TartanAir, DepthNpyBothViews) {
  TempTree t;
  const std::string seq = "TartanAir/abandonedfactory/abandonedfactory/Easy/P000";
  for (const char* n : {"000001", "000000"}) {
    t.image(seq + "/image_left/" + n + "_left.png", 1);
    t.image(seq + "/image_right/" + n + "_right.png", 2);
    t.npy(seq + "/depth_left/" + n + "_left_depth.npy",
          cv::Mat(kH, kW, CV_32FC1, cv::Scalar(4.0f)));
    t.npy(seq + "/depth_right/" + n + "_right_depth.npy",
          cv::Mat(kH, kW, CV_32FC1, cv::Scalar(8.0f)));
  }
  const std::string root = t.path("TartanAir");
  auto ds = make_tartan_air(root);
  ASSERT_EQ(ds->size(), 2u);
  EXPECT_EQ(ds->sample(0).left,
            root + "/abandonedfactory/abandonedfactory/Easy/P000/image_left/000000_left.png");
  EXPECT_EQ(ds->sample(0).right,
            root + "/abandonedfactory/abandonedfactory/Easy/P000/image_right/000000_right.png");
  EXPECT_EQ(ds->sample(0).disp,
            root + "/abandonedfactory/abandonedfactory/Easy/P000/depth_left/000000_left_depth.npy");
  EXPECT_EQ(
      ds->sample(0).disp_right,
      root + "/abandonedfactory/abandonedfactory/Easy/P000/depth_right/000000_right_depth.npy");
  const StereoSample s = ds->load(1);
  EXPECT_FLOAT_EQ(at(s.disp, 0, 0), 20.0f);
  EXPECT_FLOAT_EQ(at(s.disp_right, 0, 0), 10.0f);
  t.text(seq + "/depth_left/000001_left_depth.npy", "junk");
  expect_dataset_error([&] { ds->load(1); },
                       {"tartan_air: ", "000001_left_depth.npy", "bad magic"});
}

TEST(CarlaHighres, PfmWithRightView) {
  TempTree t;
  for (const char* s : {"b", "a"}) {
    const std::string d = std::string("HRVS/carla-highres/trainingF/") + s;
    t.image(d + "/im0.png", 1);
    t.image(d + "/im1.png", 2);
    t.pfm(d + "/disp0GT.pfm", known_disp());
  }
  t.pfm("HRVS/carla-highres/trainingF/a/disp1GT.pfm", known_disp(1.0f));
  DataConfig data;
  data.datasets_root = t.root();
  auto ds = make_dataset("carla_highres", data);
  ASSERT_EQ(ds->size(), 2u);
  EXPECT_EQ(ds->sample(0).left, t.path("HRVS/carla-highres/trainingF/a/im0.png"));
  EXPECT_EQ(ds->sample(0).disp_right, t.path("HRVS/carla-highres/trainingF/a/disp1GT.pfm"));
  EXPECT_TRUE(ds->sample(1).disp_right.empty());
  expect_disp(ds->load(0), known_disp());
}

TEST(Irs, SkipsBadSceneAndPairsByNumber) {
  TempTree t;
  for (const char* n : {"1", "10", "2"}) {
    const std::string d = "IRSDataset/Home/ArchVizInterior03Data/";
    t.image(d + "l_" + n + ".png", 1);
    t.image(d + "r_" + n + ".png", 2);
    t.pfm(d + "d_" + n + ".pfm", known_disp(static_cast<float>(std::stoi(n))));
  }
  t.image("IRSDataset/Office/QAOfficeAndSecurityRoom2_Night/l_1.png", 1);
  const std::string root = t.path("IRSDataset");
  auto ds = make_irs(root);
  ASSERT_EQ(ds->size(), 3u);
  EXPECT_EQ(ds->sample(0).left, root + "/Home/ArchVizInterior03Data/l_1.png");
  EXPECT_EQ(ds->sample(1).left, root + "/Home/ArchVizInterior03Data/l_10.png");
  EXPECT_EQ(ds->sample(1).right, root + "/Home/ArchVizInterior03Data/r_10.png");
  EXPECT_EQ(ds->sample(1).disp, root + "/Home/ArchVizInterior03Data/d_10.pfm");
  expect_disp(ds->load(1), known_disp(10.0f));
  t.remove("IRSDataset/Home/ArchVizInterior03Data/d_2.pfm");
  expect_dataset_error([&] { make_irs(root); }, {"irs: no ground truth for", "d_2.pfm"});
}

TEST(CreStereo, DenseDivisor32) {
  TempTree t;
  for (const char* sub : {"tree", "hole"}) {
    const std::string d = std::string("CreStereo/") + sub + "/";
    t.image(d + "0001_left.jpg", 1);
    t.image(d + "0001_right.jpg", 2);
    cv::Mat disp = known_disp();
    disp.at<float>(0, 0) = 0.0f;
    t.png16(d + "0001_left.disp.png", disp, 32.0);
    t.png16(d + "0001_right.disp.png", known_disp(1.0f), 32.0);
  }
  const std::string root = t.path("CreStereo");
  auto ds = make_crestereo(root);
  EXPECT_FALSE(ds->sparse());
  ASSERT_EQ(ds->size(), 2u);
  EXPECT_EQ(ds->sample(0).left, root + "/hole/0001_left.jpg");
  EXPECT_EQ(ds->sample(0).right, root + "/hole/0001_right.jpg");
  EXPECT_EQ(ds->sample(0).disp, root + "/hole/0001_left.disp.png");
  EXPECT_EQ(ds->sample(0).disp_right, root + "/hole/0001_right.disp.png");
  const StereoSample s = ds->load(1);
  EXPECT_FLOAT_EQ(at(s.disp, 7, 9), 1.0f + 4.5f + 1.75f);
  EXPECT_EQ(cv::countNonZero(s.valid), kW * kH);
  EXPECT_LE(cv::norm(s.disp_right, known_disp(1.0f), cv::NORM_INF), 1e-6);
}

TEST(InStereo2K, TrainAndTestSplits) {
  TempTree t;
  for (const std::string d :
       {"InStereo2K/part1/000000", "InStereo2K/part2/000100", "InStereo2K/test/000007"}) {
    t.image(d + "/left.png", 1);
    t.image(d + "/right.png", 2);
    t.png16(d + "/left_disp.png", known_disp(), 100.0);
  }
  t.png16("InStereo2K/part1/000000/right_disp.png", known_disp(1.0f), 100.0);
  const std::string root = t.path("InStereo2K");
  auto ds = make_instereo2k(root);
  EXPECT_TRUE(ds->sparse());
  ASSERT_EQ(ds->size(), 2u);
  EXPECT_EQ(ds->sample(0).disp, root + "/part1/000000/left_disp.png");
  EXPECT_EQ(ds->sample(0).disp_right, root + "/part1/000000/right_disp.png");
  EXPECT_TRUE(ds->sample(1).disp_right.empty());
  expect_disp(ds->load(1), known_disp());
  auto test = make_instereo2k(root, Split::Test);
  ASSERT_EQ(test->size(), 1u);
  EXPECT_EQ(test->sample(0).left, root + "/test/000007/left.png");
  EXPECT_FALSE(test->sample(0).disp.empty());  // InStereo2K's test split has ground truth
}

TEST(Booster, CartesianIlluminationsAndTestZip) {
  TempTree t;
  const std::string s = "Booster_Dataset/train/balanced/Bathroom";
  for (const char* k : {"0", "1"}) {
    t.image(s + "/camera_00/im" + k + ".png", 1);
    t.image(s + "/camera_02/im" + k + ".png", 2);
  }
  cv::Mat d = known_disp();
  d.at<float>(0, 0) = 0.0f;
  t.npy(s + "/disp_00.npy", d);
  t.npy(s + "/disp_02.npy", known_disp(1.0f));
  const std::string ts = "Booster_Dataset/test/balanced/Kitchen";
  for (const char* k : {"0", "1"}) {
    t.image(ts + "/camera_00/im" + k + ".png", 1);
    t.image(ts + "/camera_02/im" + k + ".png", 2);
  }
  const std::string root = t.path("Booster_Dataset");
  auto ds = make_booster(root);
  EXPECT_TRUE(ds->sparse());
  ASSERT_EQ(ds->size(), 4u);
  EXPECT_EQ(ds->sample(0).left, root + "/train/balanced/Bathroom/camera_00/im0.png");
  EXPECT_EQ(ds->sample(0).right, root + "/train/balanced/Bathroom/camera_02/im0.png");
  EXPECT_EQ(ds->sample(1).left, root + "/train/balanced/Bathroom/camera_00/im0.png");
  EXPECT_EQ(ds->sample(1).right, root + "/train/balanced/Bathroom/camera_02/im1.png");
  EXPECT_EQ(ds->sample(3).disp, root + "/train/balanced/Bathroom/disp_00.npy");
  EXPECT_EQ(ds->sample(3).disp_right, root + "/train/balanced/Bathroom/disp_02.npy");
  const StereoSample smp = ds->load(2);
  expect_disp(smp, d);
  EXPECT_EQ(at(smp.valid, 0, 0), 0.0f);
  EXPECT_EQ(cv::countNonZero(smp.valid), kW * kH - 1);
  auto test = make_booster(root, Split::Test);
  ASSERT_EQ(test->size(), 2u);
  EXPECT_EQ(test->sample(1).right, root + "/test/balanced/Kitchen/camera_02/im1.png");
  EXPECT_TRUE(test->sample(1).disp.empty());
  t.remove(s + "/disp_00.npy");
  expect_dataset_error([&] { make_booster(root); },
                       {"booster: no ground truth for", "Bathroom/disp_00.npy"});
}

TEST(KenBurns, DepthBesideOrInDepthFolder) {
  TempTree t;
  ensure_openexr_enabled();
  const cv::Mat depth(kH, kW, CV_32FC1, cv::Scalar(443.40500673763256f));  // fov 60: disp = 40
  const std::string meta = R"({"fltFov": 60.0})";
  t.image("3dkenburns/asdf-flying/00001-bl-image.png", 1);
  t.image("3dkenburns/asdf-flying/00001-br-image.png", 2);
  t.image("3dkenburns/asdf-flying/00001-tl-image.png", 3);
  t.image("3dkenburns/asdf-flying/00001-tr-image.png", 4);
  t.text("3dkenburns/asdf-flying/00001-meta.json", meta);
  ASSERT_TRUE(cv::imwrite(t.prepare("3dkenburns/asdf-flying-depth/00001-bl-depth.exr"), depth));
  ASSERT_TRUE(cv::imwrite(t.prepare("3dkenburns/asdf-flying-depth/00001-br-depth.exr"), depth * 2));
  ASSERT_TRUE(cv::imwrite(t.prepare("3dkenburns/asdf-flying-depth/00001-tl-depth.exr"), depth));
  t.image("3dkenburns/walk/00002-bl-image.png", 1);
  t.image("3dkenburns/walk/00002-br-image.png", 2);
  t.text("3dkenburns/walk/00002-meta.json", meta);
  ASSERT_TRUE(cv::imwrite(t.prepare("3dkenburns/walk/00002-bl-depth.exr"), depth));
  const std::string root = t.path("3dkenburns");
  auto ds = make_3dkenburns(root);
  EXPECT_FALSE(ds->sparse());
  ASSERT_EQ(ds->size(), 3u);
  EXPECT_EQ(ds->sample(0).left, root + "/asdf-flying/00001-bl-image.png");
  EXPECT_EQ(ds->sample(0).right, root + "/asdf-flying/00001-br-image.png");
  EXPECT_EQ(ds->sample(0).disp, root + "/asdf-flying-depth/00001-bl-depth.exr");
  EXPECT_EQ(ds->sample(0).disp_right, root + "/asdf-flying-depth/00001-br-depth.exr");
  EXPECT_EQ(ds->sample(0).meta, root + "/asdf-flying/00001-meta.json");
  EXPECT_TRUE(ds->sample(1).disp_right.empty());
  EXPECT_EQ(ds->sample(2).disp, root + "/walk/00002-bl-depth.exr");
  const StereoSample s = ds->load(0);
  EXPECT_NEAR(at(s.disp, 3, 3), 40.0f, 1e-4);
  EXPECT_NEAR(at(s.disp_right, 3, 3), 20.0f, 1e-4);
  t.remove("3dkenburns/walk/00002-meta.json");
  expect_dataset_error([&] { make_3dkenburns(root); },
                       {"3dkenburns: no metadata for", "walk/00002-meta.json"});
  t.text("3dkenburns/walk/00002-meta.json", meta);
  t.remove("3dkenburns/walk/00002-bl-depth.exr");
  expect_dataset_error([&] { make_3dkenburns(root); },
                       {"3dkenburns: no ground truth for", root + "/walk/00002-bl-depth.exr",
                        root + "/walk-depth/00002-bl-depth.exr"});
}

TEST(VKitti2, CamerasAndDepth) {
  TempTree t;
  cv::Mat depth(kH, kW, CV_16UC1, cv::Scalar(1000));  // 10 m
  for (const char* v : {"clone", "15-deg-left"}) {
    const std::string f = std::string("VKITTI2/Scene01/") + v + "/frames/";
    t.image(f + "rgb/Camera_0/rgb_00000.jpg", 1);
    t.image(f + "rgb/Camera_1/rgb_00000.jpg", 2);
    t.raw16(f + "depth/Camera_0/depth_00000.png", depth);
    t.raw16(f + "depth/Camera_1/depth_00000.png", depth);
  }
  const std::string root = t.path("VKITTI2");
  auto ds = make_vkitti2(root);
  ASSERT_EQ(ds->size(), 2u);
  EXPECT_EQ(ds->sample(0).left, root + "/Scene01/15-deg-left/frames/rgb/Camera_0/rgb_00000.jpg");
  EXPECT_EQ(ds->sample(0).right, root + "/Scene01/15-deg-left/frames/rgb/Camera_1/rgb_00000.jpg");
  EXPECT_EQ(ds->sample(0).disp,
            root + "/Scene01/15-deg-left/frames/depth/Camera_0/depth_00000.png");
  EXPECT_EQ(ds->sample(0).disp_right,
            root + "/Scene01/15-deg-left/frames/depth/Camera_1/depth_00000.png");
  const StereoSample s = ds->load(1);
  EXPECT_NEAR(at(s.disp, 1, 1), 0.532725 * 725.0087 / 10.0, 1e-4);
  t.remove("VKITTI2/Scene01/clone/frames/rgb/Camera_1/rgb_00000.jpg");
  expect_dataset_error(
      [&] { make_vkitti2(root); },
      {"vkitti2: no right image for " + root + "/Scene01/clone/frames/rgb/Camera_0/rgb_00000.jpg"});
}

}  // namespace
}  // namespace defom::data
