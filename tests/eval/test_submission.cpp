#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <limits>
#include <opencv2/imgcodecs.hpp>
#include <string>

#include "eval/evaluate.h"
#include "eval/metrics.h"
#include "eval/submission.h"
#include "io/dataset_registry.h"
#include "io/formats.h"
#include "test_util.h"

namespace fs = std::filesystem;
using defom::testing::slurp;
using defom::testing::TempDir;
using namespace defom::eval;

namespace {

constexpr float kInf = std::numeric_limits<float>::infinity();
constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

int count_files(const fs::path& dir) {
  int n = 0;
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    if (e.is_regular_file()) ++n;
  }
  return n;
}

cv::Mat map_2x3(float a, float b, float c, float d, float e, float f) {
  cv::Mat m(2, 3, CV_32FC1);
  m.at<float>(0, 0) = a;
  m.at<float>(0, 1) = b;
  m.at<float>(0, 2) = c;
  m.at<float>(1, 0) = d;
  m.at<float>(1, 1) = e;
  m.at<float>(1, 2) = f;
  return m;
}

}  // namespace

TEST(Submission, KittiPng16) {
  TempDir dir("submission");
  const cv::Mat disp = map_2x3(0, 1.5f, 100.25f, -3, kNaN, 255.99f);
  write_kitti_submission(dir.str(), "000000_10", disp);
  const std::string path = (dir.path() / "disp_0" / "000000_10.png").string();
  EXPECT_EQ(kitti_submission_path(dir.str(), "000000_10"), path);
  const cv::Mat raw = cv::imread(path, cv::IMREAD_UNCHANGED);
  ASSERT_EQ(raw.type(), CV_16UC1);
  const std::uint16_t want[6] = {0, 384, 25664, 0, 0, 65533};  // round(d * 256), invalid 0
  for (int i = 0; i < 6; ++i) EXPECT_EQ(raw.at<std::uint16_t>(i / 3, i % 3), want[i]) << i;
  const cv::Mat back = read_kitti_submission(dir.str(), "000000_10");
  ASSERT_EQ(back.type(), CV_32FC1);
  EXPECT_FLOAT_EQ(back.at<float>(0, 1), 1.5f);
  EXPECT_FLOAT_EQ(back.at<float>(0, 2), 100.25f);
  EXPECT_FLOAT_EQ(back.at<float>(1, 2), 65533.f / 256);
  EXPECT_FLOAT_EQ(back.at<float>(1, 0), 0.f);
  EXPECT_EQ(count_files(dir.path()), 1);
  EXPECT_THROW(write_kitti_submission(dir.str(), "../x", disp), std::invalid_argument);
  EXPECT_THROW(write_kitti_submission(dir.str(), "", disp), std::invalid_argument);
  EXPECT_THROW(write_kitti_submission(dir.str(), "a", cv::Mat(2, 2, CV_8UC1)),
               std::invalid_argument);
}

TEST(Submission, MiddleburyPfmAndTime) {
  TempDir dir("submission");
  const cv::Mat disp = map_2x3(0.5f, 12.25f, kInf, kNaN, 300.f, -1.f);
  write_middlebury_submission(dir.str(), "training", 'H', "Adirondack", "DEFOM", disp, 0.255);
  const SubmissionPaths p =
      middlebury_submission_paths(dir.str(), "training", 'H', "Adirondack", "DEFOM");
  EXPECT_EQ(p.disparity, (dir.path() / "trainingH" / "Adirondack" / "disp0DEFOM.pfm").string());
  EXPECT_EQ(p.time, (dir.path() / "trainingH" / "Adirondack" / "timeDEFOM.txt").string());
  EXPECT_EQ(slurp(p.time), "0.255");
  // PFM header: one channel, 3x2, little endian.
  EXPECT_EQ(slurp(p.disparity).compare(0, 3, "Pf\n"), 0);
  const cv::Mat pfm = defom::io::read_pfm(p.disparity);
  ASSERT_EQ(pfm.type(), CV_32FC1);
  EXPECT_EQ(pfm.at<float>(0, 0), 0.5f);  // rows come back top-to-bottom
  EXPECT_EQ(pfm.at<float>(0, 1), 12.25f);
  EXPECT_EQ(pfm.at<float>(0, 2), kInf);
  EXPECT_EQ(pfm.at<float>(1, 0), kInf);  // NaN written as inf = unknown
  EXPECT_EQ(pfm.at<float>(1, 1), 300.f);
  EXPECT_EQ(pfm.at<float>(1, 2), -1.f);
  const SubmissionEntry e =
      read_middlebury_submission(dir.str(), "training", 'H', "Adirondack", "DEFOM");
  EXPECT_DOUBLE_EQ(e.runtime_s, 0.255);
  EXPECT_EQ(e.disparity.at<float>(1, 1), 300.f);
  EXPECT_EQ(count_files(dir.path()), 2);

  write_middlebury_submission(dir.str(), "test", 'F', "Australia", "DEFOM", disp, 2.0);
  EXPECT_EQ(slurp((dir.path() / "testF" / "Australia" / "timeDEFOM.txt").string()), "2.0");

  EXPECT_THROW(write_middlebury_submission(dir.str(), "train", 'H', "A", "M", disp, 1),
               std::invalid_argument);
  EXPECT_THROW(write_middlebury_submission(dir.str(), "training", 'X', "A", "M", disp, 1),
               std::invalid_argument);
  EXPECT_THROW(write_middlebury_submission(dir.str(), "training", 'H', "A", "my method", disp, 1),
               std::invalid_argument);
  EXPECT_THROW(write_middlebury_submission(dir.str(), "training", 'H', "a/b", "M", disp, 1),
               std::invalid_argument);
  EXPECT_THROW(write_middlebury_submission(dir.str(), "training", 'H', "A", "M", disp, -1),
               std::invalid_argument);
  EXPECT_THROW(
      write_middlebury_submission(dir.str(), "training", 'H', "A", "M", disp, std::nan("")),
      std::invalid_argument);
}

TEST(Submission, Eth3dPfmAndRuntime) {
  TempDir dir("submission");
  cv::Mat disp(4, 5, CV_64FC1);
  for (int y = 0; y < 4; ++y) {
    for (int x = 0; x < 5; ++x) disp.at<double>(y, x) = y * 10 + x + 0.5;
  }
  write_eth3d_submission(dir.str(), "delivery_area_1l", disp, 0.1);
  const SubmissionPaths p = eth3d_submission_paths(dir.str(), "delivery_area_1l");
  EXPECT_EQ(p.disparity, (dir.path() / "low_res_two_view" / "delivery_area_1l.pfm").string());
  EXPECT_EQ(p.time, (dir.path() / "low_res_two_view" / "delivery_area_1l.txt").string());
  EXPECT_EQ(slurp(p.time), "runtime 0.1");
  const SubmissionEntry e = read_eth3d_submission(dir.str(), "delivery_area_1l");
  EXPECT_DOUBLE_EQ(e.runtime_s, 0.1);
  ASSERT_EQ(e.disparity.size(), cv::Size(5, 4));
  for (int y = 0; y < 4; ++y) {
    for (int x = 0; x < 5; ++x) {
      EXPECT_EQ(e.disparity.at<float>(y, x), static_cast<float>(y * 10 + x + 0.5)) << y << x;
    }
  }
  EXPECT_EQ(count_files(dir.path()), 2);

  // A malformed runtime file is reported, naming the file.
  { std::ofstream(p.time, std::ios::trunc) << "time 0.1"; }
  try {
    read_eth3d_submission(dir.str(), "delivery_area_1l");
    FAIL() << "expected FormatError";
  } catch (const defom::io::FormatError& err) {
    EXPECT_NE(std::string(err.what()).find("delivery_area_1l.txt"), std::string::npos);
  }
  { std::ofstream(p.time, std::ios::trunc) << "runtime 0.1x"; }
  EXPECT_THROW(read_eth3d_submission(dir.str(), "delivery_area_1l"), defom::io::FormatError);
  EXPECT_THROW(read_eth3d_submission(dir.str(), "missing"), defom::io::FormatError);
  EXPECT_THROW(write_eth3d_submission(dir.str(), "..", disp, 1.0), std::invalid_argument);
}

// Every evaluating row of the dataset registry has a protocol, and the rows that submit say the
// format run_submission writes; the others are refused naming the ones that do.
TEST(Submission, TheRegistrysRowsHaveTheirProtocolAndFormat) {
  for (const defom::DatasetInfo& d : defom::dataset_registry()) {
    SCOPED_TRACE(d.name);
    if (d.evaluates) {
      const auto p =
          defom::eval::protocol_by_name(defom::eval_dataset_name(d.name, defom::MiddleburyRes::H));
      EXPECT_FALSE(p.display_name.empty());
    }
    if (*d.submission) {
      EXPECT_EQ(defom::eval::submission_format(d.name), d.submission);
    } else {
      try {
        defom::eval::submission_format(d.name);
        ADD_FAILURE() << "a format for a dataset without a benchmark";
      } catch (const std::invalid_argument& e) {
        EXPECT_NE(std::string(e.what()).find("kitti12, kitti15, eth3d, middlebury"),
                  std::string::npos)
            << e.what();
      }
    }
  }
}
