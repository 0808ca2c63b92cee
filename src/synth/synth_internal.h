// Internal to the synthetic scenes (data/synth.cpp, data/synth_scene.cpp,
// data/synth_textures.cpp): the random streams, the layer model, and the scene steps.
#pragma once

#include <cmath>
#include <cstdint>
#include <opencv2/core.hpp>
#include <random>
#include <vector>

#include "synth/synth.h"
#include "util/splitmix64.h"

namespace defom::synth::detail {

using util::splitmix64;

constexpr double kPi = 3.14159265358979323846;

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

// Clamps every channel to [0, 255] (in place).
void clamp255(cv::Mat& m);

// A texture for a h x w patch: photograph (when available), value noise or stripes, optionally
// with fine texel noise; clamped to [0, 255] (data/synth_textures.cpp).
cv::Mat make_texture(Rng& rng, const std::vector<cv::Mat>& photos, int h, int w);

// The layers of one scene (background first), textures not yet made (data/synth_scene.cpp).
std::vector<Layer> make_layers(Rng& rng, const SynthOptions& opts, SynthPart part, const Frame& f);
// Renders both views with a per-pixel z-buffer (synth.h).
void render(const std::vector<Layer>& layers, const Frame& f, SynthScene& s);
// Gain / bias / gamma jitter and slight noise of one view (in place).
void photometric_jitter(Rng& rng, cv::Mat& img);
// The "final pass": the same mild blur of both views, and sensor noise.
void final_pass(Rng& rng, cv::Mat& left, cv::Mat& right);

}  // namespace defom::synth::detail
