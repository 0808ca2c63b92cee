// defom_infer as a process (the RAFT-Stereo baseline with the FILL.md weights, two iterations,
// on the 64x96 pairs of the shared synthetic set): one pair, a folder and a glob of pairs,
// --scale, --no-png; with --calib the depth files (against Z = fx B / (d + doffs) of the
// disparity written beside them), the PLY (header, point count, points), the left-right
// confidence and the rectified rig; a raw OpenCV rig with --raw-frame; and the refusals.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <regex>
#include <string>
#include <vector>

#include "apps/apps_test_util.h"
#include "io/formats.h"

namespace fs = std::filesystem;
using namespace defom::testing;
using Args = std::vector<std::string>;

namespace {

Args tiny() { return {"--config", shared_set().config, "--fill-deterministic"}; }
Args pair0() {
  return {"--left", shared_test_file("left", 0), "--right", shared_test_file("right", 0)};
}

// A Middlebury calib.txt for the 96x64 pairs: fx 80 px, doffs = cx1 - cx0 = 2 px, 120 mm.
std::string write_calib(const TempDir& dir) {
  return dir.write("calib.txt",
                   "cam0=[80 0 47.5; 0 80 31.5; 0 0 1]\ncam1=[80 0 49.5; 0 80 31.5; 0 0 1]\n"
                   "doffs=2\nbaseline=120\nwidth=96\nheight=64\nndisp=32\n");
}

// The binary little-endian PLY's vertex count and its points (x y z float, r g b uchar).
struct Ply {
  long vertices = -1;
  std::vector<cv::Vec3f> xyz;
  std::string header;
};
Ply read_ply(const std::string& path) {
  Ply p;
  const std::string s = slurp(path);
  const auto end = s.find("end_header\n");
  if (end == std::string::npos) return p;
  p.header = s.substr(0, end + 11);
  const auto v = p.header.find("element vertex ");
  if (v == std::string::npos) return p;
  p.vertices = std::stol(p.header.substr(v + 15));
  const size_t stride = 3 * 4 + 3;
  if (s.size() != p.header.size() + stride * size_t(p.vertices)) return p;
  for (long i = 0; i < p.vertices; ++i) {
    cv::Vec3f q;
    std::memcpy(&q[0], s.data() + p.header.size() + stride * i, 12);
    p.xyz.push_back(q);
  }
  return p;
}

}  // namespace

TEST(CliInfer, OnePairWritesTheDisparityAndItsPicture) {
  REQUIRE_SHARED_SET();
  TempDir tmp("cli_infer");
  const std::string pfm = tmp.file("out/d.pfm");
  // The pair as it is, with --iters 1 and --no-png, and at --scale 0.5.
  const auto runs = run_binaries(
      {{"defom_infer", tiny() + pair0() + Args{"--out", pfm}},
       {"defom_infer",
        tiny() + pair0() + Args{"--out", tmp.file("i1/d.pfm"), "--iters", "1", "--no-png"}},
       {"defom_infer", tiny() + pair0() + Args{"--out", tmp.file("s/d.pfm"), "--scale", "0.5"}}});
  ProcResult r = runs[0];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(r.err, "1 pair(s), 2 iterations (0 scale updates)")) << r.describe();
  EXPECT_TRUE(Contains(r.err, "-> " + pfm)) << r.describe();
  const cv::Mat d = defom::io::read_pfm(pfm);
  ASSERT_EQ(d.size(), cv::Size(96, 64));
  double lo, hi;
  cv::minMaxLoc(d, &lo, &hi);
  EXPECT_TRUE(std::isfinite(lo) && std::isfinite(hi));
  EXPECT_LT(lo, hi);  // a map, not a constant
  ASSERT_TRUE(exists(tmp.file("out/d.png")));
  EXPECT_EQ(defom::io::read_image_rgb(tmp.file("out/d.png")).size(), cv::Size(96, 64));

  // --iters changes the prediction; --no-png writes the PFM only; --scale resizes first.
  r = runs[1];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(r.err, "1 iterations")) << r.describe();
  EXPECT_FALSE(exists(tmp.file("i1/d.png")));
  EXPECT_FALSE(defom::testing::SameBytes(tmp.file("i1/d.pfm"), pfm));
  r = runs[2];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_EQ(defom::io::read_pfm(tmp.file("s/d.pfm")).size(), cv::Size(48, 32));
}

TEST(CliInfer, FolderAndGlobWriteOneDisparityPerFrame) {
  REQUIRE_SHARED_SET();
  TempDir tmp("cli_infer_folder");
  for (int k = 0; k < 2; ++k) {
    fs::create_directories(tmp.file("L"));
    fs::create_directories(tmp.file("R"));
    fs::copy_file(shared_test_file("left", k), tmp.file("L/f" + std::to_string(k) + ".png"));
    fs::copy_file(shared_test_file("right", k), tmp.file("R/f" + std::to_string(k) + ".png"));
  }
  // The folders; the first pair alone; two globs.
  const auto runs =
      run_binaries({{"defom_infer", tiny() + Args{"--left", tmp.file("L"), "--right", tmp.file("R"),
                                                  "--out", tmp.file("out")}},
                    {"defom_infer", tiny() + pair0() + Args{"--out", tmp.file("one.pfm")}},
                    {"defom_infer",
                     tiny() + Args{"--left", tmp.file("L/f*.png"), "--right", tmp.file("R/f*.png"),
                                   "--out", tmp.file("glob"), "--no-png"}}});
  ProcResult r = runs[0];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(r.err, "2 pair(s)")) << r.describe();
  EXPECT_TRUE(Contains(r.err, "[2/2] " + tmp.file("L/f1.png"))) << r.describe();
  EXPECT_TRUE(Contains(r.err, "ETA")) << r.describe();
  for (const char* f : {"f0_disp.pfm", "f0_disp.png", "f1_disp.pfm", "f1_disp.png"})
    EXPECT_TRUE(exists(tmp.file(std::string("out/") + f))) << f;
  // Frame 0 of the folder is the single-pair prediction of the same images.
  r = runs[1];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(defom::testing::SameBytes(tmp.file("one.pfm"), tmp.file("out/f0_disp.pfm")));
  // Two globs pair in sorted order as well.
  r = runs[2];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(defom::testing::SameBytes(tmp.file("glob/f1_disp.pfm"), tmp.file("out/f1_disp.pfm")));
  EXPECT_FALSE(exists(tmp.file("glob/f1_disp.png")));
}

TEST(CliInfer, CalibratedDepthCloudAndConfidence) {
  REQUIRE_SHARED_SET();
  TempDir tmp("cli_infer_calib");
  const std::string calib = write_calib(tmp);
  const std::string o = tmp.file("out/");
  const ProcResult r = run_binary(
      "defom_infer", tiny() + pair0() +
                         Args{"--out", o + "d.pfm", "--calib", calib, "--depth", o + "z.pfm",
                              "--depth", o + "z.png", "--cloud", o + "c.ply", "--cloud-preview",
                              o + "top.png", "--max-depth", "2.5", "--confidence",
                              "--min-confidence", "0.2", "--save-rectified", tmp.file("rect")});
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(r.err, "calibration: ")) << r.describe();
  EXPECT_TRUE(Contains(r.err, "already rectified")) << r.describe();
  EXPECT_TRUE(Contains(r.err, "left-right check")) << r.describe();
  const cv::Mat d = defom::io::read_pfm(o + "d.pfm"), z = defom::io::read_pfm(o + "z.pfm");
  const cv::Mat mm = defom::io::read_disparity_png16(o + "z.png", 1.0);
  const cv::Mat conf = defom::io::read_pfm(o + "d_conf.pfm");
  ASSERT_EQ(z.size(), d.size());
  ASSERT_EQ(mm.size(), d.size());
  ASSERT_EQ(conf.size(), d.size());
  // Depth in metres from the disparity written beside it; the PNG in millimetres, 0 = invalid.
  long finite = 0, kept = 0;
  std::vector<float> kept_z;  // row-major, as the cloud lists its points
  for (int i = 0; i < int(d.total()); ++i) {
    const double den = d.at<float>(i) + 2.0;
    const float c = conf.at<float>(i);
    EXPECT_TRUE(c >= 0.0f && c <= 1.0f) << c;
    if (den > 0) {
      const double expect = 80 * 0.12 / den;
      ASSERT_NEAR(z.at<float>(i), expect, 1e-5 * expect) << i;
      if (expect * 1000 < 65535) {
        ASSERT_NEAR(mm.at<float>(i), std::round(expect * 1000), 1.0) << i;
      }
      ++finite;
      if (expect <= 2.5 && c >= 0.2f) {
        ++kept;
        kept_z.push_back(z.at<float>(i));
      }
    } else {
      EXPECT_TRUE(std::isinf(z.at<float>(i))) << i;
      EXPECT_EQ(mm.at<float>(i), 0.0f) << i;
    }
  }
  EXPECT_GT(finite, 0);
  // The cloud: the pixels within --max-depth and at least --min-confidence, in metres.
  const Ply ply = read_ply(o + "c.ply");
  EXPECT_TRUE(Contains(ply.header, "format binary_little_endian 1.0\n")) << ply.header;
  EXPECT_TRUE(Contains(ply.header, "comment units metres")) << ply.header;
  EXPECT_EQ(ply.vertices, kept) << ply.header;
  ASSERT_EQ(ply.xyz.size(), kept_z.size()) << "the PLY's size disagrees with its header";
  for (size_t i = 0; i < kept_z.size(); ++i) ASSERT_FLOAT_EQ(ply.xyz[i][2], kept_z[i]) << i;
  EXPECT_TRUE(Contains(r.err, o + "c.ply (" + std::to_string(kept) + " points)")) << r.describe();
  for (const char* f : {"z_color.png", "top.png", "d_conf.png", "d_occ.png", "d.png"})
    EXPECT_TRUE(exists(o + f)) << f;
  // The rectified rig (passed through: the file is already rectified).
  const auto j = nlohmann::json::parse(slurp(tmp.file("rect/rectified.json")));
  EXPECT_DOUBLE_EQ(j["baseline"].get<double>(), 0.12);
  EXPECT_DOUBLE_EQ(j["doffs"].get<double>(), 2.0);
  EXPECT_DOUBLE_EQ(j["fx"].get<double>(), 80.0);
  EXPECT_TRUE(exists(tmp.file("rect/0006_left_rect.png")));
  EXPECT_TRUE(exists(tmp.file("rect/0006_right_rect.png")));
}

TEST(CliInfer, RawOpenCvRigIsRectifiedAndDepthMappedBack) {
  REQUIRE_SHARED_SET();
  TempDir tmp("cli_infer_raw");
  // A raw rig with distortion for the 96x64 images, in OpenCV's FileStorage format.
  {
    cv::FileStorage fs(tmp.file("rig.yml"), cv::FileStorage::WRITE);
    const cv::Mat K = (cv::Mat_<double>(3, 3) << 80, 0, 48, 0, 80, 32, 0, 0, 1);
    const cv::Mat D = (cv::Mat_<double>(1, 5) << -0.1, 0.01, 0, 0, 0);
    const cv::Mat R = cv::Mat::eye(3, 3, CV_64F);
    fs << "image_width" << 96 << "image_height" << 64 << "K1" << K << "D1" << D << "K2" << K << "D2"
       << D << "R" << R << "T" << (cv::Mat_<double>(3, 1) << -0.1, 0, 0);
  }
  const std::string o = tmp.file("out/");
  // The committed OpenCV example is a 1280x720 rig: refused for these images.
  const std::string committed =
      std::string(DEFOM_SOURCE_DIR) + "/tests/data/calib/opencv_stereo.yml";
  const auto runs = run_binaries(
      {{"defom_infer", tiny() + pair0() +
                           Args{"--out", o + "d.pfm", "--calib", tmp.file("rig.yml"), "--depth",
                                o + "z.pfm", "--raw-frame", "--rectify-alpha", "0"}},
       {"defom_infer", tiny() + pair0() +
                           Args{"--out", tmp.file("big/d.pfm"), "--calib", committed, "--depth",
                                tmp.file("big/z.pfm")}}});
  ProcResult r = runs[0];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(r.err, "plumb_bob model, rectified with OpenCV")) << r.describe();
  // OpenCV's rectification of a rig without rotation: doffs 0, the 10 cm baseline.
  const std::smatch m = [&] {
    std::smatch x;
    std::regex_search(r.err, x,
                      std::regex("rectified rig: fx ([0-9.]+) px, .*\\(doffs 0\\), cy "
                                 "[0-9.]+, baseline 0.1 m\n"));
    return x;
  }();
  ASSERT_FALSE(m.empty()) << r.describe();
  const double fx = std::stod(m[1]);
  // Depth of the rectified view: Z = fx * B / d.
  const cv::Mat d = defom::io::read_pfm(o + "d.pfm"), z = defom::io::read_pfm(o + "z.pfm");
  ASSERT_EQ(z.size(), d.size());
  int checked = 0;
  for (int i = 0; i < int(d.total()); ++i) {
    if (!(d.at<float>(i) > 0)) continue;
    const double expect = fx * 0.1 / d.at<float>(i);
    // fx is printed to 6 significant digits.
    ASSERT_NEAR(z.at<float>(i), expect, 1e-5 * expect) << i;
    ++checked;
  }
  EXPECT_GT(checked, 0);
  // The raw-frame depth: on the raw left image's grid.
  ASSERT_TRUE(exists(o + "z_raw.pfm")) << r.describe();
  EXPECT_EQ(defom::io::read_pfm(o + "z_raw.pfm").size(), cv::Size(96, 64));

  // The committed example: the error names the file and the key, and nothing is written.
  r = runs[1];
  EXPECT_EQ(r.exit_code, 1) << r.describe();
  EXPECT_TRUE(Contains(r.err,
                       "opencv_stereo.yml: key 'image_width/image_height': the calibration "
                       "is for 1280x720 images but the images are 96x64"))
      << r.describe();
  EXPECT_FALSE(exists(tmp.file("big/z.pfm")));
}

TEST(CliInfer, RefusalsNameTheProblem) {
  REQUIRE_SHARED_SET();
  TempDir tmp("cli_infer_bad");
  const std::string calib = write_calib(tmp);
  const std::string out = tmp.file("e/d.pfm");
  const std::string i = "defom_infer";
  expect_refusals({
      {i, tiny() + Args{"--out", out}, "defom_infer: error: --left and --right are required"},
      {i,
       tiny() + Args{"--left", tmp.file("nope.png"), "--right", shared_test_file("right", 0),
                     "--out", out},
       tmp.file("nope.png") + ": no such file"},
      {i,
       tiny() + Args{"--left", shared_test_file("left", 0), "--right",
                     shared_set().root + "/FlyingThings3D/frames_finalpass/TEST/A/0000/right",
                     "--out", out},
       "found 1 left image(s) in '" + shared_test_file("left", 0) + "' but 2 right image(s)"},
      {i, tiny() + pair0() + Args{"--out", out, "--depth", tmp.file("z.pfm")}, "need --calib"},
      {i, tiny() + pair0() + Args{"--out", out, "--calib", calib, "--depth", tmp.file("z.tif")},
       "--depth " + tmp.file("z.tif") + ": expected a .pfm or .png file name"},
      {i,
       tiny() + pair0() +
           Args{"--out", out, "--calib", calib, "--cloud", tmp.file("c.ply"), "--min-confidence",
                "0.5"},
       "camera.min_confidence = 0.5 (set at --min-confidence (camera.min_confidence=0.5)): needs "
       "camera.confidence"},
      {i,
       tiny() + pair0() +
           Args{"--out", out, "--calib", tmp.file("missing_calib.txt"), "--depth",
                tmp.file("z.pfm")},
       "missing_calib.txt"},
      {i, tiny() + pair0() + Args{"--out", out, "--scale", "10"}, "--scale"},
      {i, tiny() + pair0() + Args{"--out", out, "--ckpt", tmp.file("w.pth")},
       "give either a checkpoint or --fill-deterministic, not both"},
      {i,
       Args{"--config", shared_set().config} + pair0() +
           Args{"--out", out, "--ckpt", tmp.file("w.pth")},
       tmp.file("w.pth")},
      {i, tiny() + pair0() + Args{"--out", out, "--depht", tmp.file("z.pfm")}, "--depht"},
  });
  EXPECT_FALSE(exists(out));  // refused before any work
}
