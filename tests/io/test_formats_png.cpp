// Tests of the PNG disparity encodings, the RGB image reader/writer and the file helpers
// (src/io/formats.h).
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <string>
#include <vector>

#include "io/formats.h"
#include "io/formats_test_util.h"
#include "test_util.h"

namespace fs = std::filesystem;
using defom::testing::bits_equal;
using defom::testing::format_error_of;
using defom::testing::has_temp_files;
using defom::testing::slurp;
using defom::testing::TempDir;
using defom::testing::write_raw;
using namespace defom::io;

namespace {

const char* kOpenCvDocData = "/usr/share/doc/opencv-doc/examples/data/";

}  // namespace

// ============================================================================================
// 16-bit PNG disparity
// ============================================================================================

TEST(DisparityPng16, RoundTripWithDivisors) {
  TempDir dir("formats");
  std::mt19937 rng(7);
  for (double divisor : {256.0, 100.0, 32.0}) {
    SCOPED_TRACE(divisor);
    cv::Mat raw(13, 17, CV_16UC1);
    cv::Mat disp(raw.size(), CV_32FC1);
    for (int y = 0; y < raw.rows; ++y) {
      for (int x = 0; x < raw.cols; ++x) {
        const std::uint16_t k = (x + y) % 5 == 0 ? 0 : static_cast<std::uint16_t>(rng() % 65536);
        raw.at<std::uint16_t>(y, x) = k;
        disp.at<float>(y, x) = static_cast<float>(k / divisor);
      }
    }
    raw.at<std::uint16_t>(0, 1) = 65535;
    disp.at<float>(0, 1) = static_cast<float>(65535 / divisor);
    const std::string path = dir.file("disp.png");
    write_disparity_png16(path, disp, divisor);
    const cv::Mat stored = cv::imread(path, cv::IMREAD_UNCHANGED);
    ASSERT_EQ(stored.type(), CV_16UC1);
    EXPECT_EQ(cv::norm(stored, raw, cv::NORM_INF), 0.0);

    cv::Mat valid;
    const cv::Mat back = read_disparity_png16(path, divisor, &valid);
    EXPECT_TRUE(bits_equal(back, disp));
    ASSERT_EQ(valid.type(), CV_32FC1);
    for (int y = 0; y < raw.rows; ++y) {
      for (int x = 0; x < raw.cols; ++x) {
        EXPECT_EQ(valid.at<float>(y, x), raw.at<std::uint16_t>(y, x) > 0 ? 1.f : 0.f);
      }
    }
  }
  EXPECT_FALSE(has_temp_files(dir.path()));
}

TEST(DisparityPng16, ReadsAHandMadeKittiStylePng) {
  TempDir dir("formats");
  cv::Mat raw(2, 3, CV_16UC1);
  raw.at<std::uint16_t>(0, 0) = 0;
  raw.at<std::uint16_t>(0, 1) = 256;
  raw.at<std::uint16_t>(0, 2) = 65535;
  raw.at<std::uint16_t>(1, 0) = 1;
  raw.at<std::uint16_t>(1, 1) = 12800;
  raw.at<std::uint16_t>(1, 2) = 384;
  ASSERT_TRUE(cv::imwrite(dir.file("kitti.png"), raw));
  cv::Mat valid;
  const cv::Mat d = read_disparity_png16(dir.file("kitti.png"), 256.0, &valid);
  EXPECT_EQ(d.at<float>(0, 0), 0.f);
  EXPECT_EQ(d.at<float>(0, 1), 1.f);
  EXPECT_EQ(d.at<float>(0, 2), 65535.f / 256.f);
  EXPECT_EQ(d.at<float>(1, 0), 1.f / 256.f);
  EXPECT_EQ(d.at<float>(1, 1), 50.f);
  EXPECT_EQ(d.at<float>(1, 2), 1.5f);
  EXPECT_EQ(valid.at<float>(0, 0), 0.f);
  EXPECT_EQ(cv::countNonZero(valid), 5);
  // Without a valid mask pointer.
  EXPECT_EQ(read_disparity_png16(dir.file("kitti.png"), 100.0).at<float>(1, 1), 128.f);
}

TEST(DisparityPng16, WriterClampsAndInvalidates) {
  TempDir dir("formats");
  const float inf = std::numeric_limits<float>::infinity();
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const std::vector<float> in = {-1.f, nan, inf, -inf, 1e6f, 0.001f, 0.f, 1.5f, 255.99f, 0.002f};
  const std::vector<int> want = {0, 0, 0, 0, 65535, 0, 0, 384, 65533, 1};
  cv::Mat d(1, static_cast<int>(in.size()), CV_32FC1);
  for (std::size_t i = 0; i < in.size(); ++i) d.at<float>(0, int(i)) = in[i];
  write_disparity_png16(dir.file("c.png"), d);
  const cv::Mat stored = cv::imread(dir.file("c.png"), cv::IMREAD_UNCHANGED);
  ASSERT_EQ(stored.type(), CV_16UC1);
  for (std::size_t i = 0; i < in.size(); ++i) {
    EXPECT_EQ(stored.at<std::uint16_t>(0, int(i)), want[i]) << "input " << in[i];
  }
  // CV_64F input and a file name without the .png extension.
  cv::Mat d64(1, 2, CV_64FC1);
  d64.at<double>(0, 0) = 2.0;
  d64.at<double>(0, 1) = -3.0;
  write_disparity_png16(dir.file("noext"), d64, 32.0);
  const cv::Mat back = read_disparity_png16(dir.file("noext"), 32.0);
  EXPECT_EQ(back.at<float>(0, 0), 2.f);
  EXPECT_EQ(back.at<float>(0, 1), 0.f);
}

TEST(DisparityPng16, RefusesWrongKindsOfPng) {
  TempDir dir("formats");
  ASSERT_TRUE(cv::imwrite(dir.file("u8.png"), cv::Mat(4, 4, CV_8UC1, cv::Scalar(9))));
  EXPECT_FORMAT_ERROR(read_disparity_png16(dir.file("u8.png"), 256.0),
                      "u8.png: expected a 16-bit single-channel PNG disparity map, got a 8-bit "
                      "1-channel");
  ASSERT_TRUE(cv::imwrite(dir.file("u16c3.png"), cv::Mat(4, 4, CV_16UC3, cv::Scalar(9, 9, 9))));
  EXPECT_FORMAT_ERROR(read_disparity_png16(dir.file("u16c3.png"), 256.0), "16-bit 3-channel");
  ASSERT_TRUE(cv::imwrite(dir.file("ok.png"), cv::Mat(4, 4, CV_16UC1, cv::Scalar(9))));
  EXPECT_FORMAT_ERROR(read_disparity_png16(dir.file("ok.png"), 0.0), "invalid disparity divisor");
  EXPECT_FORMAT_ERROR(read_disparity_png16(dir.file("missing.png"), 256.0),
                      "missing.png: no such file");
}

TEST(DisparityPng16, WriterRejectsWrongTypes) {
  TempDir dir("formats");
  const std::string p = dir.file("w.png");
  EXPECT_FORMAT_ERROR(write_disparity_png16(p, cv::Mat(2, 2, CV_8UC1)), "w.png: disparity PNG");
  EXPECT_FORMAT_ERROR(write_disparity_png16(p, cv::Mat(2, 2, CV_32FC3)), "single-channel");
  EXPECT_FORMAT_ERROR(write_disparity_png16(p, cv::Mat()), "empty");
  EXPECT_FORMAT_ERROR(write_disparity_png16(p, cv::Mat(2, 2, CV_32FC1), 0.0), "scale");
  EXPECT_FALSE(fs::exists(p));
}

// ============================================================================================
// 8-bit PNG disparity
// ============================================================================================

TEST(DisparityPng8, ReadsGeneratedFile) {
  TempDir dir("formats");
  cv::Mat raw(9, 31, CV_8UC1);
  for (int y = 0; y < raw.rows; ++y) {
    for (int x = 0; x < raw.cols; ++x) raw.at<std::uint8_t>(y, x) = (y * 31 + x) % 256;
  }
  ASSERT_TRUE(cv::imwrite(dir.file("gt.png"), raw));
  cv::Mat valid;
  const cv::Mat d = read_disparity_png8(dir.file("gt.png"), &valid);
  ASSERT_EQ(d.type(), CV_32FC1);
  ASSERT_EQ(valid.type(), CV_32FC1);
  for (int y = 0; y < raw.rows; ++y) {
    for (int x = 0; x < raw.cols; ++x) {
      EXPECT_EQ(d.at<float>(y, x), float(raw.at<std::uint8_t>(y, x)));
      EXPECT_EQ(valid.at<float>(y, x), raw.at<std::uint8_t>(y, x) > 0 ? 1.f : 0.f);
    }
  }
}

TEST(DisparityPng8, AcceptsGraySavedAsColorRefusesColorAnd16Bit) {
  TempDir dir("formats");
  cv::Mat gray3(3, 3, CV_8UC3, cv::Scalar(42, 42, 42));
  gray3.at<cv::Vec3b>(1, 1) = cv::Vec3b(0, 0, 0);
  ASSERT_TRUE(cv::imwrite(dir.file("g3.png"), gray3));
  cv::Mat valid;
  const cv::Mat d = read_disparity_png8(dir.file("g3.png"), &valid);
  EXPECT_EQ(d.at<float>(0, 0), 42.f);
  EXPECT_EQ(d.at<float>(1, 1), 0.f);
  EXPECT_EQ(cv::countNonZero(valid), 8);

  ASSERT_TRUE(cv::imwrite(dir.file("color.png"), cv::Mat(3, 3, CV_8UC3, cv::Scalar(1, 2, 3))));
  EXPECT_FORMAT_ERROR(read_disparity_png8(dir.file("color.png")),
                      "color.png: expected a gray disparity map");
  ASSERT_TRUE(cv::imwrite(dir.file("u16.png"), cv::Mat(3, 3, CV_16UC1, cv::Scalar(1000))));
  EXPECT_FORMAT_ERROR(read_disparity_png8(dir.file("u16.png")), "use read_disparity_png16");
}

// The Middlebury 2006 Aloe pair shipped by opencv-doc: GT is the full-size disparity itself.
TEST(DisparityPng8, OpenCvDocAloeGroundTruthIsUnscaledDisparity) {
  const std::string gt_path = std::string(kOpenCvDocData) + "aloeGT.png";
  if (!fs::exists(gt_path)) {
    GTEST_SKIP() << gt_path << " is absent (apt-get install opencv-doc)";
  }
  const cv::Mat raw = cv::imread(gt_path, cv::IMREAD_UNCHANGED);
  EXPECT_EQ(raw.type(), CV_8UC1);  // 8-bit grayscale PNG

  cv::Mat valid;
  const cv::Mat gt = read_disparity_png8(gt_path, &valid);
  const cv::Mat left = read_image_rgb(std::string(kOpenCvDocData) + "aloeL.jpg");
  const cv::Mat right = read_image_rgb(std::string(kOpenCvDocData) + "aloeR.jpg");
  EXPECT_EQ(gt.cols, 1282);
  EXPECT_EQ(gt.rows, 1110);
  EXPECT_EQ(gt.size(), left.size());
  EXPECT_EQ(gt.size(), right.size());
  double lo = 0, hi = 0;
  cv::minMaxLoc(gt, &lo, &hi);
  EXPECT_EQ(lo, 0.0);
  EXPECT_EQ(hi, 211.0);
  const double valid_fraction = cv::sum(valid)[0] / double(valid.total());
  EXPECT_GT(valid_fraction, 0.9);
  EXPECT_LT(valid_fraction, 1.0);

  // Mean absolute photometric error of the warp x_r = x - f * GT: smallest at f = 1.
  auto mad = [&](double f) {
    double s = 0;
    long n = 0;
    for (int y = 0; y < gt.rows; ++y) {
      for (int x = 0; x < gt.cols; ++x) {
        const float d = gt.at<float>(y, x);
        if (d <= 0) continue;
        const int xr = static_cast<int>(std::lround(x - f * d));
        if (xr < 0 || xr >= gt.cols) continue;
        const cv::Vec3f a = left.at<cv::Vec3f>(y, x);
        const cv::Vec3f b = right.at<cv::Vec3f>(y, xr);
        s += (std::abs(a[0] - b[0]) + std::abs(a[1] - b[1]) + std::abs(a[2] - b[2])) / 3;
        ++n;
      }
    }
    return s / n;
  };
  const double at1 = mad(1.0);
  EXPECT_LT(at1, 12.0);
  for (double f : {0.5, 0.9, 1.1, 2.0, 1.0 / 3.0, 3.0}) {
    EXPECT_LT(at1 * 1.5, mad(f)) << "scale factor " << f;
  }
}

// ============================================================================================
// Images
// ============================================================================================

TEST(ReadImageRgb, GrayIsReplicated) {
  TempDir dir("formats");
  cv::Mat g(2, 3, CV_8UC1);
  for (int i = 0; i < 6; ++i) g.at<std::uint8_t>(i / 3, i % 3) = std::uint8_t(40 * i);
  ASSERT_TRUE(cv::imwrite(dir.file("g.png"), g));
  const cv::Mat m = read_image_rgb(dir.file("g.png"));
  ASSERT_EQ(m.type(), CV_32FC3);
  for (int i = 0; i < 6; ++i) {
    EXPECT_EQ(m.at<cv::Vec3f>(i / 3, i % 3), cv::Vec3f(40.f * i, 40.f * i, 40.f * i));
  }
}

TEST(ReadImageRgb, ChannelOrderIsRgb) {
  TempDir dir("formats");
  cv::Mat bgr(2, 2, CV_8UC3, cv::Scalar(10, 20, 30));  // B=10 G=20 R=30
  bgr.at<cv::Vec3b>(1, 0) = cv::Vec3b(200, 100, 50);
  ASSERT_TRUE(cv::imwrite(dir.file("c.png"), bgr));
  const cv::Mat m = read_image_rgb(dir.file("c.png"));
  ASSERT_EQ(m.type(), CV_32FC3);
  EXPECT_EQ(m.at<cv::Vec3f>(0, 0), cv::Vec3f(30, 20, 10));
  EXPECT_EQ(m.at<cv::Vec3f>(1, 0), cv::Vec3f(50, 100, 200));
}

TEST(ReadImageRgb, AlphaIsDropped) {
  TempDir dir("formats");
  cv::Mat bgra(2, 2, CV_8UC4, cv::Scalar(1, 2, 3, 128));
  bgra.at<cv::Vec4b>(0, 1) = cv::Vec4b(7, 8, 9, 0);  // fully transparent: color still kept
  ASSERT_TRUE(cv::imwrite(dir.file("a.png"), bgra));
  const cv::Mat m = read_image_rgb(dir.file("a.png"));
  ASSERT_EQ(m.type(), CV_32FC3);
  EXPECT_EQ(m.at<cv::Vec3f>(0, 0), cv::Vec3f(3, 2, 1));
  EXPECT_EQ(m.at<cv::Vec3f>(0, 1), cv::Vec3f(9, 8, 7));
}

TEST(ReadImageRgb, SixteenBitIsScaledTo255) {
  TempDir dir("formats");
  cv::Mat c16(1, 2, CV_16UC3);
  c16.at<cv::Vec3w>(0, 0) = cv::Vec3w(0, 257 * 7, 65535);  // BGR
  c16.at<cv::Vec3w>(0, 1) = cv::Vec3w(257, 514, 32768);
  ASSERT_TRUE(cv::imwrite(dir.file("c16.png"), c16));
  const cv::Mat m = read_image_rgb(dir.file("c16.png"));
  ASSERT_EQ(m.type(), CV_32FC3);
  EXPECT_EQ(m.at<cv::Vec3f>(0, 0), cv::Vec3f(255, 7, 0));
  EXPECT_EQ(m.at<cv::Vec3f>(0, 1), cv::Vec3f(32768.f / 257.f, 2, 1));

  ASSERT_TRUE(cv::imwrite(dir.file("g16.png"), cv::Mat(2, 2, CV_16UC1, cv::Scalar(65535))));
  EXPECT_EQ(read_image_rgb(dir.file("g16.png")).at<cv::Vec3f>(1, 1), cv::Vec3f(255, 255, 255));

  ASSERT_TRUE(
      cv::imwrite(dir.file("a16.png"), cv::Mat(2, 2, CV_16UC4, cv::Scalar(0, 0, 65535, 100))));
  EXPECT_EQ(read_image_rgb(dir.file("a16.png")).at<cv::Vec3f>(0, 0), cv::Vec3f(255, 0, 0));
}

TEST(ReadImageRgb, Jpeg) {
  TempDir dir("formats");
  ASSERT_TRUE(cv::imwrite(dir.file("c.jpg"), cv::Mat(16, 16, CV_8UC3, cv::Scalar(20, 120, 220))));
  const cv::Mat m = read_image_rgb(dir.file("c.jpg"));
  ASSERT_EQ(m.type(), CV_32FC3);
  const cv::Vec3f px = m.at<cv::Vec3f>(8, 8);
  EXPECT_NEAR(px[0], 220, 4);
  EXPECT_NEAR(px[1], 120, 4);
  EXPECT_NEAR(px[2], 20, 4);
}

TEST(ReadImageRgb, BadFiles) {
  TempDir dir("formats");
  EXPECT_FORMAT_ERROR(read_image_rgb(dir.file("missing.png")), "missing.png: no such file");
  EXPECT_FORMAT_ERROR(read_image_rgb(dir.path().string()), "not a regular file");
  write_raw(dir.file("empty.png"), "");
  EXPECT_FORMAT_ERROR(read_image_rgb(dir.file("empty.png")), "empty.png: empty file");
  write_raw(dir.file("garbage.png"), "this is not an image at all, just some text\n");
  EXPECT_FORMAT_ERROR(read_image_rgb(dir.file("garbage.png")), "garbage.png: cannot decode");
}

TEST(ReadImageRgb, TruncatedPngIsRefused) {
  TempDir dir("formats");
  cv::Mat noise(32, 32, CV_8UC3);
  cv::randu(noise, 0, 256);
  ASSERT_TRUE(cv::imwrite(dir.file("full.png"), noise));
  const std::string full = slurp(dir.file("full.png"));
  ASSERT_GT(full.size(), 1000u);
  ASSERT_NO_THROW(read_image_rgb(dir.file("full.png")));
  // Every cut that removes image data (the last 12 bytes are the empty IEND chunk).
  for (std::size_t len = 1; len + 12 < full.size(); len += (len < 100 ? 1 : 37)) {
    SCOPED_TRACE(len);
    write_raw(dir.file("cut.png"), full.substr(0, len));
    EXPECT_FORMAT_ERROR(read_image_rgb(dir.file("cut.png")), "cut.png: cannot decode");
  }
}

TEST(ReadImageRgb, AbsurdPngHeaderIsRefusedBeforeDecoding) {
  TempDir dir("formats");
  std::string png("\x89PNG\r\n\x1a\n", 8);
  png += std::string("\0\0\0\x0d", 4) + "IHDR";
  png += std::string("\x00\x01\x86\xa0\x00\x01\x86\xa0", 8);             // 100000 x 100000
  png += std::string("\x08\x02\x00\x00\x00", 5) + std::string(4, '\0');  // 8-bit RGB, bad CRC
  write_raw(dir.file("huge.png"), png);
  EXPECT_FORMAT_ERROR(read_image_rgb(dir.file("huge.png")), "huge.png: PNG size 100000x100000");
  EXPECT_FORMAT_ERROR(read_disparity_png16(dir.file("huge.png"), 256), "exceeds the limits");
}

TEST(WritePng, RoundTripsAndIsAtomic) {
  TempDir dir("formats");
  cv::Mat a(5, 7, CV_16UC1);
  cv::randu(a, 0, 65536);
  write_png(dir.file("a.png"), a);
  EXPECT_EQ(cv::norm(cv::imread(dir.file("a.png"), cv::IMREAD_UNCHANGED), a, cv::NORM_INF), 0.0);
  cv::Mat b(5, 7, CV_8UC4);
  cv::randu(b, 0, 256);
  write_png(dir.file("sub/b.dat"), b);  // extension does not matter, directories are created
  EXPECT_EQ(cv::norm(cv::imread(dir.file("sub/b.dat"), cv::IMREAD_UNCHANGED), b, cv::NORM_INF),
            0.0);
  EXPECT_FORMAT_ERROR(write_png(dir.file("f.png"), cv::Mat(2, 2, CV_32FC3)),
                      "f.png: PNG needs 8-bit or 16-bit");
  EXPECT_FORMAT_ERROR(write_png(dir.file("f.png"), cv::Mat(2, 2, CV_8UC2)), "1, 3 or 4 channels");
  EXPECT_FORMAT_ERROR(write_png(dir.file("f.png"), cv::Mat()), "empty");
  EXPECT_FALSE(fs::exists(dir.file("f.png")));
  EXPECT_FALSE(has_temp_files(dir.path()));
}

TEST(WriteImageRgb, InverseOfReadImageRgb) {
  TempDir dir("formats");
  cv::Mat u8(6, 5, CV_8UC3);
  cv::randu(u8, 0, 256);
  cv::Mat rgb;
  u8.convertTo(rgb, CV_32F);
  write_image_rgb(dir.file("rgb.png"), rgb);
  EXPECT_TRUE(bits_equal(read_image_rgb(dir.file("rgb.png")), rgb));
  // Saturation and rounding.
  cv::Mat odd(1, 1, CV_32FC3, cv::Scalar(-5, 300.0, 1.6));
  write_image_rgb(dir.file("odd.png"), odd);
  EXPECT_EQ(read_image_rgb(dir.file("odd.png")).at<cv::Vec3f>(0, 0), cv::Vec3f(0, 255, 2));
  EXPECT_FORMAT_ERROR(write_image_rgb(dir.file("x.png"), cv::Mat(2, 2, CV_32FC2)), "x.png");
}

TEST(Helpers, FileExistsAndReadBytes) {
  TempDir dir("formats");
  EXPECT_FALSE(file_exists(dir.file("none")));
  EXPECT_FALSE(file_exists(dir.path().string()));
  write_raw(dir.file("f"), std::string("abc\0def", 7));
  EXPECT_TRUE(file_exists(dir.file("f")));
  EXPECT_EQ(read_file_bytes(dir.file("f")), std::string("abc\0def", 7));
  EXPECT_FORMAT_ERROR(read_file_bytes(dir.file("f"), 3), "exceeds the limit");
  EXPECT_FORMAT_ERROR(read_file_bytes(dir.file("none")), "no such file");
}
