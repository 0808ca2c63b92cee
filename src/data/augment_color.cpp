// The photometric steps of the reference augmentation: PIL-exact colour jitter (brightness,
// contrast, saturation, hue, gamma) and the eraser (see augment.h).
#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <utility>

#include "data/augment.h"
#include "io/config.h"

namespace defom::data {

// ---- photometric primitives -------------------------------------------------------------------

namespace {

inline std::uint8_t clip8(int v) {
  return static_cast<std::uint8_t>(v < 0 ? 0 : (v > 255 ? 255 : v));
}

// PIL ImagingBlend: truncation of in1 + alpha * (in2 - in1), clamped (alpha is a C float).
inline std::uint8_t pil_blend(int in1, int in2, float alpha) {
  const float t = static_cast<float>(in1) + alpha * static_cast<float>(in2 - in1);
  if (t <= 0.0f) return 0;
  if (t >= 255.0f) return 255;
  return static_cast<std::uint8_t>(t);
}

inline int pil_l(const std::uint8_t* p) {
  return static_cast<int>((p[0] * 19595u + p[1] * 38470u + p[2] * 7471u + 0x8000u) >> 16);
}

void check_rgb8(const cv::Mat& m, const char* what) {
  if (m.type() != CV_8UC3)
    throw std::invalid_argument(std::string(what) + ": expects a CV_8UC3 RGB image");
}

// Applies a 256-entry LUT to every channel.
void apply_lut(cv::Mat& rgb8, const std::array<std::uint8_t, 256>& lut) {
  for (int y = 0; y < rgb8.rows; ++y) {
    std::uint8_t* p = rgb8.ptr<std::uint8_t>(y);
    const int n = rgb8.cols * 3;
    for (int i = 0; i < n; ++i) p[i] = lut[p[i]];
  }
}

// PIL's 8-bit HSV conversions (Convert.c rgb2hsv_row / hsv2rgb), table driven. Every value
// that depends on at most two 8-bit inputs is tabulated with PIL's own float/double arithmetic,
// so the results equal PIL's; the two that depend on three (q and t of hsv2rgb) are computed
// per pixel the same way.
struct HsvTables {
  // rgb -> hsv. With cr = maxc - minc > 0, PIL's hue depends on which channel is the maximum
  // and on the two other channels' distances to it (whose maximum is cr).
  std::vector<std::uint8_t> hue_r;  // [(maxc-g)*256 + (maxc-b)], r == maxc
  std::vector<std::uint8_t> hue_g;  // [(maxc-r)*256 + (maxc-b)], g == maxc (r < maxc)
  std::vector<std::uint8_t> hue_b;  // [(maxc-r)*256 + (maxc-g)], b == maxc (r, g < maxc)
  std::vector<std::uint8_t> sat;    // [cr*256 + maxc]
  // hsv -> rgb
  std::array<int, 256> sector{};
  std::array<float, 256> frac{};
  std::array<float, 256> fs{};
  std::vector<std::uint8_t> p;  // [s*256 + v]

  HsvTables() : hue_r(65536), hue_g(65536), hue_b(65536), sat(65536), p(65536) {
    auto hue8 = [](double h_expr) {
      float h = static_cast<float>(h_expr);
      h = static_cast<float>(std::fmod(h / 6.0 + 1.0, 1.0));
      return clip8(static_cast<int>(h * 255.0));
    };
    for (int a = 0; a < 256; ++a)
      for (int b = 0; b < 256; ++b) {
        const int m = std::max(a, b);
        if (m == 0) continue;
        const float cr = static_cast<float>(m);
        const float da = static_cast<float>(a) / cr, db = static_cast<float>(b) / cr;
        hue_r[a * 256 + b] = hue8(db - da);        // bc - gc
        hue_g[a * 256 + b] = hue8(2.0 + da - db);  // 2 + rc - bc
        hue_b[a * 256 + b] = hue8(4.0 + db - da);  // 4 + gc - rc
      }
    for (int cr = 0; cr < 256; ++cr)
      for (int maxc = 1; maxc < 256; ++maxc) {
        const float s = static_cast<float>(cr) / static_cast<float>(maxc);
        sat[cr * 256 + maxc] = clip8(static_cast<int>(s * 255.0));
      }
    for (int h = 0; h < 256; ++h) {
      sector[h] = static_cast<int>(std::floor(static_cast<float>(h) * 6.0 / 255.0));
      frac[h] =
          static_cast<float>(static_cast<float>(h) * 6.0 / 255.0 - static_cast<float>(sector[h]));
      fs[h] = static_cast<float>(static_cast<float>(h) / 255.0);
    }
    for (int s = 0; s < 256; ++s)
      for (int v = 0; v < 256; ++v)
        p[s * 256 + v] = clip8(static_cast<int>(std::round(static_cast<float>(v) * (1.0 - fs[s]))));
  }
};

const HsvTables& hsv_tables() {
  static const HsvTables tables;
  return tables;
}

// rgb -> PIL hsv -> hue + shift (mod 256) -> rgb, in place.
inline void pil_shift_hue(std::uint8_t* px, int shift, const HsvTables& t) {
  const int r = px[0], g = px[1], b = px[2];
  const int maxc = std::max(r, std::max(g, b));
  const int minc = std::min(r, std::min(g, b));
  if (maxc == minc) return;  // h = s = 0 -> (v, v, v): unchanged
  const int cr = maxc - minc;
  int h;
  if (r == maxc)
    h = t.hue_r[(maxc - g) * 256 + (maxc - b)];
  else if (g == maxc)
    h = t.hue_g[(maxc - r) * 256 + (maxc - b)];
  else
    h = t.hue_b[(maxc - r) * 256 + (maxc - g)];
  const int s = t.sat[cr * 256 + maxc];
  const std::uint8_t v = static_cast<std::uint8_t>(maxc);
  if (s == 0) {
    px[0] = px[1] = px[2] = v;
    return;
  }
  h = (h + shift) & 0xff;
  const float f = t.frac[h], fs = t.fs[s];
  const std::uint8_t up = t.p[s * 256 + maxc];
  // C round() of a non-negative value = floor(x + 0.5).
  const std::uint8_t uq =
      clip8(static_cast<int>(static_cast<float>(maxc) * (1.0 - static_cast<double>(fs * f)) + 0.5));
  const std::uint8_t ut =
      clip8(static_cast<int>(static_cast<float>(maxc) * (1.0 - fs * (1.0 - f)) + 0.5));
  switch (t.sector[h] % 6) {
    case 0:
      px[0] = v, px[1] = ut, px[2] = up;
      break;
    case 1:
      px[0] = uq, px[1] = v, px[2] = up;
      break;
    case 2:
      px[0] = up, px[1] = v, px[2] = ut;
      break;
    case 3:
      px[0] = up, px[1] = uq, px[2] = v;
      break;
    case 4:
      px[0] = ut, px[1] = up, px[2] = v;
      break;
    default:
      px[0] = v, px[1] = up, px[2] = uq;
      break;
  }
}

}  // namespace

cv::Mat pil_grayscale(const cv::Mat& rgb8) {
  check_rgb8(rgb8, "pil_grayscale");
  cv::Mat out(rgb8.size(), CV_8UC1);
  for (int y = 0; y < rgb8.rows; ++y) {
    const std::uint8_t* p = rgb8.ptr<std::uint8_t>(y);
    std::uint8_t* o = out.ptr<std::uint8_t>(y);
    for (int x = 0; x < rgb8.cols; ++x) o[x] = static_cast<std::uint8_t>(pil_l(p + 3 * x));
  }
  return out;
}

std::uint64_t pil_grayscale_sum(const cv::Mat& rgb8) {
  check_rgb8(rgb8, "pil_grayscale_sum");
  std::uint64_t sum = 0;
  for (int y = 0; y < rgb8.rows; ++y) {
    const std::uint8_t* p = rgb8.ptr<std::uint8_t>(y);
    std::uint64_t row = 0;
    for (int x = 0; x < rgb8.cols; ++x) row += static_cast<std::uint64_t>(pil_l(p + 3 * x));
    sum += row;
  }
  return sum;
}

void adjust_brightness(cv::Mat& rgb8, double factor) {
  check_rgb8(rgb8, "adjust_brightness");
  std::array<std::uint8_t, 256> lut;
  const float a = static_cast<float>(factor);
  for (int v = 0; v < 256; ++v) lut[v] = pil_blend(0, v, a);
  apply_lut(rgb8, lut);
}

void adjust_contrast(cv::Mat& rgb8, double factor, int mean) {
  check_rgb8(rgb8, "adjust_contrast");
  if (mean < 0) {
    const double n = static_cast<double>(rgb8.total());
    mean = n > 0 ? static_cast<int>(static_cast<double>(pil_grayscale_sum(rgb8)) / n + 0.5) : 0;
  }
  std::array<std::uint8_t, 256> lut;
  const float a = static_cast<float>(factor);
  for (int v = 0; v < 256; ++v) lut[v] = pil_blend(mean, v, a);
  apply_lut(rgb8, lut);
}

void adjust_saturation(cv::Mat& rgb8, double factor) {
  check_rgb8(rgb8, "adjust_saturation");
  // blend(L, c) for every (L, c): one table lookup per channel.
  std::vector<std::uint8_t> table(256 * 256);
  const float a = static_cast<float>(factor);
  for (int l = 0; l < 256; ++l)
    for (int c = 0; c < 256; ++c) table[l * 256 + c] = pil_blend(l, c, a);
  for (int y = 0; y < rgb8.rows; ++y) {
    std::uint8_t* p = rgb8.ptr<std::uint8_t>(y);
    for (int x = 0; x < rgb8.cols; ++x, p += 3) {
      const std::uint8_t* row = table.data() + pil_l(p) * 256;
      p[0] = row[p[0]];
      p[1] = row[p[1]];
      p[2] = row[p[2]];
    }
  }
}

void adjust_hue(cv::Mat& rgb8, double hue_factor) {
  check_rgb8(rgb8, "adjust_hue");
  if (!(hue_factor >= -0.5 && hue_factor <= 0.5))
    throw std::invalid_argument("adjust_hue: hue_factor must be in [-0.5, 0.5]");
  // torchvision: np_h += np.array(hue_factor * 255).astype(np.uint8) (truncation, mod 256).
  const int shift = ((static_cast<int>(hue_factor * 255.0) % 256) + 256) % 256;
  // Even with shift 0 the reference round-trips through PIL's 8-bit HSV (not exactly the
  // identity), so this does too.
  const HsvTables& t = hsv_tables();
  for (int y = 0; y < rgb8.rows; ++y) {
    std::uint8_t* p = rgb8.ptr<std::uint8_t>(y);
    for (int x = 0; x < rgb8.cols; ++x, p += 3) pil_shift_hue(p, shift, t);
  }
}

void adjust_gamma(cv::Mat& rgb8, double gamma, double gain) {
  check_rgb8(rgb8, "adjust_gamma");
  if (gamma < 0) throw std::invalid_argument("adjust_gamma: gamma must not be negative");
  std::array<std::uint8_t, 256> lut;
  for (int v = 0; v < 256; ++v)
    lut[v] = clip8(static_cast<int>((255 + 1 - 1e-3) * gain * std::pow(v / 255.0, gamma)));
  apply_lut(rgb8, lut);
}

ColorJitterRanges dense_jitter_ranges(const AugmentParams& p) {
  ColorJitterRanges r;
  r.brightness = {0.6, 1.4};
  r.contrast = {0.6, 1.4};
  r.saturation = p.saturation_range;
  r.hue = {-0.5 / 3.14, 0.5 / 3.14};
  r.gamma = p.gamma;
  return r;
}

ColorJitterRanges sparse_jitter_ranges(const AugmentParams& p) {
  ColorJitterRanges r;
  r.brightness = {0.7, 1.3};
  r.contrast = {0.7, 1.3};
  r.saturation = p.sparse_saturation_range;
  r.hue = {-0.3 / 3.14, 0.3 / 3.14};
  r.gamma = p.gamma;
  return r;
}

ColorJitterDraw draw_color_jitter(const ColorJitterRanges& r, Rng& rng) {
  ColorJitterDraw d;
  // torch.randperm(4), then the four factors in this order (ColorJitter.get_params).
  const std::vector<std::size_t> perm = random_permutation(4, rng);
  for (int i = 0; i < 4; ++i) d.order[i] = static_cast<int>(perm[i]);
  d.brightness = uniform(rng, r.brightness[0], r.brightness[1]);
  d.contrast = uniform(rng, r.contrast[0], r.contrast[1]);
  d.saturation = uniform(rng, r.saturation[0], r.saturation[1]);
  d.hue = uniform(rng, r.hue[0], r.hue[1]);
  if (!r.gamma.empty()) {
    // AdjustGamma.__call__: gain first, then gamma.
    d.use_gamma = true;
    const double gain_lo = r.gamma.size() >= 4 ? r.gamma[2] : 1.0;
    const double gain_hi = r.gamma.size() >= 4 ? r.gamma[3] : 1.0;
    d.gain = uniform(rng, gain_lo, gain_hi);
    d.gamma = uniform(rng, r.gamma[0], r.gamma[1]);
  }
  return d;
}

void apply_color_jitter(const std::vector<cv::Mat*>& images, const ColorJitterDraw& d) {
  for (const cv::Mat* m : images) check_rgb8(*m, "apply_color_jitter");
  for (int op : d.order) {
    switch (op) {
      case 0:
        for (cv::Mat* m : images) adjust_brightness(*m, d.brightness);
        break;
      case 1: {
        std::uint64_t sum = 0;
        double n = 0;
        for (cv::Mat* m : images) {
          sum += pil_grayscale_sum(*m);
          n += static_cast<double>(m->total());
        }
        const int mean = n > 0 ? static_cast<int>(static_cast<double>(sum) / n + 0.5) : 0;
        for (cv::Mat* m : images) adjust_contrast(*m, d.contrast, mean);
        break;
      }
      case 2:
        for (cv::Mat* m : images) adjust_saturation(*m, d.saturation);
        break;
      default:
        for (cv::Mat* m : images) adjust_hue(*m, d.hue);
        break;
    }
  }
  if (d.use_gamma)
    for (cv::Mat* m : images) adjust_gamma(*m, d.gamma, d.gain);
}

// ---- eraser -----------------------------------------------------------------------------------

int eraser_transform(cv::Mat& right8, Rng& rng) {
  check_rgb8(right8, "eraser_transform");
  const int ht = right8.rows, wd = right8.cols;
  if (!(uniform01(rng) < 0.5)) return 0;
  const cv::Scalar m = cv::mean(right8);
  // numpy assigns the float64 mean to uint8 pixels by truncation.
  const cv::Scalar fill(std::trunc(m[0]), std::trunc(m[1]), std::trunc(m[2]));
  const int n = static_cast<int>(randint(rng, 1, 3));
  for (int i = 0; i < n; ++i) {
    const int x0 = static_cast<int>(randint(rng, 0, wd));
    const int y0 = static_cast<int>(randint(rng, 0, ht));
    const int dx = static_cast<int>(randint(rng, 50, 100));
    const int dy = static_cast<int>(randint(rng, 50, 100));
    const cv::Rect rect = cv::Rect(x0, y0, dx, dy) & cv::Rect(0, 0, wd, ht);
    if (rect.area() > 0) right8(rect).setTo(fill);
  }
  return n;
}

}  // namespace defom::data
