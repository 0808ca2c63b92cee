// Decoding of every ground-truth encoding, the .npy reader, and load_sample's checks.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>

#include "datasets_test_util.h"

namespace defom::data {
namespace {

using testing::at;
using testing::expect_dataset_error;
using testing::kH;
using testing::known_disp;
using testing::kW;
using testing::TempTree;

constexpr float kInf = std::numeric_limits<float>::infinity();

SampleFiles files_for(const TempTree& t, const std::string& disp, DispEncoding enc,
                      bool sparse = false) {
  SampleFiles f;
  f.left = t.path("l.png");
  f.right = t.path("r.png");
  f.disp = disp.empty() ? "" : t.path(disp);
  f.encoding = enc;
  f.dataset = "fake";
  f.sparse = sparse;
  return f;
}

// ---- .npy ----------------------------------------------------------------------------------

TEST(Npy, ReadsFloat32AndFloat64) {
  TempTree t;
  cv::Mat a = known_disp();
  t.npy("a.npy", a);
  cv::Mat r = read_npy(t.path("a.npy"));
  ASSERT_EQ(r.type(), CV_32FC1);
  ASSERT_EQ(r.size(), a.size());
  EXPECT_EQ(cv::norm(r, a, cv::NORM_INF), 0.0);

  cv::Mat b;
  a.convertTo(b, CV_64F, 1.0 / 3.0);
  t.npy("b.npy", b);
  r = read_npy(t.path("b.npy"));
  ASSERT_EQ(r.type(), CV_64FC1);
  EXPECT_EQ(cv::norm(r, b, cv::NORM_INF), 0.0);
}

TEST(Npy, ReadsVersion2HeaderAndTrailingUnitAxis) {
  TempTree t;
  cv::Mat a = known_disp(0.125f);
  t.text("v2.npy", TempTree::npy_bytes(a, "", "", "False", 2));
  EXPECT_EQ(cv::norm(read_npy(t.path("v2.npy")), a, cv::NORM_INF), 0.0);
  t.npy("hw1.npy", a, ", 1");
  cv::Mat r = read_npy(t.path("hw1.npy"));
  EXPECT_EQ(r.rows, kH);
  EXPECT_EQ(r.cols, kW);
  EXPECT_EQ(cv::norm(r, a, cv::NORM_INF), 0.0);
}

TEST(Npy, RejectsBadFilesNamingThem) {
  TempTree t;
  const cv::Mat a = known_disp();
  t.text("magic.npy", "NOTNUMPY0123456789");
  expect_dataset_error([&] { read_npy(t.path("magic.npy")); }, {t.path("magic.npy"), "bad magic"});
  t.text("be.npy", TempTree::npy_bytes(a, "", ">f4"));
  expect_dataset_error([&] { read_npy(t.path("be.npy")); }, {"be.npy", "big-endian"});
  t.text("int.npy", TempTree::npy_bytes(a, "", "<i4"));
  expect_dataset_error([&] { read_npy(t.path("int.npy")); }, {"int.npy", "dtype '<i4'"});
  t.text("fortran.npy", TempTree::npy_bytes(a, "", "", "True"));
  expect_dataset_error([&] { read_npy(t.path("fortran.npy")); }, {"fortran.npy", "Fortran"});
  t.npy("3d.npy", a, ", 3");
  expect_dataset_error([&] { read_npy(t.path("3d.npy")); }, {"3d.npy", "not a 2-D map"});
  std::string bytes = TempTree::npy_bytes(a);
  t.text("trunc.npy", bytes.substr(0, bytes.size() - 10));
  expect_dataset_error([&] { read_npy(t.path("trunc.npy")); }, {"trunc.npy", "truncated data"});
  t.text("hdr.npy", bytes.substr(0, 40));
  expect_dataset_error([&] { read_npy(t.path("hdr.npy")); }, {"hdr.npy", "truncated .npy header"});
  expect_dataset_error([&] { read_npy(t.path("missing.npy")); }, {"missing.npy", "no such file"});
  // A shape whose size does not fit the file (huge header claim).
  std::string big = TempTree::npy_bytes(a);
  const auto p = big.find("(16, 24)");
  ASSERT_NE(p, std::string::npos);
  big.replace(p, 8, "(99,999)");  // same length: the header stays well-formed
  t.text("big.npy", big);
  expect_dataset_error([&] { read_npy(t.path("big.npy")); }, {"big.npy", "truncated data"});
}

// ---- encodings -----------------------------------------------------------------------------

TEST(Decode, PfmDenseAndSparseValid) {
  TempTree t;
  cv::Mat d = known_disp();
  d.at<float>(1, 2) = kInf;
  d.at<float>(3, 4) = std::numeric_limits<float>::quiet_NaN();
  d.at<float>(5, 6) = 0.0f;
  t.pfm("d.pfm", d);
  cv::Mat valid;
  cv::Mat r = decode_disparity(t.path("d.pfm"), DispEncoding::Pfm,
                               files_for(t, "d.pfm", DispEncoding::Pfm, false), &valid);
  EXPECT_FLOAT_EQ(at(r, 7, 9), 1.0f + 4.5f + 1.75f);
  EXPECT_TRUE(std::isinf(at(r, 1, 2)));  // values kept, valid says no
  EXPECT_EQ(at(valid, 1, 2), 0.0f);
  EXPECT_EQ(at(valid, 3, 4), 0.0f);
  EXPECT_EQ(at(valid, 5, 6), 1.0f);  // dense: finite is enough
  EXPECT_EQ(at(valid, 0, 0), 1.0f);
  EXPECT_EQ(cv::countNonZero(valid), kW * kH - 2);

  // Sparse: the reference's disp < 1024 (zero and negative values are valid), never non-finite.
  d.at<float>(6, 7) = -3.5f;
  d.at<float>(7, 8) = 1023.5f;
  d.at<float>(8, 9) = 1024.0f;
  d.at<float>(9, 10) = -kInf;
  t.pfm("s.pfm", d);
  decode_disparity(t.path("s.pfm"), DispEncoding::Pfm,
                   files_for(t, "s.pfm", DispEncoding::Pfm, true), &valid);
  EXPECT_EQ(at(valid, 5, 6), 1.0f);  // 0
  EXPECT_EQ(at(valid, 6, 7), 1.0f);  // negative
  EXPECT_EQ(at(valid, 7, 8), 1.0f);
  EXPECT_EQ(at(valid, 8, 9), 0.0f);  // 1024
  EXPECT_EQ(at(valid, 9, 10), 0.0f);
  EXPECT_EQ(at(valid, 1, 2), 0.0f);
  EXPECT_EQ(at(valid, 3, 4), 0.0f);
  EXPECT_EQ(cv::countNonZero(valid), kW * kH - 4);
}

TEST(Decode, Png16Variants) {
  TempTree t;
  cv::Mat d = known_disp();
  d.at<float>(2, 3) = 0.0f;
  t.png16("k.png", d, 256.0);
  t.png16("i.png", d, 100.0);
  t.png16("c.png", d, 32.0);
  cv::Mat valid;
  for (const auto& [file, enc] :
       std::vector<std::pair<std::string, DispEncoding>>{{"k.png", DispEncoding::Png16Kitti},
                                                         {"i.png", DispEncoding::Png16InStereo},
                                                         {"c.png", DispEncoding::Png16CREStereo}}) {
    cv::Mat r = decode_disparity(t.path(file), enc, files_for(t, file, enc), &valid);
    EXPECT_EQ(cv::norm(r, d, cv::NORM_INF), 0.0) << file;
    if (enc == DispEncoding::Png16CREStereo) {
      EXPECT_EQ(cv::countNonZero(valid), kW * kH) << "CREStereo is dense: no mask";
    } else {
      EXPECT_EQ(at(valid, 2, 3), 0.0f) << file;
      EXPECT_EQ(cv::countNonZero(valid), kW * kH - 1) << file;
    }
  }
  // An 8-bit file where 16-bit is expected.
  t.png8("eight.png", cv::Mat(kH, kW, CV_8UC1, cv::Scalar(3)));
  expect_dataset_error(
      [&] {
        decode_disparity(t.path("eight.png"), DispEncoding::Png16Kitti,
                         files_for(t, "eight.png", DispEncoding::Png16Kitti), &valid);
      },
      {"fake: ", "eight.png", "16-bit"});
}

TEST(Decode, Png8Middlebury) {
  TempTree t;
  cv::Mat u(kH, kW, CV_8UC1);
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x) u.at<uchar>(y, x) = static_cast<uchar>(x + y);
  t.png8("d.png", u);
  cv::Mat valid;
  cv::Mat r = decode_disparity(t.path("d.png"), DispEncoding::Png8,
                               files_for(t, "d.png", DispEncoding::Png8), &valid);
  EXPECT_EQ(at(r, 5, 7), 12.0f);
  EXPECT_EQ(at(valid, 0, 0), 0.0f);
  EXPECT_EQ(cv::countNonZero(valid), kW * kH - 1);
}

TEST(Decode, SintelRgbWithOcclusions) {
  TempTree t;
  const float frac = 3.0f / 16384.0f;
  cv::Mat d = known_disp(frac);
  d.at<float>(0, 23) = 300.0f + 0.5f;  // R >= 64: the value needs R*4 beyond 8 bits
  cv::Mat bgr(kH, kW, CV_8UC3);
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x) {
      const double v = d.at<float>(y, x);
      const int r = static_cast<int>(std::floor(v / 4));
      const double rem = v - 4.0 * r;
      const int g = static_cast<int>(std::floor(rem * 64));
      const int b = static_cast<int>(std::lround((rem - g / 64.0) * 16384));
      bgr.at<cv::Vec3b>(y, x) =
          cv::Vec3b(static_cast<uchar>(b), static_cast<uchar>(g), static_cast<uchar>(r));
    }
  bgr.at<cv::Vec3b>(4, 4) = cv::Vec3b(0, 0, 0);  // d = 0: invalid
  t.png8("disparities/s/frame_0001.png", bgr);
  cv::Mat occ(kH, kW, CV_8UC1, cv::Scalar(0));
  occ.at<uchar>(6, 8) = 255;
  t.png8("occlusions/s/frame_0001.png", occ);
  SampleFiles f = files_for(t, "disparities/s/frame_0001.png", DispEncoding::SintelRgb);
  f.mask = t.path("occlusions/s/frame_0001.png");
  cv::Mat valid;
  cv::Mat r = decode_disparity(f.disp, f.encoding, f, &valid);
  EXPECT_NEAR(at(r, 7, 9), 1.0f + 4.5f + 1.75f + frac, 1e-5);
  EXPECT_NEAR(at(r, 0, 23), 300.5f, 1e-5);
  EXPECT_EQ(at(r, 4, 4), 0.0f);
  EXPECT_EQ(at(valid, 4, 4), 0.0f);
  EXPECT_EQ(at(valid, 6, 8), 0.0f);  // occluded
  EXPECT_EQ(cv::countNonZero(valid), kW * kH - 2);
}

TEST(Decode, VKitti2Depth) {
  TempTree t;
  cv::Mat u(kH, kW, CV_16UC1);
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x)
      u.at<std::uint16_t>(y, x) = static_cast<std::uint16_t>(500 + 37 * x + y);
  u.at<std::uint16_t>(1, 1) = 0;
  u.at<std::uint16_t>(2, 2) = 65535;  // 655.35 m: the sky, invalid
  t.raw16("depth.png", u);
  cv::Mat valid;
  cv::Mat r = decode_disparity(t.path("depth.png"), DispEncoding::VKitti2Depth,
                               files_for(t, "depth.png", DispEncoding::VKitti2Depth), &valid);
  const float depth = static_cast<float>((500 + 37 * 5 + 3) / 100.0);
  EXPECT_NEAR(at(r, 3, 5), 0.532725 * 725.0087 / depth, 1e-4);
  EXPECT_EQ(at(r, 1, 1), 0.0f);
  EXPECT_EQ(at(r, 2, 2), 0.0f);
  EXPECT_EQ(cv::countNonZero(valid), kW * kH - 2);
}

TEST(Decode, FallingThingsDepthWithCameraSettings) {
  TempTree t;
  cv::Mat u(kH, kW, CV_16UC1);
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x)
      u.at<std::uint16_t>(y, x) = static_cast<std::uint16_t>(2000 + 100 * x + y);
  u.at<std::uint16_t>(0, 1) = 0;  // -> inf, invalid
  t.raw16("s/000000.left.depth.png", u);
  const double fx = 768.1605834960938;
  nlohmann::json j = {{"camera_settings",
                       {{{"name", "Left"}, {"intrinsic_settings", {{"fx", fx}, {"fy", fx}}}},
                        {{"name", "Right"}, {"intrinsic_settings", {{"fx", 1.0}}}}}}};
  t.text("s/_camera_settings.json", j.dump(1));
  SampleFiles f = files_for(t, "s/000000.left.depth.png", DispEncoding::FallingThingsDepth);
  f.meta = t.path("s/_camera_settings.json");
  cv::Mat valid;
  cv::Mat r = decode_disparity(f.disp, f.encoding, f, &valid);
  EXPECT_NEAR(at(r, 2, 3), fx * 600.0 / (2000 + 300 + 2), 1e-4);
  EXPECT_TRUE(std::isinf(at(r, 0, 1)));
  EXPECT_EQ(at(valid, 0, 1), 0.0f);
  EXPECT_EQ(cv::countNonZero(valid), kW * kH - 1);

  t.text("s/_camera_settings.json", R"({"camera_settings": [{"name": "Left"}]})");
  expect_dataset_error([&] { decode_disparity(f.disp, f.encoding, f, &valid); },
                       {"fake: ", "_camera_settings.json", "intrinsic_settings.fx"});
  t.text("s/_camera_settings.json", "{not json");
  expect_dataset_error([&] { decode_disparity(f.disp, f.encoding, f, &valid); },
                       {"_camera_settings.json", "invalid JSON"});
}

TEST(Decode, TartanAirAndBoosterNpy) {
  TempTree t;
  cv::Mat depth = known_disp();
  depth.at<float>(1, 2) = 0.0f;
  t.npy("depth.npy", depth);
  cv::Mat valid;
  cv::Mat r = decode_disparity(t.path("depth.npy"), DispEncoding::TartanAirNpy,
                               files_for(t, "depth.npy", DispEncoding::TartanAirNpy), &valid);
  EXPECT_FLOAT_EQ(at(r, 7, 9), 80.0f / (1.0f + 4.5f + 1.75f));
  EXPECT_EQ(at(valid, 1, 2), 0.0f);
  EXPECT_EQ(cv::countNonZero(valid), kW * kH - 1);

  cv::Mat disp = known_disp();
  disp.at<float>(3, 3) = 0.0f;
  cv::Mat disp64;
  disp.convertTo(disp64, CV_64F);
  t.npy("disp.npy", disp64);
  r = decode_disparity(t.path("disp.npy"), DispEncoding::BoosterNpy,
                       files_for(t, "disp.npy", DispEncoding::BoosterNpy, true), &valid);
  ASSERT_EQ(r.type(), CV_32FC1);
  EXPECT_EQ(cv::norm(r, disp, cv::NORM_INF), 0.0);
  EXPECT_EQ(at(valid, 3, 3), 0.0f);
  EXPECT_EQ(cv::countNonZero(valid), kW * kH - 1);
}

TEST(Decode, KenBurnsExrWithMetadata) {
  TempTree t;
  ensure_openexr_enabled();
  cv::Mat depth = known_disp(10.0f);
  depth.at<float>(0, 0) = kInf;  // -> disparity 0, invalid
  ASSERT_TRUE(cv::imwrite(t.prepare("s/00001-bl-depth.exr"), depth));
  t.text("s/00001-meta.json", R"({"fltFov": 60.0, "intCount": 2})");
  SampleFiles f = files_for(t, "s/00001-bl-depth.exr", DispEncoding::KenBurnsExr);
  f.meta = t.path("s/00001-meta.json");
  cv::Mat valid;
  cv::Mat r = decode_disparity(f.disp, f.encoding, f, &valid);
  const double focal = 0.5 * 512 * std::tan(std::acos(-1.0) / 2 - 0.5 * 60 * std::acos(-1.0) / 180);
  EXPECT_NEAR(focal, 443.40500673763256, 1e-9);
  EXPECT_NEAR(at(r, 2, 3), focal * 40.0 / (11.0 + 1.5 + 0.5), 1e-3);
  EXPECT_EQ(at(r, 0, 0), 0.0f);
  EXPECT_EQ(at(valid, 0, 0), 0.0f);
  EXPECT_EQ(cv::countNonZero(valid), kW * kH - 1);

  t.text("s/00001-meta.json", R"({"intCount": 2})");
  expect_dataset_error([&] { decode_disparity(f.disp, f.encoding, f, &valid); },
                       {"00001-meta.json", "fltFov"});
}

// ---- load_sample ---------------------------------------------------------------------------

TEST(LoadSample, ImagesRgbDisparityRightViewAndMask) {
  TempTree t;
  t.image("l.png", 1);
  t.image("r.png", 2);
  t.pfm("d0.pfm", known_disp());
  t.pfm("d1.pfm", known_disp(2.0f));
  cv::Mat mask(kH, kW, CV_8UC1, cv::Scalar(255));
  mask.at<uchar>(1, 1) = 128;
  mask.at<uchar>(2, 2) = 0;
  t.png8("mask.png", mask);
  SampleFiles f = files_for(t, "d0.pfm", DispEncoding::Pfm, true);
  f.disp_right = t.path("d1.pfm");
  f.mask = t.path("mask.png");
  StereoSample s = load_sample(f);
  ASSERT_EQ(s.left.type(), CV_32FC3);
  const cv::Vec3b expect = TempTree::rgb_at(3, 5, 1);
  const cv::Vec3f got = s.left.at<cv::Vec3f>(3, 5);
  EXPECT_EQ(got[0], expect[0]);  // R first
  EXPECT_EQ(got[1], expect[1]);
  EXPECT_EQ(got[2], expect[2]);
  EXPECT_EQ(s.right.at<cv::Vec3f>(0, 0)[0], TempTree::rgb_at(0, 0, 2)[0]);
  EXPECT_EQ(cv::norm(s.disp, known_disp(), cv::NORM_INF), 0.0);
  EXPECT_EQ(cv::norm(s.disp_right, known_disp(2.0f), cv::NORM_INF), 0.0);
  ASSERT_EQ(s.mask.type(), CV_32FC1);
  EXPECT_EQ(at(s.mask, 1, 1), 128.0f);
  EXPECT_EQ(at(s.mask, 2, 2), 0.0f);
  EXPECT_EQ(cv::countNonZero(s.valid), kW * kH);  // mask not applied

  f.valid_nocc_only = true;  // MiddEval3 training
  s = load_sample(f);
  EXPECT_EQ(at(s.valid, 1, 1), 0.0f);
  EXPECT_EQ(at(s.valid, 2, 2), 0.0f);
  EXPECT_EQ(cv::countNonZero(s.valid), kW * kH - 2);

  SampleFiles none = files_for(t, "", DispEncoding::None);
  s = load_sample(none);
  EXPECT_TRUE(s.disp.empty());
  EXPECT_TRUE(s.valid.empty());
  EXPECT_TRUE(s.disp_right.empty());
}

TEST(LoadSample, SizeMismatchNamesBothFilesAndSizes) {
  TempTree t;
  t.image("l.png", 1);
  t.image("r.png", 2);
  t.pfm("small.pfm", known_disp(0.0f, 20, kH));
  SampleFiles f = files_for(t, "small.pfm", DispEncoding::Pfm);
  expect_dataset_error([&] { load_sample(f); },
                       {"fake: ", t.path("l.png"), "24x16", t.path("small.pfm"), "20x16"});
  t.image("r.png", 2, kW, 10);
  expect_dataset_error([&] { load_sample(f); }, {t.path("r.png"), "24x10"});
  t.image("r.png", 2);
  t.pfm("ok.pfm", known_disp());
  f = files_for(t, "ok.pfm", DispEncoding::Pfm);
  f.disp_right = t.path("small.pfm");
  expect_dataset_error([&] { load_sample(f); }, {"size mismatch", t.path("small.pfm")});
  f.disp_right.clear();
  t.png8("m.png", cv::Mat(3, 3, CV_8UC1, cv::Scalar(255)));
  f.mask = t.path("m.png");
  expect_dataset_error([&] { load_sample(f); }, {"size mismatch", t.path("m.png"), "3x3"});
}

TEST(LoadSample, CorruptAndMissingFilesBecomeDatasetErrors) {
  TempTree t;
  t.image("l.png", 1);
  t.text("r.png", "\x89PNG garbage that is not an image");
  t.pfm("d.pfm", known_disp());
  SampleFiles f = files_for(t, "d.pfm", DispEncoding::Pfm);
  expect_dataset_error([&] { load_sample(f); }, {"fake: ", t.path("r.png")});
  t.image("r.png", 2);
  t.text("d.pfm", "Pf\n24 16\n-1\nshort");
  expect_dataset_error([&] { load_sample(f); }, {"fake: ", t.path("d.pfm"), "truncated"});
  t.remove("d.pfm");
  expect_dataset_error([&] { load_sample(f); }, {"fake: ", t.path("d.pfm")});
  t.remove("l.png");
  expect_dataset_error([&] { load_sample(f); }, {"fake: ", t.path("l.png")});
}

}  // namespace
}  // namespace defom::data
