// Fuzzes the PNG readers of io/formats.h on one file: read_disparity_png16 (KITTI / 256),
// read_disparity_png8 (Middlebury) and read_image_rgb. Each must either succeed with a
// consistent result or throw FormatError naming the file; nothing else may escape.
// OpenCV/libpng are prebuilt, so coverage guidance and sanitizers cover our code around them.
#include <opencv2/core.hpp>
#include <string>

#include "fuzz_util.h"
#include "io/formats.h"

namespace {

void write_seeds(const std::string& dir) {
  cv::Mat disp(6, 8, CV_32FC1);
  for (int i = 0; i < 48; ++i) disp.at<float>(i / 8, i % 8) = i % 5 == 0 ? 0.0f : 3.7f * i;
  defom::io::write_disparity_png16(dir + "/kitti16.png", disp, 256.0);
  cv::Mat g8(5, 7, CV_8UC1);
  for (int i = 0; i < 35; ++i) g8.at<uint8_t>(i / 7, i % 7) = static_cast<uint8_t>(i * 7);
  defom::io::write_png(dir + "/gray8.png", g8);
  cv::Mat rgb8;
  cv::merge(std::vector<cv::Mat>{g8, g8, g8}, rgb8);
  defom::io::write_png(dir + "/gray_as_rgb8.png", rgb8);
  cv::Mat rgba16(4, 3, CV_16UC4, cv::Scalar(1000, 20000, 65535, 300));
  defom::io::write_png(dir + "/rgba16.png", rgba16);
}

// valid must be 1 exactly where disp > 0.
void check_valid(const cv::Mat& disp, const cv::Mat& valid) {
  DEFOM_FUZZ_CHECK(disp.type() == CV_32FC1 && valid.type() == CV_32FC1, "types");
  DEFOM_FUZZ_CHECK(disp.size() == valid.size(), "valid size");
  for (int y = 0; y < disp.rows; ++y) {
    for (int x = 0; x < disp.cols; ++x) {
      const float d = disp.at<float>(y, x), v = valid.at<float>(y, x);
      DEFOM_FUZZ_CHECK(v == (d > 0.0f ? 1.0f : 0.0f), "valid mask disagrees with disp");
    }
  }
}

void expect_named(const defom::io::FormatError& e, const std::string& path) {
  const std::string msg = e.what();
  DEFOM_FUZZ_CHECK(msg.rfind(path + ": ", 0) == 0, msg);
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  defom::fuzz::maybe_write_seeds(write_seeds);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string path = defom::fuzz::scratch_file("in.png");
  defom::fuzz::put_file(path, data, size);
  cv::Mat valid;
  try {
    const cv::Mat d = defom::io::read_disparity_png16(path, 256.0, &valid);
    check_valid(d, valid);
  } catch (const defom::io::FormatError& e) {
    expect_named(e, path);
  }
  try {
    const cv::Mat d = defom::io::read_disparity_png8(path, &valid);
    check_valid(d, valid);
  } catch (const defom::io::FormatError& e) {
    expect_named(e, path);
  }
  try {
    const cv::Mat img = defom::io::read_image_rgb(path);
    DEFOM_FUZZ_CHECK(img.type() == CV_32FC3 && !img.empty(), "image type");
  } catch (const defom::io::FormatError& e) {
    expect_named(e, path);
  }
  return 0;
}
