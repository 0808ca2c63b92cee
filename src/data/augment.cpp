// Reference augmentation (see augment.h for the exact behaviour and the reference's code paths).
#include "data/augment.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <utility>

#include "io/config.h"
#include "util/splitmix64.h"

namespace defom::data {

// ---- randomness ------------------------------------------------------------------------------

using util::splitmix64;

std::uint64_t sample_seed(std::uint64_t seed, std::int64_t epoch, std::uint64_t index,
                          std::uint64_t attempt) {
  std::uint64_t h = splitmix64(seed ^ 0x64656630ULL);  // "def0"
  h = splitmix64(h ^ static_cast<std::uint64_t>(epoch));
  h = splitmix64(h ^ index);
  h = splitmix64(h ^ attempt);
  return h;
}

double uniform01(Rng& rng) { return static_cast<double>(rng() >> 11) * 0x1.0p-53; }

double uniform(Rng& rng, double lo, double hi) { return lo + (hi - lo) * uniform01(rng); }

std::int64_t randint(Rng& rng, std::int64_t lo, std::int64_t hi) {
  if (hi <= lo) return lo;
  const std::uint64_t range = static_cast<std::uint64_t>(hi - lo);
  // Unbiased: reject the top partial copy of [0, range).
  const std::uint64_t limit =
      std::numeric_limits<std::uint64_t>::max() - std::numeric_limits<std::uint64_t>::max() % range;
  std::uint64_t v;
  do {
    v = rng();
  } while (v >= limit);
  return lo + static_cast<std::int64_t>(v % range);
}

std::vector<std::size_t> random_permutation(std::size_t n, Rng& rng) {
  std::vector<std::size_t> p(n);
  for (std::size_t i = 0; i < n; ++i) p[i] = i;
  for (std::size_t i = n; i > 1; --i) {
    const auto j = static_cast<std::size_t>(randint(rng, 0, static_cast<std::int64_t>(i)));
    std::swap(p[i - 1], p[j]);
  }
  return p;
}

// ---- parameters ------------------------------------------------------------------------------

AugmentParams AugmentParams::from_config(const TrainConfig& t) {
  AugmentParams p;
  if (t.image_size.size() == 2) p.crop_size = {t.image_size[0], t.image_size[1]};
  if (t.spatial_scale.size() == 2) {
    p.min_scale = t.spatial_scale[0];
    p.max_scale = t.spatial_scale[1];
  }
  if (t.saturation_range.size() == 2)
    p.saturation_range = {t.saturation_range[0], t.saturation_range[1]};
  p.gamma = t.img_gamma;
  p.do_flip = t.do_flip;
  p.yjitter = !t.noyjitter;
  p.validate();
  return p;
}

void AugmentParams::validate() const {
  auto fail = [](const std::string& field, const std::string& what) {
    throw std::invalid_argument("augmentation: " + field + " " + what);
  };
  if (crop_size[0] <= 0 || crop_size[1] <= 0) fail("crop_size", "must be positive");
  if (!(min_scale <= max_scale)) fail("spatial_scale", "needs min <= max");
  if (saturation_range[0] < 0 || saturation_range[0] > saturation_range[1])
    fail("saturation_range", "needs 0 <= min <= max");
  if (sparse_saturation_range[0] < 0 || sparse_saturation_range[0] > sparse_saturation_range[1])
    fail("sparse_saturation_range", "needs 0 <= min <= max");
  if (!gamma.empty() && gamma.size() != 2 && gamma.size() != 4)
    fail("gamma", "needs [gamma_min, gamma_max] or [gamma_min, gamma_max, gain_min, gain_max]");
  for (std::size_t i = 0; i < gamma.size() && i < 2; ++i)
    if (!(gamma[i] >= 0)) fail("gamma", "must not be negative");
  if (!do_flip.empty() && do_flip != "None" && do_flip != "h" && do_flip != "v")
    fail("do_flip", "must be \"\", None, h or v, got \"" + do_flip + "\"");
  if (!(dense_spatial_prob >= 0 && dense_spatial_prob <= 1) ||
      !(sparse_spatial_prob >= 0 && sparse_spatial_prob <= 1))
    fail("spatial_prob", "must be in [0, 1]");
}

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

// ---- geometry ---------------------------------------------------------------------------------

cv::Mat resize_sparse_disp(const cv::Mat& disp, const cv::Mat& valid, double fx, double fy,
                           cv::Mat* valid_out, cv::Size out_size) {
  if (disp.type() != CV_32FC1 || valid.type() != CV_32FC1 || disp.size() != valid.size())
    throw std::invalid_argument("resize_sparse_disp: needs CV_32FC1 disp and valid of one size");
  const int ht = disp.rows, wd = disp.cols;
  const int ht1 = out_size.empty() ? static_cast<int>(std::nearbyint(ht * fy)) : out_size.height;
  const int wd1 = out_size.empty() ? static_cast<int>(std::nearbyint(wd * fx)) : out_size.width;
  cv::Mat out = cv::Mat::zeros(std::max(ht1, 0), std::max(wd1, 0), CV_32FC1);
  cv::Mat vout = cv::Mat::zeros(out.size(), CV_32FC1);
  const float ffx = static_cast<float>(fx);
  for (int y = 0; y < ht; ++y) {
    const float* d = disp.ptr<float>(y);
    const float* v = valid.ptr<float>(y);
    const long yy = std::lrint(static_cast<double>(y) * fy);
    if (yy <= 0 || yy >= ht1) continue;
    float* o = out.ptr<float>(static_cast<int>(yy));
    float* ov = vout.ptr<float>(static_cast<int>(yy));
    for (int x = 0; x < wd; ++x) {
      if (!(v[x] >= 1.0f)) continue;
      const long xx = std::lrint(static_cast<double>(x) * fx);
      if (xx <= 0 || xx >= wd1) continue;
      o[xx] = d[x] * ffx;
      ov[xx] = 1.0f;
    }
  }
  if (valid_out) *valid_out = vout;
  return out;
}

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

namespace {

// Right-view valid map: finite and 0 < d < 1024.
cv::Mat valid_from_disp(const cv::Mat& d) {
  cv::Mat v(d.size(), CV_32FC1);
  for (int y = 0; y < d.rows; ++y) {
    const float* p = d.ptr<float>(y);
    float* o = v.ptr<float>(y);
    for (int x = 0; x < d.cols; ++x) o[x] = (p[x] > 0.0f && p[x] < 1024.0f) ? 1.0f : 0.0f;
  }
  return v;
}

cv::Mat to_float1(const cv::Mat& m) {
  if (m.empty() || m.type() == CV_32FC1) return m;
  cv::Mat out;
  m.convertTo(out, CV_32F);
  if (out.channels() != 1) throw std::invalid_argument("expected a single-channel map");
  return out;
}

cv::Mat to_rgb8(const cv::Mat& img, const std::string& file) {
  if (img.channels() != 3)
    throw DatasetError(file + ": augmentation expects a 3-channel RGB image, got " +
                       std::to_string(img.channels()) + " channels");
  if (img.depth() == CV_8U) return img.clone();
  cv::Mat out;
  img.convertTo(out, CV_8U);  // rounds and saturates
  return out;
}

cv::Mat flipped(const cv::Mat& m, int code) {
  if (m.empty()) return m;
  cv::Mat out;
  cv::flip(m, out, code);
  return out;
}

// The working set of one sample. The 8-bit images are owned (modified in place); the float maps
// may share the input's buffers and are only ever replaced, never written to.
struct Work {
  cv::Mat l, r;             // CV_8UC3 RGB
  cv::Mat disp;             // CV_32FC1
  cv::Mat valid;            // CV_32FC1 0/1 (sparse only; dense recomputes it at the end)
  cv::Mat disp_r, valid_r;  // the other view's disparity, kept only for do_flip "h"
  bool has_right() const { return !disp_r.empty(); }
};

std::string size_str(const cv::Mat& m) {
  return std::to_string(m.cols) + "x" + std::to_string(m.rows);
}

// Builds the working set, already swapped (step 0) when `swap`: the images are converted to
// 8 bits first and mirrored in place, the disparities mirrored into new maps.
Work make_work(const StereoSample& s, bool swap, bool sparse, bool keep_right) {
  const std::string& file = s.files.left;
  if (s.left.empty() || s.right.empty()) throw DatasetError(file + ": sample has no images");
  if (s.disp.empty()) throw DatasetError(file + ": augmentation needs ground truth (no disparity)");
  if (s.left.size() != s.right.size() || s.left.size() != s.disp.size())
    throw DatasetError(file + ": image and disparity sizes differ (left " + size_str(s.left) +
                       ", right " + size_str(s.right) + ", disp " + size_str(s.disp) + ")");
  if (!s.valid.empty() && s.valid.size() != s.disp.size())
    throw DatasetError(file + ": valid map size differs (" + size_str(s.valid) + ")");
  const bool has_right = !s.disp_right.empty();
  if (has_right && s.disp_right.size() != s.disp.size())
    throw DatasetError(file + ": right-view disparity size differs (" + size_str(s.disp_right) +
                       ")");
  if (swap && !has_right) throw std::logic_error("make_work: swap without right-view disparity");
  const std::string& right_file = s.files.right.empty() ? file : s.files.right;
  Work w;
  w.l = swap ? to_rgb8(s.right, right_file) : to_rgb8(s.left, file);
  w.r = swap ? to_rgb8(s.left, file) : to_rgb8(s.right, right_file);
  if (swap) {
    cv::flip(w.l, w.l, 1);
    cv::flip(w.r, w.r, 1);
  }
  const cv::Mat left_disp = to_float1(s.disp);
  const cv::Mat right_disp = has_right ? to_float1(s.disp_right) : cv::Mat();
  auto left_valid = [&]() {
    return s.valid.empty() ? valid_from_disp(left_disp) : to_float1(s.valid);
  };
  w.disp = swap ? flipped(right_disp, 1) : left_disp;
  if (sparse) w.valid = swap ? valid_from_disp(w.disp) : left_valid();
  if (keep_right && has_right) {
    w.disp_r = swap ? flipped(left_disp, 1) : right_disp;
    if (sparse) w.valid_r = swap ? flipped(left_valid(), 1) : valid_from_disp(w.disp_r);
  }
  return w;
}

// Swap and mirror inside the pipeline (do_flip "h"): new left = mirrored right, new right =
// mirrored left, disparity = mirrored right-view disparity (and the old left one becomes the
// right-view one).
void swap_work(Work& w, bool sparse) {
  std::swap(w.l, w.r);
  cv::flip(w.l, w.l, 1);
  cv::flip(w.r, w.r, 1);
  cv::Mat d = flipped(w.disp_r, 1), dr = flipped(w.disp, 1);
  w.disp = d, w.disp_r = dr;
  if (sparse) {
    cv::Mat v = flipped(w.valid_r, 1), vr = flipped(w.valid, 1);
    w.valid = v, w.valid_r = vr;
  }
}

void vertical_flip(Work& w, bool sparse) {
  cv::flip(w.l, w.l, 0);
  cv::flip(w.r, w.r, 0);
  w.disp = flipped(w.disp, 0);
  w.disp_r = flipped(w.disp_r, 0);
  if (sparse) {
    w.valid = flipped(w.valid, 0);
    w.valid_r = flipped(w.valid_r, 0);
  }
}

void flips(Work& w, const AugmentParams& p, bool sparse, Rng& rng, AugmentTrace* trace) {
  if (p.do_flip == "h") {
    // RAFT-Stereo's stereo h-flip (p 0.5), kept consistent: only with a right-view disparity.
    if (uniform01(rng) < 0.5 && w.has_right()) {
      swap_work(w, sparse);
      if (trace) trace->h_flipped = true;
    }
  } else if (p.do_flip == "v") {
    if (uniform01(rng) < 0.1) {
      vertical_flip(w, sparse);
      if (trace) trace->v_flipped = true;
    }
  }
}

cv::Mat crop(const cv::Mat& m, int x, int y, int w, int h) {
  if (m.empty()) return m;
  return m(cv::Rect(x, y, w, h)).clone();
}

void check_crop_fits(const Work& w, const AugmentParams& p, const std::string& file) {
  if (w.l.rows < p.crop_size[0] || w.l.cols < p.crop_size[1])
    throw DatasetError(file + ": image " + size_str(w.l) + " is smaller than the crop " +
                       std::to_string(p.crop_size[1]) + "x" + std::to_string(p.crop_size[0]) +
                       " after scaling");
}

// Step 6 and the conversion back to float. w.disp is an owned crop here.
StereoSample finish(Work& w, bool sparse, const StereoSample& in) {
  StereoSample out;
  out.files = in.files;
  w.l.convertTo(out.left, CV_32F);
  w.r.convertTo(out.right, CV_32F);
  out.disp = w.disp;
  out.valid.create(out.disp.size(), CV_32FC1);
  for (int y = 0; y < out.disp.rows; ++y) {
    float* d = out.disp.ptr<float>(y);
    float* v = out.valid.ptr<float>(y);
    const float* vin = sparse ? w.valid.ptr<float>(y) : nullptr;
    for (int x = 0; x < out.disp.cols; ++x) {
      const bool finite = std::isfinite(d[x]);
      const bool ok = sparse ? (vin[x] >= 0.5f && finite) : (std::fabs(d[x]) < 512.0f);
      v[x] = ok ? 1.0f : 0.0f;
      if (!finite) d[x] = 0.0f;
    }
  }
  return out;
}

// Linear resize of a float map into a new matrix, times `mul`.
cv::Mat resized(const cv::Mat& m, double sx, double sy, double mul) {
  if (m.empty()) return m;
  cv::Mat out;
  cv::resize(m, out, cv::Size(), sx, sy, cv::INTER_LINEAR);
  out *= mul;
  return out;
}

// Steps 1-6 of the dense augmentor.
StereoSample run_dense(Work& w, const AugmentParams& p, Rng& rng, AugmentTrace* trace,
                       const StereoSample& in) {
  const int ch = p.crop_size[0], cw = p.crop_size[1];

  // 1. photometric
  if (p.photometric) {
    const ColorJitterRanges ranges = dense_jitter_ranges(p);
    if (uniform01(rng) < 0.2) {
      const ColorJitterDraw d1 = draw_color_jitter(ranges, rng);
      apply_color_jitter({&w.l}, d1);
      const ColorJitterDraw d2 = draw_color_jitter(ranges, rng);
      apply_color_jitter({&w.r}, d2);
      if (trace) trace->asymmetric_color = true;
    } else {
      const ColorJitterDraw d = draw_color_jitter(ranges, rng);
      apply_color_jitter({&w.l, &w.r}, d);
    }
  }
  // 2. eraser
  if (p.eraser) {
    const int n = eraser_transform(w.r, rng);
    if (trace) trace->erased_rects = n;
  }

  // 3. scale
  const int ht = w.l.rows, wd = w.l.cols;
  const double min_scale =
      std::max((ch + 8) / static_cast<double>(ht), (cw + 8) / static_cast<double>(wd));
  double scale = std::pow(2.0, uniform(rng, p.min_scale, p.max_scale));
  if (scale > min_scale) scale = uniform(rng, min_scale, scale);
  double sx = scale, sy = scale;
  if (uniform01(rng) < 0.8) {
    sx *= std::pow(2.0, uniform(rng, -0.2, 0.2));
    sy *= std::pow(2.0, uniform(rng, -0.2, 0.2));
  }
  sx = std::clamp(sx, min_scale, 2 * min_scale);
  sy = std::clamp(sy, min_scale, 2 * min_scale);
  if (uniform01(rng) < p.dense_spatial_prob || min_scale >= 1.0) {
    cv::resize(w.l, w.l, cv::Size(), sx, sy, cv::INTER_LINEAR);
    cv::resize(w.r, w.r, cv::Size(), sx, sy, cv::INTER_LINEAR);
    w.disp = resized(w.disp, sx, sy, sx);
    w.disp_r = resized(w.disp_r, sx, sy, sx);
    if (trace) {
      trace->scaled = true;
      trace->scale_x = sx;
      trace->scale_y = sy;
    }
  }

  // 4. flips
  flips(w, p, /*sparse=*/false, rng, trace);

  // 5. crop
  check_crop_fits(w, p, in.files.left);
  const int H = w.l.rows, W = w.l.cols;
  int y0, x0, y1;
  if (p.yjitter) {
    y0 = static_cast<int>(randint(rng, 2, H - ch - 2));
    x0 = static_cast<int>(randint(rng, 0, W - cw));
    y1 = static_cast<int>(std::clamp<std::int64_t>(y0 + randint(rng, -2, 3), 0, H - ch));
  } else {
    y0 = static_cast<int>(randint(rng, 0, H - ch));
    x0 = static_cast<int>(randint(rng, 0, W - cw));
    y1 = y0;
  }
  y0 = std::min(y0, H - ch);
  if (trace) {
    trace->crop_x = x0, trace->crop_y = y0, trace->crop_y_right = y1;
    trace->scaled_size = cv::Size(W, H);
  }
  w.l = crop(w.l, x0, y0, cw, ch);
  w.r = crop(w.r, x0, y1, cw, ch);
  w.disp = crop(w.disp, x0, y0, cw, ch);

  // 6. valid = |disp| < 512
  return finish(w, /*sparse=*/false, in);
}

// Steps 1-6 of the sparse augmentor.
StereoSample run_sparse(Work& w, const AugmentParams& p, Rng& rng, AugmentTrace* trace,
                        const StereoSample& in) {
  const int ch = p.crop_size[0], cw = p.crop_size[1];

  // 1. photometric: symmetric only
  if (p.photometric) {
    const ColorJitterDraw d = draw_color_jitter(sparse_jitter_ranges(p), rng);
    apply_color_jitter({&w.l, &w.r}, d);
  }
  // 2. eraser
  if (p.eraser) {
    const int n = eraser_transform(w.r, rng);
    if (trace) trace->erased_rects = n;
  }

  // 3. scale
  const int ht = w.l.rows, wd = w.l.cols;
  const double min_scale =
      std::max((ch + 1) / static_cast<double>(ht), (cw + 1) / static_cast<double>(wd));
  double scale = std::pow(2.0, uniform(rng, p.min_scale, p.max_scale));
  if (scale > min_scale) scale = uniform(rng, min_scale, 2 * min_scale);
  const double sx = std::clamp(scale, min_scale, 2 * min_scale);
  const double sy = sx;
  if (uniform01(rng) < p.sparse_spatial_prob || min_scale >= 1.0) {
    cv::resize(w.l, w.l, cv::Size(), sx, sy, cv::INTER_LINEAR);
    cv::resize(w.r, w.r, cv::Size(), sx, sy, cv::INTER_LINEAR);
    cv::Mat v;
    w.disp = resize_sparse_disp(w.disp, w.valid, sx, sy, &v, w.l.size());
    w.valid = v;
    if (w.has_right()) {
      cv::Mat vr;
      w.disp_r = resize_sparse_disp(w.disp_r, w.valid_r, sx, sy, &vr, w.l.size());
      w.valid_r = vr;
    }
    if (trace) {
      trace->scaled = true;
      trace->scale_x = sx;
      trace->scale_y = sy;
    }
  }

  // 4. flips
  flips(w, p, /*sparse=*/true, rng, trace);

  // 5. crop
  check_crop_fits(w, p, in.files.left);
  const int H = w.l.rows, W = w.l.cols;
  const int y0 = static_cast<int>(randint(rng, 0, H - ch));
  const int x0 = static_cast<int>(randint(rng, 0, W - cw));
  if (trace) {
    trace->crop_x = x0, trace->crop_y = y0, trace->crop_y_right = y0;
    trace->scaled_size = cv::Size(W, H);
  }
  w.l = crop(w.l, x0, y0, cw, ch);
  w.r = crop(w.r, x0, y0, cw, ch);
  w.disp = crop(w.disp, x0, y0, cw, ch);
  w.valid = crop(w.valid, x0, y0, cw, ch);

  // 6. valid from the scattering
  return finish(w, /*sparse=*/true, in);
}

}  // namespace

bool swap_left_right(StereoSample& s) {
  if (s.disp_right.empty()) return false;
  cv::Mat l = flipped(s.right, 1), r = flipped(s.left, 1);
  cv::Mat d = flipped(to_float1(s.disp_right), 1);
  cv::Mat dr = flipped(s.disp, 1);
  s.left = l, s.right = r, s.disp = d, s.disp_right = dr;
  s.valid = valid_from_disp(d);
  return true;
}

// ---- the augmentors ------------------------------------------------------------------------

DispAugmentor::DispAugmentor(AugmentParams p) : p_(std::move(p)) { p_.validate(); }

StereoSample DispAugmentor::operator()(const StereoSample& in, Rng& rng,
                                       AugmentTrace* trace) const {
  Work w = make_work(in, /*swap=*/false, /*sparse=*/false, p_.do_flip == "h");
  return run_dense(w, p_, rng, trace, in);
}

SparseDispAugmentor::SparseDispAugmentor(AugmentParams p) : p_(std::move(p)) { p_.validate(); }

StereoSample SparseDispAugmentor::operator()(const StereoSample& in, Rng& rng,
                                             AugmentTrace* trace) const {
  Work w = make_work(in, /*swap=*/false, /*sparse=*/true, p_.do_flip == "h");
  return run_sparse(w, p_, rng, trace, in);
}

StereoSample augment_sample(const StereoSample& in, bool sparse, const AugmentParams& p, Rng& rng,
                            AugmentTrace* trace) {
  p.validate();
  if (in.disp.empty())
    throw DatasetError(in.files.left + ": augmentation needs ground truth (no disparity)");
  bool swap = false;
  if (p.lr_swap && !in.disp_right.empty()) {
    // stereo_datasets.py: `np.random.rand() > 0.5` -> the mirrored right view.
    swap = uniform01(rng) > 0.5;
    if (trace) trace->swapped = swap;
  }
  Work w = make_work(in, swap, sparse, p.do_flip == "h");
  return sparse ? run_sparse(w, p, rng, trace, in) : run_dense(w, p, rng, trace, in);
}

}  // namespace defom::data
