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

// The smallest scale that keeps `margin` pixels around the crop: dense 8, sparse 1 (reference).
double min_crop_scale(const cv::Mat& image, int ch, int cw, int margin) {
  return std::max((ch + margin) / static_cast<double>(image.rows),
                  (cw + margin) / static_cast<double>(image.cols));
}

// 2^U(min_scale, max_scale), both augmentors' first scale draw.
double draw_scale(const AugmentParams& p, Rng& rng) {
  return std::pow(2.0, uniform(rng, p.min_scale, p.max_scale));
}

void record_scale(AugmentTrace* trace, double sx, double sy) {
  if (!trace) return;
  trace->scaled = true;
  trace->scale_x = sx;
  trace->scale_y = sy;
}

void check_crop_fits(const Work& w, const AugmentParams& p, const std::string& file) {
  if (w.l.rows < p.crop_size[0] || w.l.cols < p.crop_size[1])
    throw DatasetError(file + ": image " + size_str(w.l) + " is smaller than the crop " +
                       std::to_string(p.crop_size[1]) + "x" + std::to_string(p.crop_size[0]) +
                       " after scaling");
}

// Step 2 of both augmentors: the eraser on the right view.
void erase(Work& w, const AugmentParams& p, Rng& rng, AugmentTrace* trace) {
  if (p.eraser) {
    const int n = eraser_transform(w.r, rng);
    if (trace) trace->erased_rects = n;
  }
}

// Step 5's cut of both augmentors: the left view and its disparity (and, sparse, its validity)
// at (x0, y0), the right view at row y_right (the dense augmentor's y-jitter).
void crop_work(Work& w, int x0, int y0, int y_right, int cw, int ch, bool sparse,
               AugmentTrace* trace) {
  if (trace) {
    trace->crop_x = x0, trace->crop_y = y0, trace->crop_y_right = y_right;
    trace->scaled_size = cv::Size(w.l.cols, w.l.rows);
  }
  w.l = crop(w.l, x0, y0, cw, ch);
  w.r = crop(w.r, x0, y_right, cw, ch);
  w.disp = crop(w.disp, x0, y0, cw, ch);
  if (sparse) w.valid = crop(w.valid, x0, y0, cw, ch);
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
  erase(w, p, rng, trace);

  // 3. scale
  const double min_scale = min_crop_scale(w.l, ch, cw, 8);
  double scale = draw_scale(p, rng);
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
    record_scale(trace, sx, sy);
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
  crop_work(w, x0, y0, y1, cw, ch, /*sparse=*/false, trace);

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
  erase(w, p, rng, trace);

  // 3. scale
  const double min_scale = min_crop_scale(w.l, ch, cw, 1);
  double scale = draw_scale(p, rng);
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
    record_scale(trace, sx, sy);
  }

  // 4. flips
  flips(w, p, /*sparse=*/true, rng, trace);

  // 5. crop
  check_crop_fits(w, p, in.files.left);
  const int H = w.l.rows, W = w.l.cols;
  const int y0 = static_cast<int>(randint(rng, 0, H - ch));
  const int x0 = static_cast<int>(randint(rng, 0, W - cw));
  crop_work(w, x0, y0, y0, cw, ch, /*sparse=*/true, trace);

  // 6. valid from the scattering
  return finish(w, /*sparse=*/true, in);
}

}  // namespace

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
