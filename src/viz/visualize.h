// Pictures of disparities and their errors (torch-free, OpenCV only). All images returned are
// CV_8UC3 in OpenCV's BGR order, ready for io::write_png; every writer here is atomic.
//
// Disparity colours (colorize_disparity):
//  - ColorMap::kTurbo (default): OpenCV's COLORMAP_TURBO (Google's Turbo, 256 entries).
//    d is mapped linearly from [0, max_disp] to the LUT index round(255 · d / max_disp),
//    clamped: d <= 0 gets the first (dark blue) entry, d >= max_disp the last (dark red).
//  - ColorMap::kKitti: the KITTI devkit's false colours (DisparityImage::writeFalseColors,
//    black → blue → red → magenta → green → cyan → yellow → white with the devkit's
//    weights; d = 0 is black like an invalid pixel, as in the devkit), with val = clamp(d /
//    max_disp, 0, 1) like the devkit.
//  Invalid pixels (mask not set, or d not finite) are black (0, 0, 0).
//  The range: [0, max_disp]; when max_disp is not given, auto_max_disparity(): the 99th
//  percentile (nearest rank) of the finite, valid, positive values of the reference map (the
//  ground truth when there is one, else the prediction), or 1 if there are none.
//
// Error colours (colorize_error): the KITTI devkit's log-colour error map
// (DisparityImage::errorImage with log_colors = true): n = min(e / abs_thresh,
// e / (rel_thresh · |gt|)) with e = |pred - gt| (the relative term is left out when
// rel_thresh <= 0 or gt = 0; a non-finite prediction counts as e = inf), coloured by the
// devkit's ten bins [0, 1/16), [1/16, 1/8), ... [8, 16), [16, inf) from dark blue
// (49, 54, 149) to dark red (165, 0, 38) RGB; n = 1 is the outlier boundary (the bin [1, 2)
// starts the warm colours). Valid pixels outside the optional region mask (e.g. occluded
// pixels when the region is "non-occluded") are drawn at half intensity, as the devkit draws
// pixels missing from disp_noc. Invalid pixels are black. The devkit also paints each pixel's
// 3×3 neighbourhood (to make sparse KITTI ground truth visible): `dilate` does the same
// (pixels in raster order, later ones overwrite).
// Defaults abs_thresh 3, rel_thresh 0.05 are KITTI's D1; use e.g. (2, 0) for Middlebury Bad 2.
#pragma once

#include <opencv2/core.hpp>
#include <string>

namespace defom::viz {

enum class ColorMap { kTurbo, kKitti };

// The 99th percentile (or `percentile`) of finite, valid (mask as in metrics.h: CV_32F >= 0.5,
// CV_8U != 0, empty = all) values > 0 of `disp`, by nearest rank; 1 if there are none.
float auto_max_disparity(const cv::Mat& disp, const cv::Mat& valid = {}, double percentile = 99.0);

// `disp`: CV_32FC1 (CV_64FC1 accepted). max_disp <= 0 or not finite: std::invalid_argument.
cv::Mat colorize_disparity(const cv::Mat& disp, float max_disp, const cv::Mat& valid = {},
                           ColorMap map = ColorMap::kTurbo);

// The BGR colour of normalised value t in [0, 1] (clamped) for `map`, as colorize_disparity
// uses for d = t · max_disp.
cv::Vec3b colormap_color(double t, ColorMap map = ColorMap::kTurbo);

struct ErrorMapOptions {
  double abs_thresh = 3.0;
  double rel_thresh = 0.05;
  bool dilate = false;
};

// pred, gt: CV_32FC1; valid: mask of gt validity (empty = finite gt); region: optional mask,
// valid pixels outside it are drawn at half intensity.
cv::Mat colorize_error(const cv::Mat& pred, const cv::Mat& gt, const cv::Mat& valid,
                       const cv::Mat& region = {}, const ErrorMapOptions& opts = {});

// The devkit's colour (BGR) for a normalised error n (see above).
cv::Vec3b error_color(double normalized_error);

// Depth (CV_32FC1, metres; inf/NaN/<= 0 = invalid, black) coloured by inverse depth with the
// Turbo map (near = red, far = blue) over [min_depth, max_depth], with a legend bar on the right
// labelled in metres. min/max <= 0: the 1st/99th percentiles of the valid depths.
cv::Mat colorize_depth(const cv::Mat& depth_m, double min_depth = 0, double max_depth = 0);

// Atomic PNG writers of the above (io::write_png).
void write_disparity_png_color(const std::string& path, const cv::Mat& disp, float max_disp,
                               const cv::Mat& valid = {}, ColorMap map = ColorMap::kTurbo);
void write_error_png(const std::string& path, const cv::Mat& pred, const cv::Mat& gt,
                     const cv::Mat& valid, const cv::Mat& region = {},
                     const ErrorMapOptions& opts = {});
void write_depth_png_color(const std::string& path, const cv::Mat& depth_m, double min_depth = 0,
                           double max_depth = 0);

}  // namespace defom::viz
