// Checked views of the OpenCV maps that the metrics, the colourisation and the DAv2 analysis
// take from callers (disparities, ground truth, masks). Torch-free.
#pragma once

#include <opencv2/core.hpp>
#include <string>

namespace defom::util {

// A non-empty single-channel CV_32F or CV_64F map as CV_32F (the input itself when already
// CV_32F). std::invalid_argument starting with `what` otherwise.
cv::Mat as_float_map(const cv::Mat& m, const std::string& what);

// A mask as CV_8UC1 0/1: CV_32F/CV_64F set where >= 0.5 (NaN: not set), integer types where
// non-zero. An empty mask gives an empty result (= every pixel set). std::invalid_argument
// starting with `what` for several channels or a size other than `size`.
cv::Mat as_binary_mask(const cv::Mat& m, const cv::Size& size, const std::string& what);

}  // namespace defom::util
