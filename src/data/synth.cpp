// Synthetic stereo scenes with exact ground truth in the Scene Flow layout (synth.h).
#include "data/synth.h"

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

#include "io/formats.h"
#include "util/atomic_file.h"
#include "util/splitmix64.h"

namespace defom::data {

namespace {

namespace fs = std::filesystem;

constexpr double kPi = 3.14159265358979323846;

// ---- random numbers ----------------------------------------------------------------------------

using util::splitmix64;

// The seed of one random stream of one scene: (seed, part, index, stream) hashed.
std::uint64_t scene_seed(std::uint64_t seed, SynthPart part, int index, int stream) {
  std::uint64_t h = splitmix64(seed);
  h = splitmix64(h ^ (static_cast<std::uint64_t>(part) + 1) * 0x100000001B3ULL);
  h = splitmix64(h ^ static_cast<std::uint64_t>(static_cast<std::uint32_t>(index)));
  return splitmix64(h ^ static_cast<std::uint64_t>(stream) * 0xD6E8FEB86659FD93ULL);
}

// Scene-level decisions: std::mt19937_64, with portable uniform mappings (the standard
// distributions are implementation-defined).
class Rng {
 public:
  explicit Rng(std::uint64_t seed) : g_(seed) {}
  std::uint64_t next() { return g_(); }
  double uniform() { return static_cast<double>(g_() >> 11) * 0x1.0p-53; }
  double uniform(double a, double b) { return a + (b - a) * uniform(); }
  // Uniform integer in [lo, hi].
  int integer(int lo, int hi) {
    return lo + static_cast<int>(g_() % static_cast<std::uint64_t>(hi - lo + 1));
  }
  bool chance(double p) { return uniform() < p; }

 private:
  std::mt19937_64 g_;
};

// Per-pixel noise: xoshiro256** (much cheaper than the Mersenne twister), seeded from an Rng.
class FastRng {
 public:
  explicit FastRng(std::uint64_t seed) {
    for (auto& v : s_) v = seed = splitmix64(seed);
  }
  std::uint64_t next() {
    const std::uint64_t result = rotl(s_[1] * 5, 7) * 9;
    const std::uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = rotl(s_[3], 45);
    return result;
  }
  float uniform_pm1() {  // [-1, 1)
    return static_cast<float>(next() >> 40) * (2.0f / 16777216.0f) - 1.0f;
  }
  // Approximately standard normal: the sum of four 16-bit uniforms (Irwin-Hall), rescaled.
  float normal() {
    const std::uint64_t r = next();
    const float s =
        static_cast<float>((r & 0xFFFF) + ((r >> 16) & 0xFFFF) + ((r >> 32) & 0xFFFF) + (r >> 48));
    return (s * (1.0f / 65536.0f) - 2.0f) * 1.7320508f;
  }

 private:
  static std::uint64_t rotl(std::uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  std::uint64_t s_[4];
};

// ---- layers ------------------------------------------------------------------------------------

enum class ShapeKind { Plane, Rect, Ellipse, Polygon };

// One planar layer in left-view coordinates.
struct Layer {
  ShapeKind kind = ShapeKind::Plane;
  double cx = 0, cy = 0, hu = 0, hv = 0, cs = 1, sn = 0;  // centre, half axes, rotation
  std::vector<cv::Point2d> poly;                          // polygon vertices (absolute)
  double a = 0, b = 0, c = 0;                             // d(x, y) = a + b x + c y
  int x0 = 0, y0 = 0, x1 = -1, y1 = -1;                   // bounding box (inclusive), clipped
  cv::Mat tex;  // CV_32FC3, (y1 - y0 + 1) x (x1 - x0 + 2): texel (y, x) at tex(y - y0, x - x0)

  bool contains(double x, double y) const {
    switch (kind) {
      case ShapeKind::Plane:
        return true;
      case ShapeKind::Rect: {
        const double dx = x - cx, dy = y - cy;
        const double u = dx * cs + dy * sn, v = -dx * sn + dy * cs;
        return std::abs(u) <= hu && std::abs(v) <= hv;
      }
      case ShapeKind::Ellipse: {
        const double dx = x - cx, dy = y - cy;
        const double u = (dx * cs + dy * sn) / hu, v = (-dx * sn + dy * cs) / hv;
        return u * u + v * v <= 1.0;
      }
      case ShapeKind::Polygon: {
        bool inside = false;
        const std::size_t n = poly.size();
        for (std::size_t i = 0, j = n - 1; i < n; j = i++) {
          const cv::Point2d& p = poly[i];
          const cv::Point2d& q = poly[j];
          if ((p.y > y) != (q.y > y) && x < (q.x - p.x) * (y - p.y) / (q.y - p.y) + p.x) {
            inside = !inside;
          }
        }
        return inside;
      }
    }
    return false;
  }
  double disp(double x, double y) const { return a + b * x + c * y; }
};

// Scene-wide geometry.
struct Frame {
  int h = 0, w = 0;
  int wd = 0;  // width of the left-coordinate domain: the right view sees up to x = w - 1 + d
  double max_disp = 0;
};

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

// ---- textures ----------------------------------------------------------------------------------

void clamp255(cv::Mat& m) {
  cv::max(m, cv::Scalar::all(0.0), m);
  cv::min(m, cv::Scalar::all(255.0), m);
}

cv::Vec3f random_colour(Rng& rng) {
  return {static_cast<float>(rng.uniform(0, 255)), static_cast<float>(rng.uniform(0, 255)),
          static_cast<float>(rng.uniform(0, 255))};
}

// Multi-octave value noise in about [-1, 1] (CV_32FC1, h x w): random lattices of cell size
// cell, cell/2, ... upsampled bicubically and summed with weights persistence^k.
cv::Mat value_noise(FastRng& r, int h, int w, double cell, int octaves, double persistence) {
  cv::Mat acc = cv::Mat::zeros(h, w, CV_32FC1);
  double amp = 1.0, total = 0.0;
  for (int o = 0; o < octaves; ++o) {
    const double cs = std::max(1.5, cell / std::pow(2.0, o));
    const int gh = static_cast<int>(std::ceil(h / cs)) + 3;
    const int gw = static_cast<int>(std::ceil(w / cs)) + 3;
    cv::Mat g(gh, gw, CV_32FC1);
    for (int y = 0; y < gh; ++y) {
      float* p = g.ptr<float>(y);
      for (int x = 0; x < gw; ++x) p[x] = r.uniform_pm1();
    }
    cv::Mat up;
    cv::resize(
        g, up,
        cv::Size(static_cast<int>(std::lround(gw * cs)), static_cast<int>(std::lround(gh * cs))), 0,
        0, cv::INTER_CUBIC);
    const int ox = static_cast<int>(std::lround(cs)), oy = ox;  // skip the border cells
    cv::scaleAdd(up(cv::Rect(std::min(ox, up.cols - w), std::min(oy, up.rows - h), w, h)), amp, acc,
                 acc);
    total += amp;
    amp *= persistence;
  }
  acc *= 1.0 / total;
  return acc;
}

// Two colours blended by value noise (with optional per-channel detail).
cv::Mat noise_texture(Rng& rng, int h, int w) {
  FastRng r(rng.next());
  const double cell = rng.uniform(4, 64);
  const int octaves = rng.integer(2, 5);
  const double persistence = rng.uniform(0.35, 0.7);
  const cv::Mat n = value_noise(r, h, w, cell, octaves, persistence);
  const cv::Mat detail = value_noise(r, h, w, rng.uniform(1.5, 6), 2, 0.5);
  const cv::Vec3f c1 = random_colour(rng), c2 = random_colour(rng);
  const float contrast = static_cast<float>(rng.uniform(1.0, 3.0));
  const float detail_amp = static_cast<float>(rng.uniform(5, 40));
  cv::Mat tex(h, w, CV_32FC3);
  for (int y = 0; y < h; ++y) {
    const float* np = n.ptr<float>(y);
    const float* dp = detail.ptr<float>(y);
    cv::Vec3f* t = tex.ptr<cv::Vec3f>(y);
    for (int x = 0; x < w; ++x) {
      const float s = std::clamp(0.5f + contrast * np[x], 0.0f, 1.0f);
      t[x] = c1 * (1.0f - s) + c2 * s + cv::Vec3f::all(detail_amp * dp[x]);
    }
  }
  return tex;
}

// Stripes (smooth or hard) of a random period and orientation, modulated by noise.
cv::Mat stripe_texture(Rng& rng, int h, int w) {
  FastRng r(rng.next());
  const double period = rng.uniform(3, 40);
  const double phi = rng.uniform(0, kPi);
  const double phase = rng.uniform(0, 2 * kPi);
  const bool hard = rng.chance(0.5);
  const cv::Vec3f c1 = random_colour(rng), c2 = random_colour(rng);
  const cv::Mat mod = value_noise(r, h, w, rng.uniform(8, 48), 3, 0.5);
  const float mod_amp = static_cast<float>(rng.uniform(10, 50));
  const double kx = 2 * kPi * std::cos(phi) / period, ky = 2 * kPi * std::sin(phi) / period;
  cv::Mat tex(h, w, CV_32FC3);
  for (int y = 0; y < h; ++y) {
    const float* mp = mod.ptr<float>(y);
    cv::Vec3f* t = tex.ptr<cv::Vec3f>(y);
    for (int x = 0; x < w; ++x) {
      double s = 0.5 + 0.5 * std::sin(kx * x + ky * y + phase);
      if (hard) s = s > 0.5 ? 1.0 : 0.0;
      const float sf = static_cast<float>(s);
      t[x] = c1 * (1.0f - sf) + c2 * sf + cv::Vec3f::all(mod_amp * mp[x]);
    }
  }
  return tex;
}

// A crop of a photograph at a random scale / rotation with a random colour transform.
cv::Mat photo_texture(Rng& rng, const cv::Mat& photo, int h, int w) {
  const double scale = std::exp(rng.uniform(std::log(0.35), std::log(1.6)));  // src px per px
  const double angle = rng.chance(0.3) ? rng.uniform(-kPi, kPi) : 0.0;
  const double sx = rng.uniform(0, photo.cols - 1), sy = rng.uniform(0, photo.rows - 1);
  // Inverse map dst -> src: src = s R (dst - centre) + (sx, sy).
  const double ca = std::cos(angle) * scale, sa = std::sin(angle) * scale;
  const double dcx = 0.5 * (w - 1), dcy = 0.5 * (h - 1);
  cv::Matx23d m(ca, -sa, sx - ca * dcx + sa * dcy, sa, ca, sy - sa * dcx - ca * dcy);
  cv::Mat u8;
  cv::warpAffine(photo, u8, m, cv::Size(w, h), cv::INTER_LINEAR | cv::WARP_INVERSE_MAP,
                 cv::BORDER_REFLECT_101);
  int perm[3] = {0, 1, 2};
  for (int i = 2; i > 0; --i) std::swap(perm[i], perm[rng.integer(0, i)]);
  const float global = static_cast<float>(rng.uniform(0.7, 1.3));
  float gain[3], bias[3];
  for (int k = 0; k < 3; ++k) {
    gain[k] = global * static_cast<float>(rng.uniform(0.8, 1.2));
    bias[k] = static_cast<float>(rng.uniform(-25, 25));
  }
  const bool invert = rng.chance(0.15);
  const bool shade = rng.chance(0.3);
  cv::Mat shading;
  if (shade) {
    FastRng r(rng.next());
    shading = value_noise(r, h, w, rng.uniform(24, 96), 2, 0.5);
  }
  cv::Mat tex(h, w, CV_32FC3);
  for (int y = 0; y < h; ++y) {
    const cv::Vec3b* s = u8.ptr<cv::Vec3b>(y);
    cv::Vec3f* t = tex.ptr<cv::Vec3f>(y);
    const float* sh = shade ? shading.ptr<float>(y) : nullptr;
    for (int x = 0; x < w; ++x) {
      const float mul = sh ? 1.0f + 0.5f * sh[x] : 1.0f;
      for (int k = 0; k < 3; ++k) {
        float v = static_cast<float>(s[x][perm[k]]);
        if (invert) v = 255.0f - v;
        t[x][k] = (v * gain[k] + bias[k]) * mul;
      }
    }
  }
  return tex;
}

// A texture for a h x w patch: photograph (when available), value noise or stripes, optionally
// with fine texel noise; clamped to [0, 255].
cv::Mat make_texture(Rng& rng, const std::vector<cv::Mat>& photos, int h, int w) {
  cv::Mat tex;
  const double pick = rng.uniform();
  if (!photos.empty() && pick < 0.6) {
    const cv::Mat& photo =
        photos[static_cast<std::size_t>(rng.integer(0, static_cast<int>(photos.size()) - 1))];
    tex = photo_texture(rng, photo, h, w);
  } else if (pick < (photos.empty() ? 0.65 : 0.85)) {
    tex = noise_texture(rng, h, w);
  } else {
    tex = stripe_texture(rng, h, w);
  }
  if (rng.chance(0.5)) {
    FastRng r(rng.next());
    const float amp = static_cast<float>(rng.uniform(2, 8));
    for (int y = 0; y < h; ++y) {
      cv::Vec3f* t = tex.ptr<cv::Vec3f>(y);
      for (int x = 0; x < w; ++x) t[x] += cv::Vec3f::all(amp * r.normal());
    }
  }
  clamp255(tex);
  return tex;
}

// ---- scene -------------------------------------------------------------------------------------

// The layers of one scene (background first), textures not yet made.
std::vector<Layer> make_layers(Rng& rng, const SynthOptions& opts, SynthPart part, const Frame& f) {
  const double m = f.max_disp;
  const double size = std::sqrt(static_cast<double>(f.h) * f.w);
  const double gap = std::max(0.5, 0.02 * m);  // objects are this much nearer than the background
  const double hi = 0.97 * m;
  std::vector<Layer> layers;
  double bg_max = 0;
  int n_objects = 0;
  double size_factor = 1.0;
  double probs[3] = {0.35, 0.3, 0.35};  // rectangle, ellipse, polygon
  if (part == SynthPart::Driving) {
    // A far wall, and a ground plane from just below the horizon to the bottom.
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
    bg_max = dw;
    n_objects = rng.integer((opts.min_objects + 1) / 2, (opts.max_objects + 1) / 2);
    probs[0] = 0.7;
    probs[1] = 0.1;
    probs[2] = 0.2;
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
  } else {
    Layer bg = full_plane(f);
    set_plane(rng, bg, std::max(0.3, 0.01 * m), std::max(0.6, 0.2 * m), 0.5, 0.1 * m / f.w,
              {0.5 * f.wd, 0.5 * f.h});
    bg_max = max_over_box(bg);
    layers.push_back(bg);
    if (part == SynthPart::Monkaa) {
      // Fewer, larger objects (Monkaa's characters are close to the camera).
      n_objects = rng.integer((opts.min_objects + 1) / 2, (opts.max_objects + 1) / 2);
      size_factor = 1.8;
      probs[0] = 0.2;
      probs[1] = 0.4;
      probs[2] = 0.4;
    } else {
      n_objects = rng.integer(opts.min_objects, opts.max_objects);
    }
    for (int k = 0; k < n_objects; ++k) {
      const double r = size * rng.uniform(0.04, 0.28) * size_factor;
      Layer l =
          random_shape(rng, rng.uniform(-0.1, 1.1) * f.w, rng.uniform(-0.1, 1.1) * f.h, r, probs);
      set_plane(rng, l, bg_max + gap, hi, 0.4, 0.1, shape_extent(l));
      if (clip_box(l, f)) layers.push_back(l);
    }
  }
  if (opts.integer_disparity) {
    // Fronto-parallel at integer disparities, objects still nearer than the background.
    const double top = std::ceil(m) - 1;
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

Frame frame_of(const SynthOptions& opts) {
  Frame f;
  f.h = opts.height;
  f.w = opts.width;
  f.max_disp = opts.max_disp;
  f.wd = f.w + static_cast<int>(std::ceil(opts.max_disp)) + 2;
  return f;
}

std::string pad4(int v) {
  char buf[16];
  std::snprintf(buf, sizeof(buf), "%04d", v);
  return buf;
}

const char* part_name(SynthPart p) {
  switch (p) {
    case SynthPart::ThingsTrain:
      return "FlyingThings3D TRAIN";
    case SynthPart::Monkaa:
      return "Monkaa";
    case SynthPart::Driving:
      return "Driving";
    case SynthPart::ThingsTest:
      return "FlyingThings3D TEST";
  }
  return "?";
}

nlohmann::json marker_json(const SynthOptions& opts, const SynthCounts& n, bool complete) {
  nlohmann::json j;
  j["generator"] = "defom_synth";
  j["complete"] = complete;
  j["seed"] = opts.seed;
  j["height"] = opts.height;
  j["width"] = opts.width;
  j["max_disp"] = opts.max_disp;
  j["photometric"] = opts.photometric;
  j["final_pass"] = opts.final_pass;
  j["integer_disparity"] = opts.integer_disparity;
  j["layout"] = opts.layout;
  j["min_objects"] = opts.min_objects;
  j["max_objects"] = opts.max_objects;
  j["frames_per_sequence"] = opts.frames_per_sequence;
  j["texture_dir"] = opts.texture_dir;
  j["pairs"] = {{"FlyingThings3D/TRAIN", n.things_train},
                {"Monkaa", n.monkaa},
                {"Driving", n.driving},
                {"FlyingThings3D/TEST", n.things_test}};
  return j;
}

int resolve_threads(int threads) {
  return threads > 0 ? threads
                     : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
}

}  // namespace

// ---- public ------------------------------------------------------------------------------------

std::string SynthPair::image(const std::string& pass, const std::string& view) const {
  return sub + "/frames_" + pass + "pass/" + seq + "/" + view + "/" + frame + ".png";
}

std::string SynthPair::disparity(const std::string& view) const {
  return sub + "/disparity/" + seq + "/" + view + "/" + frame + ".pfm";
}

SynthCounts synthetic_counts(const SynthOptions& o) {
  auto bad = [](const std::string& what) { throw std::invalid_argument("synth: " + what); };
  if (o.train < 0 || o.test < 0) bad("negative pair count");
  if (o.height < 16 || o.width < 16) bad("image size must be at least 16x16");
  if (!(o.max_disp >= 4.0f) || o.max_disp > static_cast<float>(o.width)) {
    bad("max_disp must lie in [4, width]");
  }
  if (o.min_objects < 0 || o.max_objects < o.min_objects || o.max_objects > 1000) {
    bad("need 0 <= min_objects <= max_objects <= 1000");
  }
  if (o.frames_per_sequence < 1) bad("frames_per_sequence must be >= 1");
  SynthCounts n;
  n.things_test = o.test;
  n.monkaa = o.monkaa;
  n.driving = o.driving;
  if (n.monkaa < 0 || n.driving < 0) {
    if (o.train > 0 && o.train < 3) {
      bad("train must be 0 or at least 3 (Scene Flow training needs FlyingThings3D, Monkaa and "
          "Driving pairs)");
    }
    const int automatic = o.train == 0 ? 0 : std::max(1, o.train / 10);
    if (n.monkaa < 0) n.monkaa = automatic;
    if (n.driving < 0) n.driving = automatic;
  }
  n.things_train = o.train - n.monkaa - n.driving;
  if (n.things_train < 0 || (o.train > 0 && n.things_train == 0)) {
    bad("monkaa + driving must leave at least one FlyingThings3D TRAIN pair of the " +
        std::to_string(o.train) + " training pairs");
  }
  return n;
}

std::vector<SynthPair> synthetic_layout(const SynthOptions& opts) {
  const SynthCounts n = synthetic_counts(opts);
  const int fps = opts.frames_per_sequence;
  std::vector<SynthPair> out;
  out.reserve(static_cast<std::size_t>(n.things_train + n.monkaa + n.driving + n.things_test));
  auto things = [&](SynthPart part, int count, const char* split, int per_letter) {
    for (int i = 0; i < count; ++i) {
      SynthPair p;
      p.part = part;
      p.index = i;
      p.sub = "FlyingThings3D";
      const int seq = i / fps;
      const int letter = std::min(seq / per_letter, 2);
      p.seq = std::string(split) + "/" + std::string(1, static_cast<char>('A' + letter)) + "/" +
              pad4(seq - letter * per_letter);
      p.frame = pad4(6 + i % fps);
      out.push_back(std::move(p));
    }
  };
  things(SynthPart::ThingsTrain, n.things_train, "TRAIN", 750);
  for (int i = 0; i < n.monkaa; ++i) {
    SynthPair p;
    p.part = SynthPart::Monkaa;
    p.index = i;
    p.sub = "Monkaa";
    p.seq = "synth_" + pad4(i / fps);
    p.frame = pad4(i % fps);
    out.push_back(std::move(p));
  }
  static const char* const kDriving[8] = {
      "15mm_focallength/scene_backwards/fast", "15mm_focallength/scene_backwards/slow",
      "15mm_focallength/scene_forwards/fast",  "15mm_focallength/scene_forwards/slow",
      "35mm_focallength/scene_backwards/fast", "35mm_focallength/scene_backwards/slow",
      "35mm_focallength/scene_forwards/fast",  "35mm_focallength/scene_forwards/slow"};
  for (int i = 0; i < n.driving; ++i) {
    SynthPair p;
    p.part = SynthPart::Driving;
    p.index = i;
    p.sub = "Driving";
    const int block = i / fps;  // blocks of fps frames go to the 8 folders in turn
    p.seq = kDriving[block % 8];
    p.frame = pad4((block / 8) * fps + i % fps + 1);
    out.push_back(std::move(p));
  }
  things(SynthPart::ThingsTest, n.things_test, "TEST", 50);
  return out;
}

std::vector<cv::Mat> load_synthetic_textures(const std::string& dir, int threads) {
  std::error_code ec;
  if (dir.empty() || !fs::is_directory(dir, ec)) return {};
  std::vector<std::string> files;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    std::string ext = e.path().extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(),
                   [](unsigned char ch) { return static_cast<char>(std::tolower(ch)); });
    if ((ext == ".jpg" || ext == ".jpeg" || ext == ".png") && e.is_regular_file(ec)) {
      files.push_back(e.path().string());
    }
  }
  std::sort(files.begin(), files.end());
  std::vector<cv::Mat> loaded(files.size());  // empty = skipped
  auto load = [&](std::size_t i) {
    cv::Mat bgr = cv::imread(files[i], cv::IMREAD_COLOR);
    if (bgr.empty() || bgr.rows < 64 || bgr.cols < 64) return;
    const int longest = std::max(bgr.rows, bgr.cols);
    if (longest > 512) {
      const double s = 512.0 / longest;
      cv::resize(bgr, bgr,
                 cv::Size(std::max(1, static_cast<int>(std::lround(bgr.cols * s))),
                          std::max(1, static_cast<int>(std::lround(bgr.rows * s)))),
                 0, 0, cv::INTER_AREA);
    }
    cv::Mat gray;
    cv::cvtColor(bgr, gray, cv::COLOR_BGR2GRAY);
    cv::Scalar mean, stddev;
    cv::meanStdDev(gray, mean, stddev);
    if (stddev[0] < 8.0) return;  // almost uniform: useless as a texture
    cv::cvtColor(bgr, loaded[i], cv::COLOR_BGR2RGB);
  };
  const int n = std::max(1, std::min(resolve_threads(threads), static_cast<int>(files.size())));
  std::vector<std::thread> pool;
  for (int t = 0; t < n; ++t) {
    pool.emplace_back([&, t]() {
      for (std::size_t i = static_cast<std::size_t>(t); i < files.size();
           i += static_cast<std::size_t>(n)) {
        try {
          load(i);
        } catch (const std::exception&) {
          loaded[i].release();  // an undecodable file is skipped like a too small one
        }
      }
    });
  }
  for (std::thread& t : pool) t.join();
  std::vector<cv::Mat> photos;
  for (cv::Mat& m : loaded) {
    if (!m.empty()) photos.push_back(std::move(m));
  }
  return photos;
}

SynthScene render_synthetic_scene(const SynthOptions& opts, SynthPart part, int index,
                                  const std::vector<cv::Mat>& photos) {
  synthetic_counts(opts);  // validates the options
  const Frame f = frame_of(opts);
  Rng rng(scene_seed(opts.seed, part, index, 0));
  std::vector<Layer> layers = make_layers(rng, opts, part, f);
  for (Layer& l : layers) l.tex = make_texture(rng, photos, l.y1 - l.y0 + 1, l.x1 - l.x0 + 2);
  SynthScene s;
  render(layers, f, s);
  if (opts.photometric) {
    Rng prng(scene_seed(opts.seed, part, index, 1));
    photometric_jitter(prng, s.left);
    photometric_jitter(prng, s.right);
  }
  return s;
}

SynthReport generate_synthetic(const SynthOptions& opts, std::ostream* progress) {
  const auto t0 = std::chrono::steady_clock::now();
  if (opts.out.empty()) throw std::invalid_argument("synth: no output folder given");
  const SynthCounts counts = synthetic_counts(opts);
  const std::vector<SynthPair> pairs = synthetic_layout(opts);
  const fs::path out(opts.out);
  const fs::path marker = out / "defom_synth.json";
  if (opts.layout != "sceneflow" && opts.layout != "list")
    throw std::invalid_argument("synth: unknown layout '" + opts.layout +
                                "' (expected sceneflow or list)");
  const bool list = opts.layout == "list";
  const std::vector<std::string> subs =
      list ? std::vector<std::string>{"train", "test", "train.txt", "test.txt"}
           : std::vector<std::string>{"FlyingThings3D", "Monkaa", "Driving"};
  std::error_code ec;
  bool existing = false;
  for (const std::string& sub : subs) existing = existing || fs::exists(out / sub, ec);
  if (existing) {
    if (!opts.overwrite) {
      throw std::runtime_error("synth: " + opts.out + " already holds a " +
                               (list ? "list layout" : "Scene Flow tree") +
                               "; pass --overwrite to replace an earlier defom_synth output");
    }
    if (!fs::is_regular_file(marker, ec)) {
      throw std::runtime_error("synth: refusing to overwrite " + opts.out + ": no " +
                               marker.string() + " (not written by defom_synth)");
    }
    for (const std::string& sub : subs) {
      fs::remove_all(out / sub, ec);
      if (ec) throw std::runtime_error("synth: cannot remove " + (out / sub).string());
    }
  }
  util::write_file_atomic(marker.string(), marker_json(opts, counts, false).dump(2) + "\n");

  const std::vector<cv::Mat> photos = load_synthetic_textures(opts.texture_dir, opts.threads);
  if (progress) {
    *progress << "synth: " << pairs.size() << " pairs of " << opts.height << "x" << opts.width
              << " (" << counts.things_train << " FlyingThings3D TRAIN, " << counts.monkaa
              << " Monkaa, " << counts.driving << " Driving, " << counts.things_test
              << " FlyingThings3D TEST), "
              << (photos.empty() ? std::string("procedural textures only")
                                 : std::to_string(photos.size()) + " photographs as textures")
              << " -> " << opts.out << std::endl;
  }

  const int threads =
      std::max(1, std::min(resolve_threads(opts.threads), static_cast<int>(pairs.size())));
  std::atomic<std::size_t> next{0}, done{0};
  std::atomic<bool> failed{false};
  std::exception_ptr error;
  std::mutex mu;
  float dmin = std::numeric_limits<float>::infinity();
  float dmax = -std::numeric_limits<float>::infinity();
  const std::size_t step = std::max<std::size_t>(1, pairs.size() / 20);
  const std::string root = out.string();
  // The list layout: pair i's split and its index there (generation order).
  const std::size_t n_train =
      static_cast<std::size_t>(counts.things_train + counts.monkaa + counts.driving);
  auto list_path = [&](std::size_t i, const char* what, const char* ext) {
    char k[16];
    std::snprintf(k, sizeof k, "%06zu", i < n_train ? i : i - n_train);
    return std::string(i < n_train ? "train/" : "test/") + what + "/" + k + ext;
  };

  auto work = [&]() {
    float lmin = std::numeric_limits<float>::infinity();
    float lmax = -std::numeric_limits<float>::infinity();
    while (!failed.load()) {
      const std::size_t i = next.fetch_add(1);
      if (i >= pairs.size()) break;
      const SynthPair& p = pairs[i];
      try {
        SynthScene s = render_synthetic_scene(opts, p.part, p.index, photos);
        for (const cv::Mat* d : {&s.disp_left, &s.disp_right}) {
          double lo = 0, hi = 0;
          cv::minMaxLoc(*d, &lo, &hi);
          lmin = std::min(lmin, static_cast<float>(lo));
          lmax = std::max(lmax, static_cast<float>(hi));
        }
        cv::Mat u8;
        if (list) {
          // One pass: the final one (what defom_eval's things evaluates) unless it is off.
          if (opts.final_pass) {
            Rng frng(scene_seed(opts.seed, p.part, p.index, 2));
            final_pass(frng, s.left, s.right);
          }
          s.left.convertTo(u8, CV_8U);
          io::write_image_rgb(root + "/" + list_path(i, "left", ".png"), u8);
          s.right.convertTo(u8, CV_8U);
          io::write_image_rgb(root + "/" + list_path(i, "right", ".png"), u8);
          io::write_pfm(root + "/" + list_path(i, "disparity", ".pfm"), s.disp_left);
          const std::size_t k = done.fetch_add(1) + 1;
          if (progress && (k % step == 0 || k == pairs.size())) {
            std::lock_guard<std::mutex> lock(mu);
            *progress << "synth: " << k << "/" << pairs.size() << " pairs" << std::endl;
          }
          continue;
        }
        s.left.convertTo(u8, CV_8U);
        io::write_image_rgb(root + "/" + p.image("clean", "left"), u8);
        s.right.convertTo(u8, CV_8U);
        io::write_image_rgb(root + "/" + p.image("clean", "right"), u8);
        io::write_pfm(root + "/" + p.disparity("left"), s.disp_left);
        io::write_pfm(root + "/" + p.disparity("right"), s.disp_right);
        if (opts.final_pass) {
          Rng frng(scene_seed(opts.seed, p.part, p.index, 2));
          final_pass(frng, s.left, s.right);
          s.left.convertTo(u8, CV_8U);
          io::write_image_rgb(root + "/" + p.image("final", "left"), u8);
          s.right.convertTo(u8, CV_8U);
          io::write_image_rgb(root + "/" + p.image("final", "right"), u8);
        }
      } catch (const std::exception& e) {
        std::lock_guard<std::mutex> lock(mu);
        if (!error) {
          error = std::make_exception_ptr(std::runtime_error(
              "synth: " + std::string(part_name(p.part)) + " pair " + std::to_string(p.index) +
              " (" + p.image("clean", "left") + "): " + e.what()));
        }
        failed.store(true);
        break;
      }
      const std::size_t k = done.fetch_add(1) + 1;
      if (progress && (k % step == 0 || k == pairs.size())) {
        const double sec =
            std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        std::lock_guard<std::mutex> lock(mu);
        *progress << "synth: " << k << "/" << pairs.size() << " pairs (" << (100 * k / pairs.size())
                  << "%), " << std::fixed << std::setprecision(1) << sec << " s"
                  << std::defaultfloat << std::endl;
      }
    }
    std::lock_guard<std::mutex> lock(mu);
    dmin = std::min(dmin, lmin);
    dmax = std::max(dmax, lmax);
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < threads; ++t) pool.emplace_back(work);
  work();
  for (std::thread& t : pool) t.join();
  if (error) std::rethrow_exception(error);
  if (list) {
    // The lists last: an interrupted generation leaves none.
    std::string train, test;
    for (std::size_t i = 0; i < pairs.size(); ++i) {
      (i < n_train ? train : test) += list_path(i, "left", ".png") + " " +
                                      list_path(i, "right", ".png") + " " +
                                      list_path(i, "disparity", ".pfm") + "\n";
    }
    util::write_file_atomic((out / "train.txt").string(), train);
    util::write_file_atomic((out / "test.txt").string(), test);
  }

  util::write_file_atomic(marker.string(), marker_json(opts, counts, true).dump(2) + "\n");
  SynthReport r;
  r.out = opts.out;
  r.things_train = counts.things_train;
  r.monkaa = counts.monkaa;
  r.driving = counts.driving;
  r.things_test = counts.things_test;
  r.textures = static_cast<int>(photos.size());
  r.files = pairs.size() * (list ? 3 : opts.final_pass ? 6 : 4);
  r.min_disp = pairs.empty() ? 0.0f : dmin;
  r.max_disp = pairs.empty() ? 0.0f : dmax;
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return r;
}

}  // namespace defom::data
