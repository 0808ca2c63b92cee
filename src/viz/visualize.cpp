#include "viz/visualize.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <vector>

#include "io/formats.h"
#include "util/cv_maps.h"

namespace defom::viz {

using util::as_binary_mask;
using util::as_float_map;

namespace {

bool set_at(const cv::Mat& mask, int y, int x) {
  return mask.empty() || mask.at<unsigned char>(y, x) != 0;
}

const cv::Mat& turbo_lut() {
  static const cv::Mat lut = [] {
    cv::Mat ramp(256, 1, CV_8UC1);
    for (int i = 0; i < 256; ++i) ramp.at<unsigned char>(i, 0) = static_cast<unsigned char>(i);
    cv::Mat colors;
    cv::applyColorMap(ramp, colors, cv::COLORMAP_TURBO);  // BGR
    return colors;
  }();
  return lut;
}

// The KITTI devkit's writeFalseColors for val in [0, 1]; returns BGR.
cv::Vec3b kitti_color(float val) {
  static const float map[8][4] = {{0, 0, 0, 114}, {0, 0, 1, 185}, {1, 0, 0, 114}, {1, 0, 1, 174},
                                  {0, 1, 0, 114}, {0, 1, 1, 185}, {1, 1, 0, 114}, {1, 1, 1, 0}};
  static const auto tables = [] {
    std::array<std::array<float, 8>, 2> t{};  // weights, cumsum
    float sum = 0;
    for (int i = 0; i < 8; ++i) sum += map[i][3];
    t[1][0] = 0;
    for (int i = 0; i < 7; ++i) {
      t[0][static_cast<std::size_t>(i)] = sum / map[i][3];
      t[1][static_cast<std::size_t>(i + 1)] = t[1][static_cast<std::size_t>(i)] + map[i][3] / sum;
    }
    return t;
  }();
  const auto& weights = tables[0];
  const auto& cumsum = tables[1];
  val = std::min(std::max(val, 0.0f), 1.0f);
  int i = 0;
  for (i = 0; i < 7; ++i) {
    if (val < cumsum[static_cast<std::size_t>(i + 1)]) break;
  }
  i = std::min(i, 6);  // val = 1: the devkit would read past its table
  const float w =
      1.0f - (val - cumsum[static_cast<std::size_t>(i)]) * weights[static_cast<std::size_t>(i)];
  auto channel = [&](int c) {
    const double v = (w * map[i][c] + (1.0 - w) * map[i + 1][c]) * 255.0;
    return static_cast<unsigned char>(std::clamp(v, 0.0, 255.0));
  };
  return cv::Vec3b(channel(2), channel(1), channel(0));
}

}  // namespace

float auto_max_disparity(const cv::Mat& disp_in, const cv::Mat& valid_in, double percentile) {
  const cv::Mat disp = as_float_map(disp_in, "auto_max_disparity");
  const cv::Mat valid = as_binary_mask(valid_in, disp.size(), "auto_max_disparity: valid");
  std::vector<float> vals;
  for (int y = 0; y < disp.rows; ++y) {
    const float* d = disp.ptr<float>(y);
    for (int x = 0; x < disp.cols; ++x) {
      if (std::isfinite(d[x]) && d[x] > 0.f && set_at(valid, y, x)) vals.push_back(d[x]);
    }
  }
  if (vals.empty()) return 1.0f;
  const double p = std::clamp(percentile, 0.0, 100.0);
  const long long n = static_cast<long long>(vals.size());
  long long k = static_cast<long long>(std::ceil(p / 100.0 * static_cast<double>(n) - 1e-9)) - 1;
  k = std::clamp(k, 0LL, n - 1);
  std::nth_element(vals.begin(), vals.begin() + k, vals.end());
  return vals[static_cast<std::size_t>(k)];
}

cv::Vec3b colormap_color(double t, ColorMap map) {
  if (!(t >= 0.0)) t = 0.0;  // also NaN
  t = std::min(t, 1.0);
  if (map == ColorMap::kKitti) return kitti_color(static_cast<float>(t));
  const int idx = static_cast<int>(std::lround(t * 255.0));
  return turbo_lut().at<cv::Vec3b>(idx, 0);
}

cv::Mat colorize_disparity(const cv::Mat& disp_in, float max_disp, const cv::Mat& valid_in,
                           ColorMap map) {
  if (!std::isfinite(max_disp) || max_disp <= 0.f) {
    throw std::invalid_argument("colorize_disparity: max_disp must be positive and finite");
  }
  const cv::Mat disp = as_float_map(disp_in, "colorize_disparity");
  const cv::Mat valid = as_binary_mask(valid_in, disp.size(), "colorize_disparity: valid");
  cv::Mat out(disp.size(), CV_8UC3, cv::Scalar(0, 0, 0));
  for (int y = 0; y < disp.rows; ++y) {
    const float* d = disp.ptr<float>(y);
    cv::Vec3b* o = out.ptr<cv::Vec3b>(y);
    for (int x = 0; x < disp.cols; ++x) {
      if (!std::isfinite(d[x]) || !set_at(valid, y, x)) continue;
      o[x] = map == ColorMap::kKitti ? kitti_color(d[x] / max_disp)
                                     : colormap_color(static_cast<double>(d[x]) / max_disp, map);
    }
  }
  return out;
}

cv::Vec3b error_color(double n) {
  // {lower bound, R, G, B}; bin i is [bound_i, bound_{i+1}), the last one [16, inf].
  static const double LC[10][4] = {
      {0, 49, 54, 149},     {0.0625, 69, 117, 180}, {0.125, 116, 173, 209}, {0.25, 171, 217, 233},
      {0.5, 224, 243, 248}, {1, 254, 224, 144},     {2, 253, 174, 97},      {4, 244, 109, 67},
      {8, 215, 48, 39},     {16, 165, 0, 38}};
  if (std::isnan(n)) n = std::numeric_limits<double>::infinity();
  int bin = 0;
  for (int i = 0; i < 10; ++i) {
    if (n >= LC[i][0]) bin = i;
  }
  return cv::Vec3b(static_cast<unsigned char>(LC[bin][3]), static_cast<unsigned char>(LC[bin][2]),
                   static_cast<unsigned char>(LC[bin][1]));
}

cv::Mat colorize_error(const cv::Mat& pred_in, const cv::Mat& gt_in, const cv::Mat& valid_in,
                       const cv::Mat& region_in, const ErrorMapOptions& opts) {
  if (!(opts.abs_thresh > 0.0)) {
    throw std::invalid_argument("colorize_error: abs_thresh must be positive");
  }
  const cv::Mat pred = as_float_map(pred_in, "colorize_error: prediction");
  const cv::Mat gt = as_float_map(gt_in, "colorize_error: ground truth");
  if (pred.size() != gt.size()) {
    throw std::invalid_argument("colorize_error: prediction and ground truth differ in size");
  }
  const cv::Mat valid = as_binary_mask(valid_in, gt.size(), "colorize_error: valid");
  const cv::Mat region = as_binary_mask(region_in, gt.size(), "colorize_error: region");
  cv::Mat out(gt.size(), CV_8UC3, cv::Scalar(0, 0, 0));
  for (int y = 0; y < gt.rows; ++y) {
    const float* g = gt.ptr<float>(y);
    const float* p = pred.ptr<float>(y);
    for (int x = 0; x < gt.cols; ++x) {
      if (!std::isfinite(g[x]) || !set_at(valid, y, x)) continue;
      const double e = std::isfinite(p[x]) ? std::fabs(static_cast<double>(p[x]) - g[x])
                                           : std::numeric_limits<double>::infinity();
      double n = e / opts.abs_thresh;
      const double ag = std::fabs(static_cast<double>(g[x]));
      if (opts.rel_thresh > 0.0 && ag > 0.0) n = std::min(n, e / (opts.rel_thresh * ag));
      cv::Vec3b c = error_color(n);
      if (!set_at(region, y, x)) {
        for (int k = 0; k < 3; ++k) c[k] = static_cast<unsigned char>(c[k] * 0.5);
      }
      if (opts.dilate) {
        for (int y2 = std::max(0, y - 1); y2 <= std::min(gt.rows - 1, y + 1); ++y2) {
          for (int x2 = std::max(0, x - 1); x2 <= std::min(gt.cols - 1, x + 1); ++x2) {
            out.at<cv::Vec3b>(y2, x2) = c;
          }
        }
      } else {
        out.at<cv::Vec3b>(y, x) = c;
      }
    }
  }
  return out;
}

void write_disparity_png_color(const std::string& path, const cv::Mat& disp, float max_disp,
                               const cv::Mat& valid, ColorMap map) {
  io::write_png(path, colorize_disparity(disp, max_disp, valid, map));
}

void write_error_png(const std::string& path, const cv::Mat& pred, const cv::Mat& gt,
                     const cv::Mat& valid, const cv::Mat& region, const ErrorMapOptions& opts) {
  io::write_png(path, colorize_error(pred, gt, valid, region, opts));
}

cv::Mat colorize_depth(const cv::Mat& depth_m, double min_depth, double max_depth) {
  const cv::Mat z = as_float_map(depth_m, "colorize_depth");
  std::vector<float> valid;
  for (int y = 0; y < z.rows; ++y) {
    for (int x = 0; x < z.cols; ++x) {
      const float v = z.at<float>(y, x);
      if (std::isfinite(v) && v > 0) valid.push_back(v);
    }
  }
  auto pct = [&](double q) {
    const size_t k = static_cast<size_t>(q * (valid.size() - 1));
    std::nth_element(valid.begin(), valid.begin() + static_cast<long>(k), valid.end());
    return static_cast<double>(valid[k]);
  };
  if (!valid.empty()) {
    if (min_depth <= 0) min_depth = pct(0.01);
    if (max_depth <= 0) max_depth = pct(0.99);
  }
  if (!(min_depth > 0)) min_depth = 1;
  if (!(max_depth > min_depth)) max_depth = min_depth * 2;
  const double inv_near = 1.0 / min_depth, inv_far = 1.0 / max_depth;
  auto t_of = [&](double d) { return (1.0 / d - inv_far) / (inv_near - inv_far); };
  const int bar = std::max(100, z.rows / 4);  // legend width: colour strip + labels
  cv::Mat out(z.rows, z.cols + bar, CV_8UC3, cv::Scalar(255, 255, 255));
  for (int y = 0; y < z.rows; ++y) {
    for (int x = 0; x < z.cols; ++x) {
      const float v = z.at<float>(y, x);
      out.at<cv::Vec3b>(y, x) =
          std::isfinite(v) && v > 0 ? colormap_color(t_of(v)) : cv::Vec3b(0, 0, 0);
    }
  }
  // Legend: near (top) to far (bottom), evenly spaced in inverse depth like the colours.
  const int x0 = z.cols + 4, strip = std::max(8, bar / 5), margin = 8;
  const int h = std::max(1, z.rows - 2 * margin);
  for (int y = 0; y < h; ++y) {
    const cv::Vec3b c = colormap_color(1.0 - static_cast<double>(y) / std::max(1, h - 1));
    cv::line(out, {x0, margin + y}, {x0 + strip, margin + y}, cv::Scalar(c[0], c[1], c[2]));
  }
  const double font = std::clamp(z.rows / 600.0, 0.3, 1.0);
  for (int k = 0; k <= 4; ++k) {
    const double t = 1.0 - k / 4.0;
    const double d = 1.0 / (inv_far + t * (inv_near - inv_far));
    char text[32];
    std::snprintf(text, sizeof text, d < 10 ? "%.2f m" : "%.1f m", d);
    const int y = margin + static_cast<int>(std::lround(k / 4.0 * (h - 1)));
    cv::putText(out, text, {x0 + strip + 3, std::clamp(y + 4, 10, z.rows - 2)},
                cv::FONT_HERSHEY_SIMPLEX, font, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  }
  return out;
}

void write_depth_png_color(const std::string& path, const cv::Mat& depth_m, double min_depth,
                           double max_depth) {
  io::write_png(path, colorize_depth(depth_m, min_depth, max_depth));
}

}  // namespace defom::viz
