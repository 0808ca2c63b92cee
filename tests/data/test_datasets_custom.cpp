// The user datasets of data.custom (custom:<name>): list files and globs, every ground-truth
// format, masks, listing errors naming the list file and line, and the training mix.
#include <gtest/gtest.h>

#include <opencv2/imgcodecs.hpp>

#include "data/datasets.h"
#include "datasets_test_util.h"

using namespace defom;
using namespace defom::data;
using namespace defom::data::testing;

namespace {

// A pair of images and a ground-truth file for sample k of `dir`.
void pair_images(const TempTree& t, const std::string& dir, int k) {
  t.image(dir + "/left/" + std::to_string(k) + ".png", k);
  t.image(dir + "/right/" + std::to_string(k) + ".png", k + 100);
}

DataConfig with_custom(const std::string& name, const CustomDatasetConfig& c) {
  DataConfig d;
  d.custom[name] = c;
  return d;
}

}  // namespace

TEST(CustomDataset, ListFileRelativePathsCommentsAndOrder) {
  TempTree t;
  for (int k = 0; k < 3; ++k) {
    pair_images(t, "rig", k);
    t.pfm("rig/disp/" + std::to_string(k) + ".pfm", known_disp(static_cast<float>(k)));
  }
  // Paths relative to the list file; '#' comments and blank lines; the file's order is kept.
  t.text("rig/lists/train.txt",
         "# left right disparity\n"
         "../left/2.png ../right/2.png ../disp/2.pfm   # last first\n"
         "\n"
         "  ../left/0.png\t../right/0.png ../disp/0.pfm\n" +
             t.path("rig/left/1.png") + " ../right/1.png ../disp/1.pfm\n");
  CustomDatasetConfig c;
  c.list = t.path("rig/lists/train.txt");
  auto ds = make_dataset("custom:rig", with_custom("rig", c));
  ASSERT_EQ(ds->size(), 3u);
  EXPECT_EQ(ds->name(), "custom:rig");
  EXPECT_FALSE(ds->sparse());
  EXPECT_EQ(ds->sample(0).left, t.path("rig/lists/../left/2.png"));
  EXPECT_EQ(ds->sample(1).disp, t.path("rig/lists/../disp/0.pfm"));
  EXPECT_EQ(ds->sample(2).left, t.path("rig/left/1.png"));  // absolute as given
  const StereoSample s = ds->load(0);
  EXPECT_FLOAT_EQ(at(s.disp, 3, 5), at(known_disp(2.0f), 3, 5));
  EXPECT_TRUE(s.disp_right.empty());
  EXPECT_EQ(s.files.dataset, "custom:rig");
}

TEST(CustomDataset, ListErrorsNameFileAndLine) {
  TempTree t;
  pair_images(t, "r", 0);
  t.pfm("r/d0.pfm", known_disp());
  CustomDatasetConfig c;
  c.list = t.path("r/list.txt");
  const auto make = [&] { return make_dataset("custom:r", with_custom("r", c)); };
  expect_dataset_error(make, {"custom:r", "list file not found", t.path("r/list.txt")});

  t.text("r/list.txt",
         "# one good line, then a missing right image\n"
         "left/0.png right/0.png d0.pfm\n"
         "left/0.png right/9.png d0.pfm\n");
  expect_dataset_error(make, {"custom:r: ", t.path("r/list.txt") + ":3: ", "no such file",
                              t.path("r/right/9.png"), "right image"});

  t.text("r/list.txt", "left/0.png right/0.png d0.pfm\nleft/0.png right/0.png\n");
  expect_dataset_error(make, {t.path("r/list.txt") + ":2: ", "2 fields, but line 1 has 3"});

  t.text("r/list.txt", "left/0.png\n");
  expect_dataset_error(make,
                       {t.path("r/list.txt") + ":1: ", "expected 'left right [disparity] [mask]'"});

  t.text("r/list.txt", "# nothing\n\n");
  expect_dataset_error(make, {"lists no samples"});

  // Not declared at all.
  expect_dataset_error([&] { return make_dataset("custom:other", with_custom("r", c)); },
                       {"unknown dataset 'custom:other'", "data.custom.other", "declared: r"});
}

TEST(CustomDataset, GlobsPairBySortedOrderAndNameTheFirstUnmatchedFile) {
  TempTree t;
  for (int k = 0; k < 3; ++k) {
    pair_images(t, "g", k);
    t.png16("g/gt/" + std::to_string(k) + ".png", known_disp(static_cast<float>(k)), 256.0);
  }
  CustomDatasetConfig c;
  c.left = t.path("g/left/*.png");
  c.right = t.path("g/right/*.png");
  c.gt = t.path("g/gt/*.png");
  c.disparity = "png16";
  c.sparse = true;
  auto ds = make_dataset("custom:g", with_custom("g", c));
  ASSERT_EQ(ds->size(), 3u);
  EXPECT_TRUE(ds->sparse());
  EXPECT_EQ(ds->sample(2).right, t.path("g/right/2.png"));
  EXPECT_EQ(ds->sample(2).disp, t.path("g/gt/2.png"));
  EXPECT_FLOAT_EQ(at(ds->load(1).disp, 2, 3), at(known_disp(1.0f), 2, 3));

  t.remove("g/right/2.png");
  expect_dataset_error([&] { return make_dataset("custom:g", with_custom("g", c)); },
                       {"matches 3 files but right glob", "matches 2",
                        "left image " + t.path("g/left/2.png") + " has no right file"});
  t.image("g/right/2.png", 3);
  t.png16("g/gt/3.png", known_disp(), 256.0);
  expect_dataset_error([&] { return make_dataset("custom:g", with_custom("g", c)); },
                       {"gt file " + t.path("g/gt/3.png") + " has no left image"});
  c.left = t.path("g/nothing/*.png");
  expect_dataset_error([&] { return make_dataset("custom:g", with_custom("g", c)); },
                       {"left glob", "matches no files"});
}

TEST(CustomDataset, EveryDisparityFormat) {
  TempTree t;
  pair_images(t, "f", 0);
  const cv::Mat d = known_disp();
  cv::Mat holes = d.clone();
  holes.at<float>(1, 2) = 0.0f;

  struct Case {
    std::string format, file;
  };
  t.pfm("f/d.pfm", d);
  t.png16("f/d16.png", holes, 256.0);
  {
    cv::Mat u8;
    cv::Mat rounded = holes.clone();
    for (int y = 0; y < rounded.rows; ++y)
      for (int x = 0; x < rounded.cols; ++x)
        rounded.at<float>(y, x) = std::floor(holes.at<float>(y, x));
    rounded.convertTo(u8, CV_8U);
    t.png8("f/d8.png", u8);
  }
  t.npy("f/d.npy", d);
  ensure_openexr_enabled();
  ASSERT_TRUE(cv::imwrite(t.prepare("f/d.exr"), d));
  for (const Case& k : std::vector<Case>{{"pfm", "d.pfm"},
                                         {"png16", "d16.png"},
                                         {"png8", "d8.png"},
                                         {"npy", "d.npy"},
                                         {"exr", "d.exr"}}) {
    SCOPED_TRACE(k.format);
    t.text("f/list.txt", "left/0.png right/0.png " + k.file + "\n");
    CustomDatasetConfig c;
    c.list = t.path("f/list.txt");
    c.disparity = k.format;
    const StereoSample s = make_dataset("custom:f", with_custom("f", c))->load(0);
    const float expect = k.format == "png8" ? std::floor(at(d, 3, 5)) : at(d, 3, 5);
    EXPECT_FLOAT_EQ(at(s.disp, 3, 5), expect);
    const bool has_hole = k.format == "png16" || k.format == "png8";
    EXPECT_EQ(at(s.valid, 1, 2), has_hole ? 0.0f : 1.0f);
    EXPECT_EQ(at(s.valid, 3, 5), 1.0f);
  }
}

TEST(CustomDataset, DepthToDisparityWithFocalLengthBaselineAndScale) {
  TempTree t;
  pair_images(t, "z", 0);
  // Depth in millimetres: 16-bit PNG; disp = fx * baseline / (value / 1000).
  cv::Mat mm(kH, kW, CV_16UC1, cv::Scalar(2000));
  mm.at<std::uint16_t>(0, 0) = 0;     // no measurement
  mm.at<std::uint16_t>(2, 3) = 4000;  // 4 m
  t.raw16("z/depth.png", mm);
  cv::Mat metres(kH, kW, CV_32FC1, cv::Scalar(2.0f));
  t.npy("z/depth.npy", metres);
  t.touch("z/depth.txt");
  CustomDatasetConfig c;
  c.disparity = "depth";
  c.fx = 500.0;
  c.baseline = 0.12;
  for (const std::string f : {"depth.png", "depth.npy", "depth.txt"}) {
    SCOPED_TRACE(f);
    t.text("z/list.txt", "left/0.png right/0.png " + f + "\n");
    c.list = t.path("z/list.txt");
    c.depth_scale = f == "depth.png" ? 1000.0 : 1.0;
    auto ds = make_dataset("custom:z", with_custom("z", c));
    if (f == "depth.txt") {
      expect_dataset_error([&] { ds->load(0); },
                           {"custom:z", "depth.txt", "unknown depth file type"});
      continue;
    }
    const StereoSample s = ds->load(0);
    EXPECT_FLOAT_EQ(at(s.disp, 5, 5), 500.0f * 0.12f / 2.0f);  // 30 px at 2 m
    if (f == "depth.png") {
      EXPECT_FLOAT_EQ(at(s.disp, 2, 3), 15.0f);
      EXPECT_EQ(at(s.valid, 0, 0), 0.0f);
    }
    EXPECT_EQ(at(s.valid, 5, 5), 1.0f);
  }
}

// data.custom.<name>.calib: the rig from a calibration file, read by the camera's parser, with
// its doffs (Middlebury: disp = fx * baseline / Z - doffs).
TEST(CustomDataset, DepthToDisparityThroughACalibrationFile) {
  TempTree t;
  pair_images(t, "c", 0);
  cv::Mat mm(kH, kW, CV_16UC1, cv::Scalar(2000));  // 2 m everywhere
  t.raw16("c/depth.png", mm);
  t.text("c/list.txt", "left/0.png right/0.png depth.png\n");
  // fx 500, cx0 40, cx1 44 (doffs 4), baseline 120 mm.
  t.text("c/calib.txt",
         "cam0=[500 0 40; 0 500 30; 0 0 1]\ncam1=[500 0 44; 0 500 30; 0 0 1]\ndoffs=4\n"
         "baseline=120\nwidth=" +
             std::to_string(kW) + "\nheight=" + std::to_string(kH) + "\nndisp=64\n");
  CustomDatasetConfig c;
  c.list = t.path("c/list.txt");
  c.disparity = "depth";
  c.depth_scale = 1000.0;
  c.calib = t.path("c/calib.txt");
  const StereoSample s = make_dataset("custom:c", with_custom("c", c))->load(0);
  EXPECT_FLOAT_EQ(at(s.disp, 5, 5), 500.0f * 0.12f / 2.0f - 4.0f);  // 26 px
  EXPECT_EQ(at(s.valid, 5, 5), 1.0f);
  // The sample carries the rig (for the metric depth of predictions).
  ASSERT_TRUE(s.has_rig());
  EXPECT_DOUBLE_EQ(s.rig.fx, 500.0);
  EXPECT_DOUBLE_EQ(s.rig.doffs(), 4.0);
  // A raw calibration (no rectified projections) cannot describe a set of rectified images.
  t.text("c/raw.yml",
         "%YAML:1.0\nK1: !!opencv-matrix\n  rows: 3\n  cols: 3\n  dt: d\n"
         "  data: [500, 0, 40, 0, 500, 30, 0, 0, 1]\n"
         "D1: !!opencv-matrix\n  rows: 1\n  cols: 5\n  dt: d\n  data: [0.1, 0, 0, 0, 0]\n"
         "K2: !!opencv-matrix\n  rows: 3\n  cols: 3\n  dt: d\n"
         "  data: [500, 0, 40, 0, 500, 30, 0, 0, 1]\n"
         "D2: !!opencv-matrix\n  rows: 1\n  cols: 5\n  dt: d\n  data: [0.1, 0, 0, 0, 0]\n"
         "R: !!opencv-matrix\n  rows: 3\n  cols: 3\n  dt: d\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n"
         "T: !!opencv-matrix\n  rows: 3\n  cols: 1\n  dt: d\n  data: [-0.12, 0, 0]\n");
  c.calib = t.path("c/raw.yml");
  expect_dataset_error([&] { make_dataset("custom:c", with_custom("c", c)); },
                       {"custom:c", "raw.yml", "no rectified rig"});
  c.calib = t.path("c/missing.txt");
  expect_dataset_error([&] { make_dataset("custom:c", with_custom("c", c)); },
                       {"custom:c", "missing.txt"});
}

TEST(CustomDataset, MaskRestrictsValidOrIsAnEvaluationRegion) {
  TempTree t;
  pair_images(t, "m", 0);
  t.pfm("m/d.pfm", known_disp());
  cv::Mat mask(kH, kW, CV_8UC1, cv::Scalar(255));
  mask.at<uchar>(4, 4) = 0;
  t.png8("m/mask.png", mask);
  t.text("m/list.txt", "left/0.png right/0.png d.pfm mask.png\n");
  CustomDatasetConfig c;
  c.list = t.path("m/list.txt");
  StereoSample s = make_dataset("custom:m", with_custom("m", c))->load(0);
  EXPECT_EQ(at(s.valid, 4, 4), 0.0f);  // mask_use valid (default)
  EXPECT_EQ(at(s.valid, 4, 5), 1.0f);
  EXPECT_TRUE(s.mask.empty());
  c.mask_use = "noc";
  s = make_dataset("custom:m", with_custom("m", c))->load(0);
  EXPECT_EQ(at(s.valid, 4, 4), 1.0f);
  ASSERT_FALSE(s.mask.empty());
  EXPECT_EQ(at(s.mask, 4, 4), 0.0f);
}

TEST(CustomDataset, InTheTrainingMixWithFolds) {
  TempTree t;
  for (int k = 0; k < 2; ++k) {
    pair_images(t, "a", k);
    t.pfm("a/d" + std::to_string(k) + ".pfm", known_disp());
  }
  t.text("a/list.txt", "left/0.png right/0.png d0.pfm\nleft/1.png right/1.png d1.pfm\n");
  t.text("a/one.txt", "left/1.png right/1.png d1.pfm\n");
  DataConfig d;
  d.custom["a"].list = t.path("a/list.txt");
  d.custom["b"].list = t.path("a/one.txt");
  d.custom["b"].sparse = true;
  auto mix = make_training_mix({"custom:a", "custom:b"}, {3, 1}, d);
  ASSERT_EQ(mix->size(), 7u);
  EXPECT_EQ(mix->name(), "custom:a+custom:b");
  EXPECT_EQ(mix->sample(5).left, t.path("a/left/1.png"));
  EXPECT_FALSE(mix->sample(5).sparse);
  EXPECT_TRUE(mix->sample(6).sparse);
  EXPECT_EQ(mix->sample(6).dataset, "custom:b");
}
