// Fuzzes the PFM reader (io/formats.h): decode_pfm from memory and read_pfm from a file must
// agree (both fail, or both give the same bits), never crash, and fail only with FormatError.
#include <cstring>
#include <limits>
#include <opencv2/core.hpp>
#include <string>

#include "fuzz_util.h"
#include "io/formats.h"

namespace {

void write_seeds(const std::string& dir) {
  using defom::io::encode_pfm;
  cv::Mat one(3, 4, CV_32FC1);
  for (int i = 0; i < 12; ++i) one.at<float>(i / 4, i % 4) = 0.5f * i - 1.0f;
  one.at<float>(1, 1) = std::numeric_limits<float>::infinity();
  cv::Mat three(2, 2, CV_32FC3, cv::Scalar(1.0, -2.5, 3.25));
  defom::fuzz::put_file(dir + "/gray_le.pfm", encode_pfm(one, true));
  defom::fuzz::put_file(dir + "/gray_be.pfm", encode_pfm(one, false));
  defom::fuzz::put_file(dir + "/color_le.pfm", encode_pfm(three, true));
  // Header variants the reader accepts: comments, CRLF, odd spacing.
  std::string body = encode_pfm(one, true);
  body = body.substr(body.size() - 12 * 4);
  defom::fuzz::put_file(dir + "/comments.pfm", "Pf\n# made by fuzz seeds\n4   3\r\n-1\r\n" + body);
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  defom::fuzz::maybe_write_seeds(write_seeds);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string bytes(reinterpret_cast<const char*>(data), size);
  cv::Mat mem, file;
  std::string mem_err, file_err;
  try {
    mem = defom::io::decode_pfm(bytes, "<fuzz>");
  } catch (const defom::io::FormatError& e) {
    mem_err = e.what();
  }
  const std::string path = defom::fuzz::scratch_file("in.pfm");
  defom::fuzz::put_file(path, data, size);
  try {
    file = defom::io::read_pfm(path);
  } catch (const defom::io::FormatError& e) {
    file_err = e.what();
  }
  DEFOM_FUZZ_CHECK(mem_err.empty() == file_err.empty(),
                   "memory: '" + mem_err + "' file: '" + file_err + "'");
  if (!mem_err.empty()) {
    DEFOM_FUZZ_CHECK(mem_err.rfind("<fuzz>: ", 0) == 0, mem_err);
    DEFOM_FUZZ_CHECK(file_err.rfind(path + ": ", 0) == 0, file_err);
    return 0;
  }
  DEFOM_FUZZ_CHECK(mem.type() == file.type() && mem.size() == file.size(), "shape differs");
  DEFOM_FUZZ_CHECK(mem.isContinuous() && file.isContinuous(), "not continuous");
  DEFOM_FUZZ_CHECK(std::memcmp(mem.data, file.data, mem.total() * mem.elemSize()) == 0,
                   "values differ");
  // Whatever was read writes back and reads again bit-exactly.
  const cv::Mat again = defom::io::decode_pfm(defom::io::encode_pfm(mem), "<again>");
  DEFOM_FUZZ_CHECK(std::memcmp(again.data, mem.data, mem.total() * mem.elemSize()) == 0,
                   "round trip differs");
  return 0;
}
