#include "util/cv_maps.h"

#include <stdexcept>

namespace defom::util {

cv::Mat as_float_map(const cv::Mat& m, const std::string& what) {
  if (m.empty()) throw std::invalid_argument(what + ": empty map");
  if (m.dims != 2 || m.channels() != 1 || (m.depth() != CV_32F && m.depth() != CV_64F))
    throw std::invalid_argument(what + ": expected a single-channel CV_32F or CV_64F map");
  if (m.depth() == CV_32F) return m;
  cv::Mat f;
  m.convertTo(f, CV_32F);
  return f;
}

cv::Mat as_binary_mask(const cv::Mat& m, const cv::Size& size, const std::string& what) {
  if (m.empty()) return {};
  if (m.dims != 2 || m.channels() != 1)
    throw std::invalid_argument(what + ": expected a single-channel mask");
  if (m.size() != size) {
    throw std::invalid_argument(what + ": size " + std::to_string(m.cols) + "x" +
                                std::to_string(m.rows) + " differs from the disparity's " +
                                std::to_string(size.width) + "x" + std::to_string(size.height));
  }
  cv::Mat out;
  if (m.depth() == CV_32F || m.depth() == CV_64F) {
    cv::compare(m, 0.5, out, cv::CMP_GE);  // NaN compares false: not set
  } else {
    cv::compare(m, 0, out, cv::CMP_NE);
  }
  return out / 255;
}

}  // namespace defom::util
