#include "geometry/depth.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "io/formats.h"
#include "util/atomic_file.h"

namespace defom::geom {

cv::Mat depth_from_disparity(const cv::Mat& disp, const RectifiedIntrinsics& intr) {
  if (disp.type() != CV_32FC1) throw std::invalid_argument("depth_from_disparity: CV_32FC1 only");
  if (!(intr.fx > 0) || !(intr.baseline_m > 0))
    throw std::invalid_argument("depth_from_disparity: fx and baseline must be positive");
  const float inf = std::numeric_limits<float>::infinity();
  const double fb = intr.fx * intr.baseline_m, doffs = intr.doffs();
  cv::Mat z(disp.size(), CV_32FC1);
  for (int y = 0; y < disp.rows; ++y) {
    const float* d = disp.ptr<float>(y);
    float* o = z.ptr<float>(y);
    for (int x = 0; x < disp.cols; ++x) {
      const double den = static_cast<double>(d[x]) + doffs;
      o[x] = std::isfinite(d[x]) && den > 0 ? static_cast<float>(fb / den) : inf;
    }
  }
  return z;
}

void write_depth_png16(const std::string& path, const cv::Mat& depth_m) {
  CV_Assert(depth_m.type() == CV_32FC1);
  cv::Mat mm(depth_m.size(), CV_16UC1);
  for (int y = 0; y < depth_m.rows; ++y) {
    const float* z = depth_m.ptr<float>(y);
    uint16_t* o = mm.ptr<uint16_t>(y);
    for (int x = 0; x < depth_m.cols; ++x) {
      const double v = std::round(static_cast<double>(z[x]) * 1000.0);
      o[x] = std::isfinite(v) && v > 0 && v <= 65535 ? static_cast<uint16_t>(v) : 0;
    }
  }
  io::write_png(path, mm);
}

PointCloud make_point_cloud(const cv::Mat& depth_m, const RectifiedIntrinsics& intr,
                            const cv::Mat& left_rgb, const cv::Mat& confidence,
                            const CloudFilter& filter) {
  CV_Assert(depth_m.type() == CV_32FC1);
  if (left_rgb.size() != depth_m.size() ||
      (left_rgb.type() != CV_32FC3 && left_rgb.type() != CV_8UC3))
    throw std::invalid_argument("make_point_cloud: the image must be RGB of the depth's size");
  if (!confidence.empty() && (confidence.size() != depth_m.size() || confidence.type() != CV_32FC1))
    throw std::invalid_argument(
        "make_point_cloud: the confidence must be CV_32FC1 of the depth's size");
  if (filter.min_confidence > 0 && confidence.empty())
    throw std::invalid_argument("--min-confidence needs the confidence (--confidence)");
  PointCloud c;
  const double max_z =
      filter.max_depth > 0 ? filter.max_depth : std::numeric_limits<double>::infinity();
  for (int y = 0; y < depth_m.rows; ++y) {
    const float* z = depth_m.ptr<float>(y);
    for (int x = 0; x < depth_m.cols; ++x) {
      const double Z = z[x];
      if (!std::isfinite(Z) || Z <= 0 || Z < filter.min_depth || Z > max_z) continue;
      if (!confidence.empty() && !(confidence.at<float>(y, x) >= filter.min_confidence)) continue;
      c.xyz.emplace_back(static_cast<float>((x - intr.cx0) * Z / intr.fx),
                         static_cast<float>((y - intr.cy) * Z / intr.fy), static_cast<float>(Z));
      cv::Vec3b col;
      if (left_rgb.type() == CV_8UC3) {
        col = left_rgb.at<cv::Vec3b>(y, x);
      } else {
        const auto v = left_rgb.at<cv::Vec3f>(y, x);
        for (int k = 0; k < 3; ++k) col[k] = cv::saturate_cast<uint8_t>(std::round(v[k]));
      }
      c.rgb.push_back(col);
    }
  }
  return c;
}

std::string encode_ply(const PointCloud& cloud) {
  CV_Assert(cloud.xyz.size() == cloud.rgb.size());
  std::string s =
      "ply\nformat binary_little_endian 1.0\ncomment written by defom_infer\n"
      "comment units metres\nelement vertex " +
      std::to_string(cloud.xyz.size()) +
      "\nproperty float x\nproperty float y\nproperty float z\n"
      "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n";
  const size_t header = s.size();
  s.resize(header + cloud.xyz.size() * 15);
  char* p = s.data() + header;
  for (size_t i = 0; i < cloud.xyz.size(); ++i) {
    const float v[3] = {cloud.xyz[i].x, cloud.xyz[i].y, cloud.xyz[i].z};
    // The PLY is little-endian; so is every machine this builds on (checked at compile time).
    static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__, "little-endian host expected");
    std::memcpy(p, v, 12);
    p[12] = static_cast<char>(cloud.rgb[i][0]);
    p[13] = static_cast<char>(cloud.rgb[i][1]);
    p[14] = static_cast<char>(cloud.rgb[i][2]);
    p += 15;
  }
  return s;
}

void write_ply(const std::string& path, const PointCloud& cloud) {
  util::write_file_atomic(path, encode_ply(cloud));
}

cv::Mat render_top_down(const PointCloud& cloud, int size) {
  if (cloud.xyz.empty()) return cv::Mat(size, size, CV_8UC3, cv::Scalar(255, 255, 255));
  // Extent from the 1st..99th percentiles so that a few stray points do not shrink the view;
  // the camera (x = 0, z = 0) always in view, at the bottom.
  std::vector<float> xs, zs;
  for (const auto& p : cloud.xyz) xs.push_back(p.x), zs.push_back(p.z);
  auto pct = [](std::vector<float> v, double q) {
    const size_t k = std::min(v.size() - 1, static_cast<size_t>(q * (v.size() - 1)));
    std::nth_element(v.begin(), v.begin() + static_cast<long>(k), v.end());
    return v[k];
  };
  const float x0 = std::min(0.0f, pct(xs, 0.01)), x1 = std::max(0.0f, pct(xs, 0.99));
  const float z0 = 0.0f, z1 = std::max(1e-6f, pct(zs, 0.99));
  const float ext = std::max({x1 - x0, z1 - z0, 1e-6f});
  const int margin = std::max(4, size / 50);
  const double s = (size - 1 - 2 * margin) / ext;
  const int w = std::max(1, static_cast<int>(std::ceil((x1 - x0) * s)) + 1 + 2 * margin);
  const int h = std::max(1, static_cast<int>(std::ceil((z1 - z0) * s)) + 1 + 2 * margin);
  cv::Mat img(h, w, CV_8UC3, cv::Scalar(255, 255, 255));
  auto px = [&](float x, float z) {
    return cv::Point(margin + static_cast<int>(std::lround((x - x0) * s)),
                     h - 1 - margin - static_cast<int>(std::lround((z - z0) * s)));
  };
  // Depth rulers every 1, 2 or 5 x 10^k metres (at most ~8), labelled on the left.
  const double raw_step = (z1 - z0) / 8.0;
  const double mag = std::pow(10.0, std::floor(std::log10(raw_step)));
  const double step = raw_step <= mag       ? mag
                      : raw_step <= 2 * mag ? 2 * mag
                      : raw_step <= 5 * mag ? 5 * mag
                                            : 10 * mag;
  const double font = std::max(0.3, size / 2000.0);
  for (int k = 1; k * step <= z1; ++k) {
    const int v = px(0.0f, static_cast<float>(k * step)).y;
    cv::line(img, cv::Point(0, v), cv::Point(w - 1, v), cv::Scalar(225, 225, 225), 1);
    char label[32];
    std::snprintf(label, sizeof label, "%g m", k * step);
    cv::putText(img, label, cv::Point(2, v - 3), cv::FONT_HERSHEY_SIMPLEX, font,
                cv::Scalar(150, 150, 150), 1, cv::LINE_AA);
  }
  // Square splats sized to the density (a sparse cloud would be scattered single pixels).
  const int r = std::clamp(
      static_cast<int>(0.3 * size / std::sqrt(static_cast<double>(cloud.xyz.size()))), 0, 3);
  cv::Mat top(h, w, CV_32FC1, cv::Scalar(std::numeric_limits<float>::infinity()));
  for (size_t i = 0; i < cloud.xyz.size(); ++i) {
    const auto& p = cloud.xyz[i];
    const cv::Point c = px(p.x, p.z);
    const auto& rgb = cloud.rgb[i];
    for (int v = c.y - r; v <= c.y + r; ++v) {
      for (int u = c.x - r; u <= c.x + r; ++u) {
        if (u < 0 || v < 0 || u >= w || v >= h || !(p.y < top.at<float>(v, u))) continue;
        top.at<float>(v, u) = p.y;
        img.at<cv::Vec3b>(v, u) = cv::Vec3b(rgb[2], rgb[1], rgb[0]);
      }
    }
  }
  // The camera: a black dot at x = 0, z = 0.
  cv::circle(img, px(0.0f, 0.0f), std::max(3, size / 150), cv::Scalar(0, 0, 0), cv::FILLED,
             cv::LINE_AA);
  return img;
}

}  // namespace defom::geom
