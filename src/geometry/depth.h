// Depth, 3D points and PLY point clouds from a disparity of a rectified pair (torch-free).
#pragma once

#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "geometry/calib.h"

namespace defom::geom {

// Z = fx * baseline / (d + doffs) in metres, CV_32FC1; inf where d is not finite or
// d + doffs <= 0 (no finite depth). `disp`: CV_32FC1 in the pixels of `intr`.
cv::Mat depth_from_disparity(const cv::Mat& disp, const RectifiedIntrinsics& intr);

// 16-bit PNG of the depth in millimetres (round(Z * 1000)), 0 = invalid; depths that do not fit
// (>= 65.5355 m) are written as 0 too rather than clamped to a wrong value. Atomic.
void write_depth_png16(const std::string& path, const cv::Mat& depth_m);

struct CloudFilter {
  double min_depth = 0;       // metres; points with Z < min_depth are dropped
  double max_depth = 0;       // metres; 0 = no limit
  double min_confidence = 0;  // points whose confidence is below are dropped (needs `confidence`)
};

struct PointCloud {
  std::vector<cv::Point3f> xyz;  // metres, rectified left camera frame (x right, y down, z ahead)
  std::vector<cv::Vec3b> rgb;    // red, green, blue
};

// One point per pixel with finite depth passing `filter`: X = (x - cx0) Z / fx,
// Y = (y - cy) Z / fy. `left_rgb`: CV_32FC3 (0..255) or CV_8UC3, RGB order, same size as
// `depth_m`; `confidence` CV_32FC1 or empty.
PointCloud make_point_cloud(const cv::Mat& depth_m, const RectifiedIntrinsics& intr,
                            const cv::Mat& left_rgb, const cv::Mat& confidence = {},
                            const CloudFilter& filter = {});

// Binary little-endian PLY 1.0: `element vertex N` with float x y z and uchar red green blue,
// a `comment units metres` line. Atomic.
std::string encode_ply(const PointCloud& cloud);
void write_ply(const std::string& path, const PointCloud& cloud);

// A top-down view of the cloud (x to the right, depth upwards: far points at the top; the view
// spans the camera and the 1st..99th percentiles of x, up to the 99th of z), each point splatted
// with its colour (squares of up to 7x7 pixels for sparse clouds); where points overlap the
// highest one (smallest y) wins. Grey depth rulers with labels in metres; the camera as a black
// dot at the bottom. `size` pixels on the longer side. CV_8UC3 BGR.
cv::Mat render_top_down(const PointCloud& cloud, int size = 800);

}  // namespace defom::geom
