#include "geometry/confidence.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <stdexcept>

namespace defom::geom {

void mirror_swap(const cv::Mat& left, const cv::Mat& right, cv::Mat& left_m, cv::Mat& right_m) {
  cv::Mat l, r;
  cv::flip(right, l, 1);
  cv::flip(left, r, 1);
  left_m = l;
  right_m = r;
}

cv::Mat right_disparity_from_mirrored(const cv::Mat& disp_mirrored) {
  cv::Mat d;
  cv::flip(disp_mirrored, d, 1);
  return d;
}

LRConsistency lr_consistency(const cv::Mat& disp_left, const cv::Mat& disp_right, double tau) {
  if (disp_left.type() != CV_32FC1 || disp_right.type() != CV_32FC1 ||
      disp_left.size() != disp_right.size())
    throw std::invalid_argument("lr_consistency: two CV_32FC1 disparities of the same size");
  if (!(tau >= 0)) throw std::invalid_argument("lr_consistency: tau must be >= 0");
  const float inf = std::numeric_limits<float>::infinity();
  LRConsistency r;
  r.difference.create(disp_left.size(), CV_32FC1);
  r.confidence.create(disp_left.size(), CV_32FC1);
  r.occlusion.create(disp_left.size(), CV_8UC1);
  const int w = disp_left.cols;
  for (int y = 0; y < disp_left.rows; ++y) {
    const float* dl = disp_left.ptr<float>(y);
    const float* dr = disp_right.ptr<float>(y);
    float* diff = r.difference.ptr<float>(y);
    for (int x = 0; x < w; ++x) {
      float e = inf;
      const double xr = x - static_cast<double>(dl[x]);
      if (std::isfinite(dl[x]) && xr >= 0 && xr <= w - 1) {
        const int x0 = std::min(static_cast<int>(xr), w - 2 < 0 ? 0 : w - 2);
        const double t = xr - x0;
        const double v = w == 1 ? dr[0] : (1 - t) * dr[x0] + t * dr[x0 + 1];
        if (std::isfinite(v)) e = static_cast<float>(std::abs(dl[x] - v));
      }
      diff[x] = e;
      r.confidence.at<float>(y, x) = std::isfinite(e) ? std::exp(-e) : 0.0f;
      r.occlusion.at<uint8_t>(y, x) = e <= tau ? 0 : 255;
    }
  }
  return r;
}

namespace {

bool is_valid(const cv::Mat& valid, const cv::Mat& error, int i) {
  if (!std::isfinite(error.at<float>(i))) return false;
  if (valid.empty()) return true;
  if (valid.type() == CV_8UC1) return valid.at<uint8_t>(i) != 0;
  return valid.at<float>(i) >= 0.5f;
}

std::vector<double> curve_by(const cv::Mat& error, const cv::Mat& key, const cv::Mat& valid,
                             const std::vector<double>& fractions, bool descending) {
  if (error.type() != CV_32FC1 || key.type() != CV_32FC1 || key.size() != error.size() ||
      (!valid.empty() && valid.size() != error.size()))
    throw std::invalid_argument("sparsification: CV_32FC1 error and confidence of one size");
  const cv::Mat e = error.isContinuous() ? error : error.clone();
  const cv::Mat k = key.isContinuous() ? key : key.clone();
  const cv::Mat v = valid.empty() || valid.isContinuous() ? valid : valid.clone();
  std::vector<int> idx;
  for (int i = 0; i < static_cast<int>(e.total()); ++i) {
    if (is_valid(v, e, i)) idx.push_back(i);
  }
  std::vector<double> out;
  if (idx.empty()) return std::vector<double>(fractions.size(), 0.0);
  std::stable_sort(idx.begin(), idx.end(), [&](int a, int b) {
    const float ka = k.at<float>(a), kb = k.at<float>(b);
    return descending ? ka > kb : ka < kb;
  });
  std::vector<double> prefix(idx.size() + 1, 0.0);
  for (size_t i = 0; i < idx.size(); ++i) prefix[i + 1] = prefix[i] + e.at<float>(idx[i]);
  for (double f : fractions) {
    const size_t n =
        std::clamp<size_t>(static_cast<size_t>(std::llround(f * idx.size())), 1, idx.size());
    out.push_back(prefix[n] / n);
  }
  return out;
}

}  // namespace

std::vector<double> sparsification_curve(const cv::Mat& error, const cv::Mat& confidence,
                                         const cv::Mat& valid,
                                         const std::vector<double>& fractions) {
  return curve_by(error, confidence, valid, fractions, true);
}

std::vector<double> sparsification_oracle(const cv::Mat& error, const cv::Mat& valid,
                                          const std::vector<double>& fractions) {
  return curve_by(error, error, valid, fractions, false);
}

double sparsification_area(const std::vector<double>& curve, const std::vector<double>& fractions) {
  if (curve.size() != fractions.size() || curve.size() < 2) return curve.empty() ? 0 : curve[0];
  double a = 0;
  for (size_t i = 1; i < curve.size(); ++i)
    a += 0.5 * (curve[i] + curve[i - 1]) * (fractions[i] - fractions[i - 1]);
  return a;
}

std::vector<double> default_fractions() {
  std::vector<double> f;
  for (int i = 1; i <= 10; ++i) f.push_back(i / 10.0);
  return f;
}

}  // namespace defom::geom
