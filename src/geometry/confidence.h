// Left-right consistency confidence and its evaluation (torch-free).
//
// The right view's disparity comes from the same matcher run on the mirrored, swapped pair
// (flipped right image as left, flipped left image as right; the result flipped back):
// dR(x) is then the disparity of right pixel x, whose left match is x + dR(x).
// A left pixel is consistent when |dL(x) - dR(x - dL(x))| <= tau.
#pragma once

#include <opencv2/core.hpp>
#include <vector>

namespace defom::geom {

// The pair the second forward runs on: (flip(right), flip(left)).
void mirror_swap(const cv::Mat& left, const cv::Mat& right, cv::Mat& left_m, cv::Mat& right_m);
// The right view's disparity from the disparity predicted on the mirror_swap'ed pair.
cv::Mat right_disparity_from_mirrored(const cv::Mat& disp_mirrored);

struct LRConsistency {
  cv::Mat difference;  // CV_32FC1 |dL(x) - dR(x - dL(x))| (dR linearly interpolated); inf where
                       // x - dL(x) falls outside the right image or a disparity is not finite
  cv::Mat confidence;  // CV_32FC1 exp(-difference) in [0, 1]
  cv::Mat occlusion;   // CV_8UC1 255 where inconsistent (difference > tau), else 0
};

// `disp_left`, `disp_right`: CV_32FC1 of the same size.
LRConsistency lr_consistency(const cv::Mat& disp_left, const cv::Mat& disp_right, double tau = 1.0);

// Sparsification: the mean error of the `fraction` most confident valid pixels, for each
// fraction of `fractions` (e.g. 0.1, 0.2, ..., 1.0). Ties in confidence are broken by pixel
// order. `error`, `confidence`: CV_32FC1; `valid`: CV_8U/CV_32F mask or empty (= finite error).
std::vector<double> sparsification_curve(const cv::Mat& error, const cv::Mat& confidence,
                                         const cv::Mat& valid,
                                         const std::vector<double>& fractions);
// The oracle's curve: pixels ordered by their true error (the lower bound).
std::vector<double> sparsification_oracle(const cv::Mat& error, const cv::Mat& valid,
                                          const std::vector<double>& fractions);
// Area under a curve sampled at `fractions` (trapezoid rule).
double sparsification_area(const std::vector<double>& curve, const std::vector<double>& fractions);
// 0.1, 0.2, ..., 1.0
std::vector<double> default_fractions();

}  // namespace defom::geom
