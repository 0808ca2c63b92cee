// Helpers of the dataset tests: fake dataset trees in unique temporary folders, written with the
// encodings the real datasets use (independently of the readers under test).
#pragma once

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "data/datasets.h"
#include "io/formats.h"
#include "test_util.h"

namespace defom::data::testing {

namespace fs = std::filesystem;

constexpr int kW = 24;
constexpr int kH = 16;

// A unique temporary folder (the suite's TempDir), removed with its contents at the end of the
// test, with helpers that write dataset files into it.
class TempTree {
 public:
  TempTree() : root_(dir_.str()) {}

  const std::string& root() const { return root_; }
  std::string path(const std::string& rel) const { return root_ + "/" + rel; }

  std::string prepare(const std::string& rel) const {
    const std::string p = path(rel);
    fs::create_directories(fs::path(p).parent_path());
    return p;
  }
  void mkdir(const std::string& rel) const { fs::create_directories(path(rel)); }
  void remove(const std::string& rel) const { fs::remove(path(rel)); }
  bool exists(const std::string& rel) const { return fs::exists(path(rel)); }

  // An 8-bit RGB image whose pixel (y, x) is rgb_at(y, x, seed); written BGR by OpenCV (PNG or,
  // by extension, JPEG).
  void image(const std::string& rel, int seed = 0, int w = kW, int h = kH) const {
    cv::Mat bgr(h, w, CV_8UC3);
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        const cv::Vec3b rgb = rgb_at(y, x, seed);
        bgr.at<cv::Vec3b>(y, x) = cv::Vec3b(rgb[2], rgb[1], rgb[0]);
      }
    ASSERT_TRUE(cv::imwrite(prepare(rel), bgr)) << rel;
  }
  static cv::Vec3b rgb_at(int y, int x, int seed) {
    return cv::Vec3b(static_cast<uchar>((x * 10 + seed) % 256),
                     static_cast<uchar>((y * 10 + 3) % 256),
                     static_cast<uchar>((seed * 7 + 50) % 256));
  }

  void pfm(const std::string& rel, const cv::Mat& m) const { io::write_pfm(prepare(rel), m); }
  // 16-bit PNG of round(d * scale).
  void png16(const std::string& rel, const cv::Mat& d, double scale) const {
    cv::Mat u(d.size(), CV_16UC1);
    for (int y = 0; y < d.rows; ++y)
      for (int x = 0; x < d.cols; ++x)
        u.at<std::uint16_t>(y, x) =
            static_cast<std::uint16_t>(std::lround(d.at<float>(y, x) * scale));
    ASSERT_TRUE(cv::imwrite(prepare(rel), u)) << rel;
  }
  void raw16(const std::string& rel, const cv::Mat& u16) const {
    ASSERT_TRUE(cv::imwrite(prepare(rel), u16)) << rel;
  }
  void png8(const std::string& rel, const cv::Mat& u8) const {
    ASSERT_TRUE(cv::imwrite(prepare(rel), u8)) << rel;
  }
  void text(const std::string& rel, const std::string& content) const {
    std::ofstream out(prepare(rel), std::ios::binary);
    out << content;
  }
  void touch(const std::string& rel) const { text(rel, ""); }

  // A .npy file (version 1.0, C order) of a CV_32FC1 or CV_64FC1 map.
  void npy(const std::string& rel, const cv::Mat& m, const std::string& shape_suffix = "") const {
    text(rel, npy_bytes(m, shape_suffix));
  }
  static std::string npy_bytes(const cv::Mat& m, const std::string& shape_suffix = "",
                               const std::string& descr_override = "",
                               const std::string& fortran = "False", int version = 1) {
    const std::string descr =
        !descr_override.empty() ? descr_override : (m.depth() == CV_64F ? "<f8" : "<f4");
    std::string header = "{'descr': '" + descr + "', 'fortran_order': " + fortran + ", 'shape': (" +
                         std::to_string(m.rows) + ", " + std::to_string(m.cols) + shape_suffix +
                         "), }";
    const std::size_t pre = version == 1 ? 10 : 12;
    while ((pre + header.size() + 1) % 64 != 0) header += ' ';
    header += '\n';
    std::string out = "\x93NUMPY";
    out += static_cast<char>(version);
    out += '\0';
    const std::size_t n = header.size();
    out += static_cast<char>(n & 0xff);
    out += static_cast<char>((n >> 8) & 0xff);
    if (version != 1) {
      out += static_cast<char>((n >> 16) & 0xff);
      out += static_cast<char>((n >> 24) & 0xff);
    }
    out += header;
    const cv::Mat c = m.clone();
    out.append(reinterpret_cast<const char*>(c.data), c.total() * c.elemSize());
    return out;
  }

 private:
  defom::testing::TempDir dir_{"data"};
  std::string root_;
};

// d(y, x) = 1 + 0.5 x + 0.25 y + offset (exact in /256, /100 and /32 PNG encodings).
inline cv::Mat known_disp(float offset = 0.0f, int w = kW, int h = kH) {
  cv::Mat d(h, w, CV_32FC1);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) d.at<float>(y, x) = 1.0f + 0.5f * x + 0.25f * y + offset;
  return d;
}

// Expects `fn` to throw DatasetError whose message contains every one of `parts`.
template <typename Fn>
void expect_dataset_error(Fn fn, const std::vector<std::string>& parts) {
  try {
    fn();
    ADD_FAILURE() << "expected DatasetError containing '" << (parts.empty() ? "" : parts[0]) << "'";
  } catch (const DatasetError& e) {
    const std::string msg = e.what();
    for (const std::string& p : parts)
      EXPECT_NE(msg.find(p), std::string::npos) << "message: " << msg << "\nmissing: " << p;
  }
}

inline float at(const cv::Mat& m, int y, int x) { return m.at<float>(y, x); }

// The sample decoded its disparity, equal to `expected`.
inline void expect_disp(const StereoSample& s, const cv::Mat& expected) {
  ASSERT_FALSE(s.disp.empty()) << s.files.left;
  EXPECT_LE(cv::norm(s.disp, expected, cv::NORM_INF), 1e-6) << s.files.disp;
}

}  // namespace defom::data::testing
