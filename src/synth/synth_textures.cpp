// Synthetic scene textures: value noise, stripes and photograph crops (data/synth.h).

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

void clamp255(cv::Mat& m) {
  cv::max(m, cv::Scalar::all(0.0), m);
  cv::min(m, cv::Scalar::all(255.0), m);
}

namespace {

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

}  // namespace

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

}  // namespace defom::synth::detail
