// Synthetic scenes: random planar layers, their z-buffered rendering into both views, and the
// photometric passes (data/synth.h).

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <iomanip>
#include <limits>
#include <mutex>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <ostream>
#include <random>
#include <sstream>
#include <stdexcept>
#include <thread>

#include "synth/synth_internal.h"

namespace defom::synth::detail {

namespace {

// Half extents (x, y) of a shape's bounding box around its centre.
cv::Point2d shape_extent(const Layer& l) {
  switch (l.kind) {
    case ShapeKind::Rect:
      return {std::abs(l.hu * l.cs) + std::abs(l.hv * l.sn),
              std::abs(l.hu * l.sn) + std::abs(l.hv * l.cs)};
    case ShapeKind::Ellipse:
      return {std::hypot(l.hu * l.cs, l.hv * l.sn), std::hypot(l.hu * l.sn, l.hv * l.cs)};
    case ShapeKind::Polygon: {
      double ex = 0, ey = 0;
      for (const cv::Point2d& p : l.poly) {
        ex = std::max(ex, std::abs(p.x - l.cx));
        ey = std::max(ey, std::abs(p.y - l.cy));
      }
      return {ex, ey};
    }
    case ShapeKind::Plane:
      break;
  }
  return {0, 0};
}

// Sets the bounding box from the shape (clipped to the domain); false when nothing is left.
bool clip_box(Layer& l, const Frame& f) {
  const cv::Point2d e = shape_extent(l);
  l.x0 = std::max(0, static_cast<int>(std::floor(l.cx - e.x)));
  l.x1 = std::min(f.wd - 1, static_cast<int>(std::ceil(l.cx + e.x)));
  l.y0 = std::max(0, static_cast<int>(std::floor(l.cy - e.y)));
  l.y1 = std::min(f.h - 1, static_cast<int>(std::ceil(l.cy + e.y)));
  return l.x0 <= l.x1 && l.y0 <= l.y1;
}

// A random rectangle / ellipse / star-shaped polygon of radius about `r` centred at (cx, cy).
Layer random_shape(Rng& rng, double cx, double cy, double r, const double probs[3]) {
  Layer l;
  l.cx = cx;
  l.cy = cy;
  const double aspect = std::exp(rng.uniform(-0.9, 0.9));
  l.hu = std::max(1.0, r * std::sqrt(aspect));
  l.hv = std::max(1.0, r / std::sqrt(aspect));
  const double pick = rng.uniform() * (probs[0] + probs[1] + probs[2]);
  double angle = rng.uniform(-kPi, kPi);
  if (pick < probs[0]) {
    l.kind = ShapeKind::Rect;
    if (rng.chance(0.5)) angle = 0;  // axis-aligned
  } else if (pick < probs[0] + probs[1]) {
    l.kind = ShapeKind::Ellipse;
  } else {
    l.kind = ShapeKind::Polygon;
    const int n = rng.integer(3, 9);
    std::vector<double> angles(static_cast<std::size_t>(n));
    for (double& t : angles) t = rng.uniform(0, 2 * kPi);
    std::sort(angles.begin(), angles.end());
    const bool convexish = rng.chance(0.4);
    for (const double t : angles) {
      const double rr = convexish ? 1.0 : rng.uniform(0.45, 1.0);
      const double u = std::cos(t) * l.hu * rr, v = std::sin(t) * l.hv * rr;
      l.poly.emplace_back(cx + u * std::cos(angle) - v * std::sin(angle),
                          cy + u * std::sin(angle) + v * std::cos(angle));
    }
  }
  l.cs = std::cos(angle);
  l.sn = std::sin(angle);
  return l;
}

// Gives layer `l` a disparity plane whose values over its shape lie in [lo, hi]: centre value
// uniform, slanted with probability p_slant (slopes at most max_slope px/px).
void set_plane(Rng& rng, Layer& l, double lo, double hi, double p_slant, double max_slope,
               cv::Point2d extent) {
  double b = 0, c = 0;
  if (rng.chance(p_slant)) {
    b = rng.uniform(-max_slope, max_slope);
    c = rng.uniform(-max_slope, max_slope);
  }
  double dev = std::abs(b) * extent.x + std::abs(c) * extent.y;
  const double half = 0.5 * (hi - lo);
  if (dev > half) {
    const double s = half / dev;
    b *= s;
    c *= s;
    dev = half;
  }
  const double dc = rng.uniform(lo + dev, hi - dev);
  l.b = b;
  l.c = c;
  l.a = dc - b * l.cx - c * l.cy;
}

// Largest disparity of a plane layer over its bounding box (linear: attained at a corner).
double max_over_box(const Layer& l) {
  return std::max(
      {l.disp(l.x0, l.y0), l.disp(l.x1 + 1, l.y0), l.disp(l.x0, l.y1), l.disp(l.x1 + 1, l.y1)});
}
double min_over_box(const Layer& l) {
  return std::min(
      {l.disp(l.x0, l.y0), l.disp(l.x1 + 1, l.y0), l.disp(l.x0, l.y1), l.disp(l.x1 + 1, l.y1)});
}

Layer full_plane(const Frame& f) {
  Layer l;
  l.kind = ShapeKind::Plane;
  l.cx = 0.5 * (f.wd - 1);
  l.cy = 0.5 * (f.h - 1);
  l.x0 = 0;
  l.x1 = f.wd - 1;
  l.y0 = 0;
  l.y1 = f.h - 1;
  return l;
}

}  // namespace

// ---- scene -------------------------------------------------------------------------------------

namespace {

// Driving: a far wall, a ground plane from just below the horizon to the bottom, and objects
// (boxes and poles) mostly standing on the ground. `gap`: how much nearer than the background
// objects are; `hi`: the largest disparity.
std::vector<Layer> driving_layers(Rng& rng, const SynthOptions& opts, const Frame& f, double gap,
                                  double hi) {
  const double m = f.max_disp;
  std::vector<Layer> layers;
  Layer wall = full_plane(f);
  const double dw = rng.uniform(std::max(0.3, 0.01 * m), std::max(0.6, 0.05 * m));
  wall.a = dw;
  layers.push_back(wall);
  Layer ground = full_plane(f);
  ground.y0 = static_cast<int>(std::lround(rng.uniform(0.35, 0.55) * f.h));
  const double d_top = dw + gap;
  const double d_bottom = rng.uniform(0.5, 0.9) * m;
  double b = rng.uniform(-0.02, 0.02) * m / f.w;
  double c = (d_bottom - d_top - std::abs(b) * f.wd) / std::max(1, f.h - 1 - ground.y0);
  if (c <= 0) {
    b = 0;
    c = (d_bottom - d_top) / std::max(1, f.h - 1 - ground.y0);
  }
  ground.b = b;
  ground.c = c;
  // Smallest value (over x at the top row) = d_top.
  ground.a = d_top - c * ground.y0 - std::min(0.0, b * (f.wd - 1));
  if (ground.y0 <= ground.y1) layers.push_back(ground);
  const int n_objects = rng.integer((opts.min_objects + 1) / 2, (opts.max_objects + 1) / 2);
  const double probs[3] = {0.7, 0.1, 0.2};  // rectangle, ellipse, polygon
  for (int k = 0; k < n_objects; ++k) {
    const bool pole = rng.chance(0.25);
    const double hu = pole ? rng.uniform(0.005, 0.02) * f.w : rng.uniform(0.04, 0.16) * f.w;
    const double hv = pole ? rng.uniform(0.1, 0.3) * f.h : rng.uniform(0.04, 0.14) * f.h;
    const double cx = rng.uniform(-0.1, 1.1) * f.w;
    if (rng.chance(0.75) && layers.size() > 1) {
      // Standing on the ground: fronto-parallel at the ground's disparity at its foot.
      const Layer& g = layers[1];
      const double yb = rng.uniform(g.y0 + 2, 1.15 * f.h);
      const double d = std::clamp(g.disp(cx, yb), dw + gap, hi);
      Layer l;
      l.kind = rng.chance(0.8) ? ShapeKind::Rect : ShapeKind::Ellipse;
      l.cx = cx;
      l.cy = yb - hv;
      l.hu = hu;
      l.hv = hv;
      l.a = d;
      if (clip_box(l, f)) layers.push_back(l);
    } else {
      Layer l = random_shape(rng, cx, rng.uniform(0.0, 0.6) * f.h, std::sqrt(hu * hv), probs);
      set_plane(rng, l, dw + gap, hi, 0.3, 0.05, shape_extent(l));
      if (clip_box(l, f)) layers.push_back(l);
    }
  }
  return layers;
}

// FlyingThings3D and Monkaa: a slanted background plane and flying shapes in front of it
// (Monkaa: fewer, larger objects, as its characters are close to the camera).
std::vector<Layer> flying_layers(Rng& rng, const SynthOptions& opts, SynthPart part, const Frame& f,
                                 double gap, double hi) {
  const double m = f.max_disp;
  const double size = std::sqrt(static_cast<double>(f.h) * f.w);
  std::vector<Layer> layers;
  Layer bg = full_plane(f);
  set_plane(rng, bg, std::max(0.3, 0.01 * m), std::max(0.6, 0.2 * m), 0.5, 0.1 * m / f.w,
            {0.5 * f.wd, 0.5 * f.h});
  const double bg_max = max_over_box(bg);
  layers.push_back(bg);
  const bool monkaa = part == SynthPart::Monkaa;
  const int n_objects = monkaa ? rng.integer((opts.min_objects + 1) / 2, (opts.max_objects + 1) / 2)
                               : rng.integer(opts.min_objects, opts.max_objects);
  const double size_factor = monkaa ? 1.8 : 1.0;
  double probs[3] = {0.35, 0.3, 0.35};  // rectangle, ellipse, polygon
  if (monkaa) {
    probs[0] = 0.2;
    probs[1] = 0.4;
    probs[2] = 0.4;
  }
  for (int k = 0; k < n_objects; ++k) {
    const double r = size * rng.uniform(0.04, 0.28) * size_factor;
    Layer l =
        random_shape(rng, rng.uniform(-0.1, 1.1) * f.w, rng.uniform(-0.1, 1.1) * f.h, r, probs);
    set_plane(rng, l, bg_max + gap, hi, 0.4, 0.1, shape_extent(l));
    if (clip_box(l, f)) layers.push_back(l);
  }
  return layers;
}

// Fronto-parallel at integer disparities, objects still nearer than the background.
void round_to_integer_disparities(std::vector<Layer>& layers, double max_disp) {
  const double top = std::ceil(max_disp) - 1;
  double bg_int = 0;
  for (std::size_t i = 0; i < layers.size(); ++i) {
    Layer& l = layers[i];
    const double centre = l.disp(l.cx, 0.5 * (l.y0 + l.y1));
    l.b = l.c = 0;
    l.a = std::clamp(std::round(centre), 1.0, top);
    if (i == 0) bg_int = l.a;
    if (i > 0) l.a = std::clamp(l.a, std::min(bg_int + 1, top), top);
  }
}

}  // namespace

// The layers of one scene (background first), textures not yet made.
std::vector<Layer> make_layers(Rng& rng, const SynthOptions& opts, SynthPart part, const Frame& f) {
  const double gap = std::max(0.5, 0.02 * f.max_disp);  // objects nearer than the background
  const double hi = 0.97 * f.max_disp;
  std::vector<Layer> layers = part == SynthPart::Driving
                                  ? driving_layers(rng, opts, f, gap, hi)
                                  : flying_layers(rng, opts, part, f, gap, hi);
  if (opts.integer_disparity) round_to_integer_disparities(layers, f.max_disp);
  // Back to front (by the disparity at the centre; the z-buffer decides per pixel anyway, the
  // order only breaks exact ties, identically in both views).
  std::stable_sort(layers.begin() + 1, layers.end(), [](const Layer& p, const Layer& q) {
    return p.disp(p.cx, p.cy) < q.disp(q.cx, q.cy);
  });
  return layers;
}

// Renders both views with a per-pixel z-buffer (synth.h).
void render(const std::vector<Layer>& layers, const Frame& f, SynthScene& s) {
  const float ninf = -std::numeric_limits<float>::infinity();
  s.left = cv::Mat(f.h, f.w, CV_32FC3, cv::Scalar::all(0));
  s.right = cv::Mat(f.h, f.w, CV_32FC3, cv::Scalar::all(0));
  s.disp_left = cv::Mat(f.h, f.w, CV_32FC1, cv::Scalar::all(ninf));
  s.disp_right = cv::Mat(f.h, f.w, CV_32FC1, cv::Scalar::all(ninf));
  s.layer_left = cv::Mat(f.h, f.w, CV_32SC1, cv::Scalar::all(-1));
  s.layer_right = cv::Mat(f.h, f.w, CV_32SC1, cv::Scalar::all(-1));
  for (std::size_t li = 0; li < layers.size(); ++li) {
    const Layer& l = layers[li];
    const int id = static_cast<int>(li);
    // Left view: texel (x, y) itself.
    const int xe = std::min(l.x1, f.w - 1);
    for (int y = l.y0; y <= l.y1; ++y) {
      float* z = s.disp_left.ptr<float>(y);
      int* ids = s.layer_left.ptr<int>(y);
      cv::Vec3f* img = s.left.ptr<cv::Vec3f>(y);
      const cv::Vec3f* t = l.tex.ptr<cv::Vec3f>(y - l.y0);
      for (int x = l.x0; x <= xe; ++x) {
        if (!l.contains(x, y)) continue;
        const float d = static_cast<float>(l.disp(x, y));
        if (d > z[x]) {
          z[x] = d;
          ids[x] = id;
          img[x] = t[x - l.x0];
        }
      }
    }
    // Right view: xr = x - d(x, y)  <=>  x = (xr + a + c y) / (1 - b).
    const double dmin = min_over_box(l), dmax = max_over_box(l);
    const int xr0 = std::max(0, static_cast<int>(std::floor(l.x0 - dmax)) - 1);
    const int xr1 = std::min(f.w - 1, static_cast<int>(std::ceil(l.x1 - dmin)) + 1);
    const double inv = 1.0 / (1.0 - l.b);
    for (int y = l.y0; y <= l.y1; ++y) {
      float* z = s.disp_right.ptr<float>(y);
      int* ids = s.layer_right.ptr<int>(y);
      cv::Vec3f* img = s.right.ptr<cv::Vec3f>(y);
      const cv::Vec3f* t = l.tex.ptr<cv::Vec3f>(y - l.y0);
      for (int xr = xr0; xr <= xr1; ++xr) {
        const double x = (xr + l.a + l.c * y) * inv;
        if (x < l.x0 || x > l.x1 || !l.contains(x, y)) continue;
        const float d = static_cast<float>(l.disp(x, y));
        if (d > z[xr]) {
          z[xr] = d;
          ids[xr] = id;
          const double u = x - l.x0;
          const int i = static_cast<int>(std::floor(u));
          const float w1 = static_cast<float>(u - i);
          img[xr] = t[i] * (1.0f - w1) + t[i + 1] * w1;
        }
      }
    }
  }
}

// Gain / bias / gamma jitter and slight noise of one view (in place).
void photometric_jitter(Rng& rng, cv::Mat& img) {
  const double global = rng.uniform(0.9, 1.1);
  float gain[3];
  for (float& g : gain) g = static_cast<float>(global * rng.uniform(0.97, 1.03));
  const float bias = static_cast<float>(rng.uniform(-5, 5));
  const double gamma = rng.uniform(0.9, 1.1);
  const float sigma = static_cast<float>(rng.uniform(0.0, 1.5));
  FastRng r(rng.next());
  float lut[256 * 4 + 1];  // gamma curve on [0, 255] in quarter steps
  for (int i = 0; i <= 256 * 4; ++i) {
    lut[i] = static_cast<float>(255.0 * std::pow(std::min(1.0, i / 1024.0), gamma));
  }
  for (int y = 0; y < img.rows; ++y) {
    cv::Vec3f* p = img.ptr<cv::Vec3f>(y);
    for (int x = 0; x < img.cols; ++x) {
      for (int k = 0; k < 3; ++k) {
        const float v = std::clamp(p[x][k] * gain[k] + bias, 0.0f, 255.0f) * (1024.0f / 255.0f);
        const int i = std::min(1023, static_cast<int>(v));
        const float fr = v - static_cast<float>(i);
        p[x][k] = lut[i] + (lut[i + 1] - lut[i]) * fr + sigma * r.normal();
      }
    }
  }
  clamp255(img);
}

// The "final pass": the same mild blur of both views, and sensor noise.
void final_pass(Rng& rng, cv::Mat& left, cv::Mat& right) {
  const double blur = rng.uniform(0.4, 0.9);
  const float sigma = static_cast<float>(rng.uniform(0.8, 2.0));
  for (cv::Mat* img : {&left, &right}) {
    cv::GaussianBlur(*img, *img, cv::Size(0, 0), blur, blur, cv::BORDER_REFLECT_101);
    FastRng r(rng.next());
    for (int y = 0; y < img->rows; ++y) {
      float* p = img->ptr<float>(y);
      for (int x = 0; x < img->cols * 3; ++x) p[x] += sigma * r.normal();
    }
    clamp255(*img);
  }
}

}  // namespace defom::synth::detail
