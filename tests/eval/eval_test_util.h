// Helpers shared by the evaluation tests.
#pragma once

#include <cstddef>
#include <limits>
#include <opencv2/core.hpp>
#include <vector>

namespace defom::testing {

constexpr float kInf = std::numeric_limits<float>::infinity();
constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

// A one-row CV_32FC1 map with the given values.
inline cv::Mat row(const std::vector<float>& v) {
  cv::Mat m(1, static_cast<int>(v.size()), CV_32FC1);
  for (std::size_t i = 0; i < v.size(); ++i) m.at<float>(0, static_cast<int>(i)) = v[i];
  return m;
}

}  // namespace defom::testing
