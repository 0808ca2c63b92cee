// Fuzzes the ground-truth decoders of data/datasets.h that read dataset-specific encodings:
// Sintel (RGB-encoded disparity + occlusion mask), VKITTI2 (16-bit depth in cm) and Falling
// Things (16-bit depth + _camera_settings.json). decode_disparity takes paths, so the input is
// split into files in a scratch directory:
//   byte 0      encoding: 0 Sintel, 1 Sintel with occlusion mask, 2 VKITTI2, 3 Falling Things
//   bytes 1-2   n, little endian: length of the side file (mask PNG or JSON), then n bytes of it
//   the rest    the ground-truth PNG
// Invariants: only DatasetError escapes, its message names the dataset; on success disp and
// valid are CV_32FC1 of one size, valid is 0/1 and disp is finite and positive where valid.
#include <cmath>
#include <opencv2/core.hpp>
#include <string>

#include "data/datasets.h"
#include "fuzz_util.h"
#include "io/formats.h"

namespace {

using defom::data::DispEncoding;

std::string png_bytes(const std::string& dir, const cv::Mat& m) {
  const std::string tmp = dir + "/.tmp.png";
  defom::io::write_png(tmp, m);
  const std::string bytes = defom::io::read_file_bytes(tmp);
  std::remove(tmp.c_str());
  return bytes;
}

std::string seed(char mode, const std::string& side, const std::string& main) {
  std::string s(1, mode);
  s += static_cast<char>(side.size() & 0xff);
  s += static_cast<char>((side.size() >> 8) & 0xff);
  return s + side + main;
}

void write_seeds(const std::string& dir) {
  using defom::fuzz::put_file;
  // Sintel: d = R*4 + G/64 + B/16384 (OpenCV order B, G, R).
  cv::Mat sintel(4, 6, CV_8UC3);
  for (int i = 0; i < 24; ++i) sintel.at<cv::Vec3b>(i / 6, i % 6) = cv::Vec3b(i * 9, i * 5, i);
  cv::Mat occ(4, 6, CV_8UC1, cv::Scalar(0));
  occ.at<uint8_t>(1, 2) = 255;
  put_file(dir + "/sintel.bin", seed(0, "", png_bytes(dir, sintel)));
  put_file(dir + "/sintel_occ.bin", seed(1, png_bytes(dir, occ), png_bytes(dir, sintel)));
  cv::Mat depth(5, 4, CV_16UC1);
  for (int i = 0; i < 20; ++i) depth.at<uint16_t>(i / 4, i % 4) = static_cast<uint16_t>(i * 3277);
  put_file(dir + "/vkitti2.bin", seed(2, "", png_bytes(dir, depth)));
  put_file(dir + "/falling_things.bin",
           seed(3,
                R"({"camera_settings":[{"name":"Left","intrinsic_settings":{"fx":768.16,)"
                R"("fy":768.16,"cx":480,"cy":270}}]})",
                png_bytes(dir, depth)));
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  defom::fuzz::maybe_write_seeds(write_seeds);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 3) return -1;  // not an input of this layout: keep it out of the corpus
  const int mode = data[0] % 4;
  const size_t side_len = std::min<size_t>(data[1] | (data[2] << 8), size - 3);
  const uint8_t* main_data = data + 3 + side_len;
  const size_t main_size = size - 3 - side_len;
  const std::string main_path = defom::fuzz::scratch_file("disp.png");
  const std::string side_path =
      defom::fuzz::scratch_file(mode == 3 ? "_camera_settings.json" : "occ.png");
  defom::fuzz::put_file(side_path, data + 3, side_len);
  defom::fuzz::put_file(main_path, main_data, main_size);

  defom::data::SampleFiles f;
  f.dataset = "fuzzset";
  DispEncoding enc = DispEncoding::SintelRgb;
  if (mode == 1) f.mask = side_path;
  if (mode == 2) enc = DispEncoding::VKitti2Depth;
  if (mode == 3) {
    enc = DispEncoding::FallingThingsDepth;
    f.meta = side_path;
  }
  f.encoding = enc;
  f.disp = main_path;
  cv::Mat valid;
  cv::Mat disp;
  try {
    disp = defom::data::decode_disparity(main_path, enc, f, &valid);
  } catch (const defom::data::DatasetError& e) {
    const std::string msg = e.what();
    DEFOM_FUZZ_CHECK(msg.rfind("fuzzset: ", 0) == 0, msg);
    return 0;
  }
  DEFOM_FUZZ_CHECK(disp.type() == CV_32FC1 && valid.type() == CV_32FC1, "types");
  DEFOM_FUZZ_CHECK(disp.size() == valid.size() && !disp.empty(), "sizes");
  for (int y = 0; y < disp.rows; ++y) {
    for (int x = 0; x < disp.cols; ++x) {
      const float v = valid.at<float>(y, x), d = disp.at<float>(y, x);
      DEFOM_FUZZ_CHECK(v == 0.0f || v == 1.0f, "valid is not 0/1");
      if (v == 1.0f) DEFOM_FUZZ_CHECK(std::isfinite(d) && d > 0.0f, "bad valid disparity");
    }
  }
  return 0;
}
