// The quickstart's before/after comparison: checkpoints on the synthetic TEST split (the
// "things" protocol, through the same evaluate_dataset as defom_eval) and on a real pair with
// ground truth (the Aloe pair of opencv-doc at a chosen scale), beside OpenCV's StereoSGBM.
#pragma once

#include <opencv2/core.hpp>
#include <optional>
#include <ostream>
#include <string>
#include <vector>

#include "eval/metrics.h"
#include "infer/predictor.h"

namespace defom::run {

struct RealPair {
  cv::Mat left, right;  // CV_32FC3 RGB 0..255, resized
  cv::Mat gt;           // CV_32FC1 disparity at the resized scale, 0 = unknown
  std::string name;
};

// Loads left/right and an 8-bit Middlebury-2006-style ground truth (value = disparity, 0 =
// unknown) and resizes all to `scale` (images INTER_AREA; ground truth by nearest neighbour,
// values multiplied by `scale`).
RealPair load_real_pair(const std::string& left, const std::string& right, const std::string& gt8,
                        double scale);

// The protocol used for such a pair: valid = gt > 0, reported Bad 2 (as Middlebury).
eval::Protocol real_pair_protocol(const std::string& display_name);

// OpenCV StereoSGBM (a classical reference) on the pair; invalid matches are 0.
cv::Mat sgbm_disparity(const RealPair& pair, int num_disparities);

struct DemoRow {
  std::string name;
  std::optional<eval::DatasetSummary> synthetic;  // absent when no synthetic split was evaluated
  eval::ImageMetrics real;
};

// Markdown table: method | synthetic EPE, Bad1, Bad2, Bad3 | Aloe EPE, Bad1, Bad2, Bad3.
std::string demo_table(const std::vector<DemoRow>& rows, const std::string& real_name);

}  // namespace defom::run
