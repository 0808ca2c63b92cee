// Exact geometry of a synthetic calibrated rig: raw, distorted left/right images of a scene of
// planes are ray-traced from the raw rig alone (K D R T); after rectification corresponding
// points lie on one row, the rectified images match, depth from the ground-truth disparity
// reproduces the planes, the PLY's points lie on the planes and read back with an independent
// parser, and Middlebury's calib.txt gives the depth its own numbers imply.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "geometry/calib.h"
#include "geometry/depth.h"
#include "geometry/rectify.h"
#include "io/formats.h"
#include "test_util.h"

using namespace defom::geom;
using defom::testing::slurp;
using defom::testing::TempDir;

namespace {

struct Plane {
  cv::Vec3d n;  // unit normal, n . X = c (raw left camera frame, metres)
  double c;
  double xmin, xmax;  // extent in X (metres) of the hit point; background unbounded
};

// A background at 6 m, a fronto-parallel board at 2.5 m and a slanted plane.
const std::vector<Plane>& scene() {
  static const std::vector<Plane> planes = [] {
    std::vector<Plane> p;
    p.push_back({{0, 0, 1}, 6.0, -1e9, 1e9});
    p.push_back({{0, 0, 1}, 2.5, -0.9, -0.1});
    cv::Vec3d n = cv::normalize(cv::Vec3d(0.35, 0.1, 1.0));
    p.push_back({n, n.dot(cv::Vec3d(0.6, 0, 3.5)), 0.15, 1.4});
    return p;
  }();
  return planes;
}

// Nearest hit of the ray o + t d (t > 0): the point and the plane's index (-1: none).
int trace(const cv::Vec3d& o, const cv::Vec3d& d, cv::Vec3d& hit) {
  double best = std::numeric_limits<double>::infinity();
  int which = -1;
  for (size_t i = 0; i < scene().size(); ++i) {
    const auto& p = scene()[i];
    const double den = p.n.dot(d);
    if (std::abs(den) < 1e-12) continue;
    const double t = (p.c - p.n.dot(o)) / den;
    const cv::Vec3d X = o + t * d;
    if (t > 0 && t < best && X[0] >= p.xmin && X[0] <= p.xmax) best = t, which = int(i), hit = X;
  }
  return which;
}

double texture(const cv::Vec3d& X) {
  return 128 + 50 * std::sin(2 * CV_PI * (X[0] * 0.9 + X[1] * 0.4) / 0.15) +
         40 * std::sin(2 * CV_PI * (X[1] * 0.8 - X[0] * 0.3 + X[2] * 0.2) / 0.23);
}

struct Rig {
  StereoCalibration calib;
  cv::Size size{320, 240};
};

Rig make_rig(bool fisheye) {
  Rig r;
  auto& c = r.calib;
  c.source = fisheye ? "fisheye-rig" : "pinhole-rig";
  c.format = CalibFormat::kOpenCV;
  c.model = fisheye ? DistortionModel::kFisheye : DistortionModel::kPinhole;
  c.image_size = r.size;
  c.K1 = (cv::Mat_<double>(3, 3) << 300, 0, 161.3, 0, 299.2, 118.4, 0, 0, 1);
  c.K2 = (cv::Mat_<double>(3, 3) << 296.5, 0, 157.8, 0, 296.9, 121.7, 0, 0, 1);
  if (fisheye) {
    c.D1 = (cv::Mat_<double>(1, 4) << 0.04, -0.012, 0.003, -0.0005);
    c.D2 = (cv::Mat_<double>(1, 4) << 0.035, -0.01, 0.002, -0.0004);
  } else {
    c.D1 = (cv::Mat_<double>(1, 5) << -0.16, 0.04, 0.0012, -0.0008, 0.0);
    c.D2 = (cv::Mat_<double>(1, 5) << -0.14, 0.03, -0.0006, 0.0005, 0.0);
  }
  cv::Rodrigues(cv::Vec3d(0.006, -0.012, 0.004), c.R);
  c.T = (cv::Mat_<double>(3, 1) << -120.0, 2.5, -1.5);  // millimetres
  c.units_to_m = 0.001;
  return r;
}

// Normalised ray of each raw pixel of a camera, through OpenCV's undistortion (the inverse of
// the distortion the rig's model defines).
cv::Mat raw_rays(const cv::Mat& K, const cv::Mat& D, bool fisheye, cv::Size size) {
  std::vector<cv::Point2f> px, n;
  for (int y = 0; y < size.height; ++y)
    for (int x = 0; x < size.width; ++x) px.emplace_back(float(x), float(y));
  if (fisheye) {
    cv::fisheye::undistortPoints(px, n, K, D);
  } else {
    cv::undistortPoints(px, n, K, D, cv::noArray(), cv::noArray(),
                        cv::TermCriteria(cv::TermCriteria::COUNT, 50, 0));
  }
  return cv::Mat(n, true).reshape(2, size.height);
}

// Renders the raw left and right images of the scene (CV_32FC1, 0..255; 0 where no plane).
void render_raw(const Rig& rig, cv::Mat& left, cv::Mat& right) {
  const auto& c = rig.calib;
  const bool fe = c.model == DistortionModel::kFisheye;
  const cv::Mat nl = raw_rays(c.K1, c.D1, fe, rig.size), nr = raw_rays(c.K2, c.D2, fe, rig.size);
  const cv::Matx33d R(reinterpret_cast<const double*>(c.R.data));
  const cv::Vec3d T(c.T.at<double>(0) * c.units_to_m, c.T.at<double>(1) * c.units_to_m,
                    c.T.at<double>(2) * c.units_to_m);
  const cv::Vec3d o2 = -(R.t() * T);  // right camera centre in the left frame
  left.create(rig.size, CV_32FC1);
  right.create(rig.size, CV_32FC1);
  for (int y = 0; y < rig.size.height; ++y) {
    for (int x = 0; x < rig.size.width; ++x) {
      cv::Vec3d X;
      const auto a = nl.at<cv::Vec2f>(y, x);
      left.at<float>(y, x) = trace({0, 0, 0}, {a[0], a[1], 1}, X) >= 0 ? texture(X) : 0;
      const auto b = nr.at<cv::Vec2f>(y, x);
      right.at<float>(y, x) = trace(o2, R.t() * cv::Vec3d(b[0], b[1], 1), X) >= 0 ? texture(X) : 0;
    }
  }
}

struct GroundTruth {
  cv::Mat disp, depth, y_right;  // rectified-left grid: disparity, Z (rect left), right row
  cv::Mat plane;                 // CV_32S plane index, -1 none
};

// Ground truth on the rectified left grid: each pixel's ray (rectified left camera, rotated
// back into the raw left frame by R1) hits the scene at X; its position in the rectified right
// image is the projection of X through the raw rig (R, T) and the right rectification (R2, P2).
GroundTruth ground_truth(const Rig& rig, const Rectifier& rect) {
  const auto& c = rig.calib;
  const auto& in = rect.intrinsics();
  const cv::Matx33d R1(reinterpret_cast<const double*>(rect.R1().data));
  const cv::Matx33d R2(reinterpret_cast<const double*>(rect.R2().data));
  const cv::Matx33d R(reinterpret_cast<const double*>(c.R.data));
  const cv::Matx34d P2(reinterpret_cast<const double*>(rect.P2().data));
  const cv::Mat K2m = rect.P2().colRange(0, 3).clone();
  const cv::Matx33d K2(reinterpret_cast<const double*>(K2m.data));
  const cv::Vec3d T(c.T.at<double>(0) * c.units_to_m, c.T.at<double>(1) * c.units_to_m,
                    c.T.at<double>(2) * c.units_to_m);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  GroundTruth g;
  g.disp.create(rig.size, CV_32FC1);
  g.depth.create(rig.size, CV_32FC1);
  g.y_right.create(rig.size, CV_32FC1);
  g.plane.create(rig.size, CV_32SC1);
  for (int y = 0; y < rig.size.height; ++y) {
    for (int x = 0; x < rig.size.width; ++x) {
      const cv::Vec3d dir = R1.t() * cv::Vec3d((x - in.cx0) / in.fx, (y - in.cy) / in.fy, 1);
      cv::Vec3d X;
      const int p = trace({0, 0, 0}, dir, X);
      g.plane.at<int>(y, x) = p;
      if (p < 0) {
        g.disp.at<float>(y, x) = g.depth.at<float>(y, x) = g.y_right.at<float>(y, x) = nan;
        continue;
      }
      g.depth.at<float>(y, x) = (R1 * X)[2];
      // Projected by P2 from the rectified left frame (P2's translation is in the
      // calibration's units) ...
      const cv::Vec3d Xl = R1 * X / c.units_to_m;
      const cv::Vec3d q = P2 * cv::Vec4d(Xl[0], Xl[1], Xl[2], 1);
      g.disp.at<float>(y, x) = float(x - q[0] / q[2]);
      g.y_right.at<float>(y, x) = float(q[1] / q[2]);
      // ... and, as a cross-check, seen by the raw right camera (R, T) rotated by R2.
      const cv::Vec3d Xr = R2 * (R * X + T) / c.units_to_m;
      const cv::Vec3d k = K2 * Xr;
      if (std::abs(k[0] / k[2] - q[0] / q[2]) > 1e-6 * std::abs(q[0] / q[2]) + 1e-6 ||
          std::abs(k[1] / k[2] - q[1] / q[2]) > 1e-6)
        ADD_FAILURE() << "P2 and R2 disagree at " << x << "," << y;
    }
  }
  return g;
}

class RigTest : public ::testing::TestWithParam<bool> {};

}  // namespace

TEST_P(RigTest, RectifiedRowsImagesDepthAndCloud) {
  const Rig rig = make_rig(GetParam());
  cv::Mat raw_l, raw_r;
  render_raw(rig, raw_l, raw_r);
  const Rectifier rect(rig.calib, rig.size, 0.0);
  ASSERT_FALSE(rect.passthrough());
  const auto& in = rect.intrinsics();
  EXPECT_NEAR(in.baseline_m, cv::norm(rig.calib.T) * 1e-3, 1e-9);
  const GroundTruth g = ground_truth(rig, rect);

  // 1. Corresponding points on one row, after the raw rig's geometry went through R2 and P2.
  double max_dy = 0;
  int n = 0;
  for (int y = 0; y < rig.size.height; ++y)
    for (int x = 0; x < rig.size.width; ++x)
      if (g.plane.at<int>(y, x) >= 0)
        max_dy = std::max(max_dy, double(std::abs(g.y_right.at<float>(y, x) - y))), ++n;
  ASSERT_GT(n, rig.size.area() / 2);
  EXPECT_LT(max_dy, 1e-3) << "rows of corresponding points differ";

  // 2. The rectified images are the scene seen by the rectified cameras: left(x, y) and
  // right(x - d, y) show the same texture. Measured over pixels away from plane edges and the
  // image border: the best vertical shift of the right image is within 0.5 px of 0.
  cv::Mat L, Rr;
  rect.rectify(raw_l, raw_r, L, Rr);
  auto photometric = [&](double dy) {
    double sum = 0;
    int cnt = 0;
    for (int y = 20; y < rig.size.height - 20; y += 2) {
      for (int x = 20; x < rig.size.width - 20; x += 2) {
        const int p = g.plane.at<int>(y, x);
        if (p < 0) continue;
        bool edge = false;
        for (int k = -3; k <= 3 && !edge; ++k)
          for (int j = -3; j <= 3; ++j)
            if (g.plane.at<int>(y + k, x + j) != p) {
              edge = true;
              break;
            }
        if (edge || L.at<float>(y, x) == 0) continue;
        const float xr = float(x - g.disp.at<float>(y, x)), yr = float(y + dy);
        if (xr < 2 || xr > rig.size.width - 3) continue;
        cv::Mat v;
        cv::getRectSubPix(Rr, cv::Size(1, 1), cv::Point2f(xr, yr), v, CV_32F);
        if (v.at<float>(0) == 0) continue;
        sum += std::abs(L.at<float>(y, x) - v.at<float>(0));
        ++cnt;
      }
    }
    return sum / std::max(cnt, 1);
  };
  double best_dy = 0, best = 1e9;
  for (double dy = -2; dy <= 2.0001; dy += 0.1) {
    const double e = photometric(dy);
    if (e < best) best = e, best_dy = dy;
  }
  std::cout << "rectified photometric error " << best << " at dy " << best_dy
            << " (at dy 0: " << photometric(0) << ", at dy 2: " << photometric(2) << ")\n";
  EXPECT_LT(std::abs(best_dy), 0.5);
  EXPECT_LT(photometric(0), 0.5 * photometric(2));
  // Measured 1.8 (pinhole) and 2.0 (fisheye) grey levels on a texture of amplitude +-90 (the
  // bilinear resampling); a wrong map (other camera's rotation, pinhole maps for the fisheye
  // model) gives 15-48.
  EXPECT_LT(photometric(0), 5.0);

  // 3. Depth from the ground-truth disparity reproduces the planes' depths.
  const cv::Mat Z = depth_from_disparity(g.disp, in);
  double max_rel = 0;
  for (int y = 0; y < rig.size.height; ++y)
    for (int x = 0; x < rig.size.width; ++x)
      if (g.plane.at<int>(y, x) >= 0)
        max_rel = std::max(max_rel, std::abs(Z.at<float>(y, x) / g.depth.at<float>(y, x) - 1.0));
  std::cout << "max relative depth error " << max_rel << "\n";
  EXPECT_LT(max_rel, 0.005);

  // 4. The cloud's points, taken back into the raw left frame, lie on their planes.
  cv::Mat rgb;
  cv::cvtColor(L, rgb, cv::COLOR_GRAY2RGB);
  const PointCloud cloud = make_point_cloud(Z, in, rgb);
  ASSERT_GT(cloud.xyz.size(), size_t(n / 2));
  const cv::Matx33d R1(reinterpret_cast<const double*>(rect.R1().data));
  double max_dist = 0;
  for (const auto& p : cloud.xyz) {
    const cv::Vec3d X = R1.t() * cv::Vec3d(p.x, p.y, p.z);
    double d = 1e9;
    for (const auto& pl : scene()) d = std::min(d, std::abs(pl.n.dot(X) - pl.c) / X[2]);
    max_dist = std::max(max_dist, d);
  }
  EXPECT_LT(max_dist, 0.005) << "points off their planes (relative to depth)";

  // 5. Depth mapped back onto the raw left image: the raw ray's plane depth.
  const cv::Mat raw_depth = rect.depth_to_raw_left(g.depth);
  const cv::Mat nl = raw_rays(rig.calib.K1, rig.calib.D1, GetParam(), rig.size);
  int checked = 0, bad = 0;
  for (int y = 10; y < rig.size.height - 10; ++y) {
    for (int x = 10; x < rig.size.width - 10; ++x) {
      const float z = raw_depth.at<float>(y, x);
      if (!std::isfinite(z)) continue;
      cv::Vec3d X;
      const auto a = nl.at<cv::Vec2f>(y, x);
      if (trace({0, 0, 0}, {a[0], a[1], 1}, X) < 0) continue;
      ++checked;
      if (std::abs(z / X[2] - 1) > 0.01) ++bad;  // nearest-pixel lookup: edges may differ
    }
  }
  EXPECT_GT(checked, rig.size.area() / 3);
  EXPECT_LT(bad, checked / 50) << bad << " of " << checked << " raw pixels off";
}

INSTANTIATE_TEST_SUITE_P(Models, RigTest, ::testing::Values(false, true),
                         [](const auto& info) { return info.param ? "Fisheye" : "Pinhole"; });

TEST(Rectify, SizeMismatchIsAnErrorNamingTheKey) {
  const auto c =
      load_calibration(std::string(DEFOM_SOURCE_DIR) + "/tests/data/calib/opencv_stereo.yml");
  try {
    Rectifier r(c, cv::Size(640, 480));
    FAIL() << "no error";
  } catch (const CalibError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("opencv_stereo.yml: key 'image_width/image_height'"), std::string::npos) << m;
    EXPECT_NE(m.find("1280x720"), std::string::npos) << m;
  }
}

TEST(Rectify, RectifiedCalibrationPassesImagesThrough) {
  const auto c =
      load_calibration(std::string(DEFOM_SOURCE_DIR) + "/tests/data/calib/eth3d_calib.txt");
  const Rectifier r(c, cv::Size(942, 489));
  EXPECT_TRUE(r.passthrough());
  cv::Mat a(489, 942, CV_32FC3, cv::Scalar(1, 2, 3)), b = a.clone(), ra, rb;
  r.rectify(a, b, ra, rb);
  EXPECT_EQ(ra.data, a.data);
  EXPECT_EQ(rb.data, b.data);
}

TEST(Depth, MiddleburyDoffsGivesItsOwnDepth) {
  // Middlebury's own formula: Z = baseline * f / (d + doffs), in mm.
  const auto c =
      load_calibration(std::string(DEFOM_SOURCE_DIR) + "/tests/data/calib/middlebury_calib.txt");
  cv::Mat d = (cv::Mat_<float>(1, 4) << 27.0f, 100.5f, 274.0f, -209.059f);
  const cv::Mat Z = depth_from_disparity(d, c.rectified);
  for (int i = 0; i < 3; ++i) {
    const double expect_mm = 176.252 * 4161.221 / (d.at<float>(i) + 209.059);
    EXPECT_NEAR(Z.at<float>(i) * 1000.0, expect_mm, 1e-5 * expect_mm);
  }
  EXPECT_TRUE(std::isinf(Z.at<float>(3)));  // d + doffs = 0: no depth
}

TEST(Depth, DepthPng16IsMillimetresWithZeroInvalid) {
  TempDir dir("depth");
  const float inf = std::numeric_limits<float>::infinity();
  cv::Mat z = (cv::Mat_<float>(1, 5) << 1.2345f, 0.0004f, inf, 70.0f, 65.535f);
  write_depth_png16(dir.file("d.png"), z);
  const cv::Mat back = defom::io::read_disparity_png16(dir.file("d.png"), 1.0);
  EXPECT_EQ(back.at<float>(0), 1235.0f);
  EXPECT_EQ(back.at<float>(1), 0.0f);  // rounds to 0 mm: invalid
  EXPECT_EQ(back.at<float>(2), 0.0f);
  EXPECT_EQ(back.at<float>(3), 0.0f);  // does not fit: invalid, not clamped
  EXPECT_EQ(back.at<float>(4), 65535.0f);
}

namespace {

// An independent minimal PLY 1.0 reader: ASCII header lines up to end_header, then
// binary_little_endian records of the declared vertex properties.
struct PlyVertex {
  float x, y, z;
  uint8_t r, g, b;
};
std::vector<PlyVertex> read_ply(const std::string& bytes, std::string& header_out) {
  const auto end = bytes.find("end_header\n");
  if (end == std::string::npos) throw std::runtime_error("no end_header");
  header_out = bytes.substr(0, end + 11);
  std::istringstream h(header_out);
  std::string line;
  std::getline(h, line);
  if (line != "ply") throw std::runtime_error("magic");
  size_t count = 0;
  std::vector<std::pair<std::string, std::string>> props;
  bool le = false;
  while (std::getline(h, line)) {
    std::istringstream ls(line);
    std::string w;
    ls >> w;
    if (w == "format") {
      std::string f, v;
      ls >> f >> v;
      le = f == "binary_little_endian" && v == "1.0";
    } else if (w == "element") {
      std::string e;
      ls >> e >> count;
      if (e != "vertex") throw std::runtime_error("element " + e);
    } else if (w == "property") {
      std::string t, n;
      ls >> t >> n;
      props.emplace_back(t, n);
    } else if (w != "comment" && w != "end_header") {
      throw std::runtime_error("header line " + line);
    }
  }
  const std::vector<std::pair<std::string, std::string>> want = {
      {"float", "x"},   {"float", "y"},     {"float", "z"},
      {"uchar", "red"}, {"uchar", "green"}, {"uchar", "blue"}};
  if (!le || props != want) throw std::runtime_error("layout");
  if (bytes.size() != header_out.size() + count * 15) throw std::runtime_error("size");
  std::vector<PlyVertex> v(count);
  const char* p = bytes.data() + header_out.size();
  for (size_t i = 0; i < count; ++i, p += 15) {
    uint8_t b[15];
    std::memcpy(b, p, 15);
    auto f = [&](int o) {
      const uint32_t u = uint32_t(b[o]) | uint32_t(b[o + 1]) << 8 | uint32_t(b[o + 2]) << 16 |
                         uint32_t(b[o + 3]) << 24;
      float r;
      std::memcpy(&r, &u, 4);
      return r;
    };
    v[i] = {f(0), f(4), f(8), b[12], b[13], b[14]};
  }
  return v;
}

}  // namespace

TEST(Depth, PlyReadsBackWithAnIndependentParserAndFiltersApply) {
  TempDir dir("ply");
  RectifiedIntrinsics in;
  in.fx = in.fy = 100, in.cx0 = in.cx1 = 2, in.cy = 1, in.baseline_m = 0.1;
  const float inf = std::numeric_limits<float>::infinity();
  cv::Mat z = (cv::Mat_<float>(2, 4) << 1, 2, 3, inf, 4, 0.5f, 10, 2.5f);
  cv::Mat rgb(2, 4, CV_8UC3);
  for (int i = 0; i < 8; ++i)
    rgb.at<cv::Vec3b>(i) = cv::Vec3b(uint8_t(10 * i), uint8_t(100 + i), uint8_t(200 + i));
  cv::Mat conf = (cv::Mat_<float>(2, 4) << 0.9f, 0.1f, 0.9f, 0.9f, 0.9f, 0.9f, 0.9f, 0.5f);
  CloudFilter f;
  f.min_depth = 0.8, f.max_depth = 5, f.min_confidence = 0.5;
  write_ply(dir.file("c.ply"), make_point_cloud(z, in, rgb, conf, f));
  std::string header;
  const auto v = read_ply(slurp(dir.file("c.ply")), header);
  EXPECT_NE(header.find("element vertex 4\n"), std::string::npos) << header;
  EXPECT_NE(header.find("comment units metres"), std::string::npos);
  // Kept: (0,0) z 1, (2,0) z 3, (0,1) z 4, (3,1) z 2.5 (0.5 conf passes >= 0.5).
  ASSERT_EQ(v.size(), 4u);
  EXPECT_FLOAT_EQ(v[0].x, (0 - 2) * 1.0f / 100);
  EXPECT_FLOAT_EQ(v[0].y, (0 - 1) * 1.0f / 100);
  EXPECT_FLOAT_EQ(v[0].z, 1.0f);
  EXPECT_FLOAT_EQ(v[3].x, (3 - 2) * 2.5f / 100);
  EXPECT_FLOAT_EQ(v[3].y, 0.0f);
  EXPECT_EQ(v[1].r, 20);
  EXPECT_EQ(v[3].g, 107);
  EXPECT_EQ(v[3].b, 207);
  // The top-down preview has the image's colours where the points fall.
  const PointCloud all = make_point_cloud(z, in, rgb);
  const cv::Mat top = render_top_down(all, 200);
  ASSERT_EQ(top.type(), CV_8UC3);
  EXPECT_EQ(std::max(top.cols, top.rows), 200);
  // Each point's colour (BGR) is drawn, but for the stray one beyond the 99th depth percentile
  // (z 10 m, the view ends at 4 m); the camera is a black dot at the bottom.
  for (size_t i = 0; i < all.xyz.size(); ++i) {
    if (all.xyz[i].z > 5) continue;
    const cv::Vec3b bgr(all.rgb[i][2], all.rgb[i][1], all.rgb[i][0]);
    int found = 0;
    for (int k = 0; k < int(top.total()); ++k) found += top.at<cv::Vec3b>(k) == bgr;
    EXPECT_GT(found, 0) << "point " << i << " (z " << all.xyz[i].z << ") not drawn";
  }
  int dark_bottom = 0;
  for (int x = 0; x < top.cols; ++x)
    for (int y = top.rows * 9 / 10; y < top.rows; ++y)
      dark_bottom += top.at<cv::Vec3b>(y, x) == cv::Vec3b(0, 0, 0);
  EXPECT_GT(dark_bottom, 4);
}
