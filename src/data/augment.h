// Training-time augmentation of stereo samples, as the reference does it (DEFOM-Stereo's
// core/utils/augmentor.py `DispAugmentor` / `SparseDispAugmentor`, which are RAFT-Stereo's
// `FlowAugmentor` / `SparseFlowAugmentor` rewritten for a 1-channel disparity, and the
// left/right swap of its core/stereo_datasets.py `StereoDataset.__getitem__`). Torch-free.
//
// The reference works on uint8 images (PIL for the photometric part, OpenCV for resizing) and
// so does this file: inputs (CV_32FC3 RGB 0..255) are rounded to 8 bits first, the outputs are
// CV_32FC3 holding integers 0..255.
//
// What happens to one training sample (augment_sample), in order:
//  0. Left/right swap (reference: stereo_datasets.py, before the augmentor, training only): when
//     the sample has a right-view disparity, with p 0.5 the new left image is the mirrored right
//     image, the new right image the mirrored left image and the disparity the mirrored
//     right-view disparity (its valid map: finite and 0 < d < 1024, the reference's
//     `disp < 1024` plus "0 = unknown" of the PNG formats).
//  1. Photometric (torchvision ColorJitter + AdjustGamma on PIL images, reproduced on 8 bits
//     with PIL's arithmetic: blend = truncation of a + f*(b-a) clamped to 0..255, grayscale
//     L = (19595 R + 38470 G + 7471 B + 2^15) >> 16, contrast mean = int(mean(L) + 0.5), hue
//     through PIL's 8-bit HSV with the shift int(hue*255) mod 256 - equal to PIL's C code for
//     all 2^24 colours -; the four adjustments in the random order of ColorJitter.get_params).
//     Dense: brightness and contrast factors U(0.6, 1.4), saturation U(saturation_range), hue
//     U(-0.5/3.14, 0.5/3.14) (the code's 3.14, not pi); with p 0.2 each image gets its own draw,
//     else one draw on the stacked pair (the contrast mean is then the pair's). Sparse: 0.3 / 0.3 /
//     sparse_saturation_range / 0.3/3.14, always on the pair. Gamma (img_gamma = [gamma_min,
//     gamma_max(, gain_min, gain_max)]) after the jitter: LUT int(255.999 * gain * (v/255)^gamma).
//  2. Eraser, p 0.5: 1 or 2 rectangles (x0 ~ U{0..w-1}, y0 ~ U{0..h-1}, sides U{50..99}) of the
//     right image set to its mean colour (truncated to 8 bits, as numpy's assignment does).
//  3. Spatial. Dense: min_scale = max((crop_h+8)/h, (crop_w+8)/w); s = 2^U(spatial_scale);
//     if s > min_scale, s = U(min_scale, s); with p 0.8 (stretch) sx = s*2^U(-0.2,0.2) and
//     sy = s*2^U(-0.2,0.2); both clipped to [min_scale, 2*min_scale]; resized (bilinear) with
//     p dense_spatial_prob (reference 1.0) or always when min_scale >= 1; disparity resized
//     bilinearly and multiplied by sx. Sparse: min_scale with +1 instead of +8; if s > min_scale,
//     s = U(min_scale, 2*min_scale); no stretch; applied with p sparse_spatial_prob (0.8) or
//     when min_scale >= 1; the valid disparities are scattered to the nearest pixel
//     (resize_sparse_disp) instead of interpolated.
//  4. Flips: do_flip "v": both images and the disparity flipped upside down with p 0.1 (DEFOM's
//     only flip: its --do_flip choices are v|None, default v).
//     do_flip "h" (RAFT-Stereo's stereo h-flip, p 0.5, absent from DEFOM's augmentor): swap and
//     mirror as in step 0, at this point of the pipeline; RAFT-Stereo leaves the disparity
//     untouched there (inconsistent ground truth); here it is done only when the right-view
//     disparity is there (then it becomes the disparity), and skipped otherwise.
//  5. Crop to crop_size. Dense with y-jitter (noyjitter off): y0 ~ U{2..H-ch-3},
//     x0 ~ U{0..W-cw-1}, the right crop starts at clip(y0 + U{-2..2}, 0, H-ch); without
//     y-jitter y0 ~ U{0..H-ch-1}. Sparse: y0 ~ U{0..H-ch-1}, x0 ~ U{0..W-cw-1}.
//  6. Valid: dense = |disp| < 512 (the reference's StereoDataset), sparse = the (scattered)
//     input valid map. Non-finite disparities are then set to 0 (they are never valid).
//
// Randomness comes only from the Rng passed in (never a global generator): the loader seeds
// one per sample from (seed, epoch, sample index), so results do not depend on thread count.
// The draws use this file's own uniform/randint helpers (not std::*_distribution, whose
// algorithms differ between standard libraries), so a seed gives the same samples everywhere.
#pragma once

#include <array>
#include <cstdint>
#include <opencv2/core.hpp>
#include <random>
#include <string>
#include <vector>

#include "data/dataset.h"

namespace defom {
struct TrainConfig;
}

namespace defom::data {

// ---- randomness ------------------------------------------------------------------------------

using Rng = std::mt19937_64;

// splitmix64-mixed seed of (seed, epoch, index, attempt): distinct tuples give unrelated streams.
std::uint64_t sample_seed(std::uint64_t seed, std::int64_t epoch, std::uint64_t index,
                          std::uint64_t attempt = 0);
inline Rng make_rng(std::uint64_t seed, std::int64_t epoch, std::uint64_t index,
                    std::uint64_t attempt = 0) {
  return Rng(sample_seed(seed, epoch, index, attempt));
}
// [0, 1) with 53 random bits.
double uniform01(Rng& rng);
// [lo, hi).
double uniform(Rng& rng, double lo, double hi);
// Integer in [lo, hi) like numpy's randint; returns lo when hi <= lo (numpy would raise).
std::int64_t randint(Rng& rng, std::int64_t lo, std::int64_t hi);
// A uniformly random permutation of 0..n-1 (Fisher-Yates).
std::vector<std::size_t> random_permutation(std::size_t n, Rng& rng);

// ---- parameters ------------------------------------------------------------------------------

struct AugmentParams {
  std::array<int, 2> crop_size = {320, 736};            // H, W (train.image_size)
  double min_scale = -0.2, max_scale = 0.4;             // log2 scale range (train.spatial_scale)
  std::array<double, 2> saturation_range = {0.0, 1.4};  // dense (train.saturation_range)
  // Sparse. The augmentor's own default; note that the reference's fetch_dataset also passes
  // args.saturation_range (default [0, 1.4]) to the sparse augmentor, overriding this.
  std::array<double, 2> sparse_saturation_range = {0.7, 1.3};
  std::vector<double> gamma;        // train.img_gamma: empty = off, else 2 or 4 values
  std::string do_flip;              // "" (or "None") | "h" | "v"
  bool yjitter = true;              // !train.noyjitter (dense only, as in the reference)
  bool lr_swap = true;              // step 0 (when a right-view disparity exists)
  double dense_spatial_prob = 1.0;  // reference DispAugmentor.spatial_aug_prob
  double sparse_spatial_prob = 0.8;
  // Switches for tests and ablations (the reference always has both on).
  bool photometric = true;
  bool eraser = true;

  // From train.image_size, spatial_scale, saturation_range, img_gamma, do_flip, noyjitter.
  static AugmentParams from_config(const TrainConfig& train);
  // Throws std::invalid_argument naming the bad field.
  void validate() const;
};

// What one call did (for tests and debugging).
struct AugmentTrace {
  bool swapped = false;           // step 0
  bool asymmetric_color = false;  // step 1: separate draws per image
  int erased_rects = 0;           // step 2
  bool scaled = false;            // step 3 applied
  double scale_x = 1.0, scale_y = 1.0;
  bool h_flipped = false, v_flipped = false;
  int crop_x = 0, crop_y = 0, crop_y_right = 0;  // in the (scaled, flipped) image
  cv::Size scaled_size;                          // image size before the crop
};

// ---- photometric primitives (PIL arithmetic on CV_8UC3 RGB, in place) --------------------

struct ColorJitterRanges {
  std::array<double, 2> brightness, contrast, saturation, hue;
  std::vector<double> gamma;  // as AugmentParams::gamma
};
// Dense (0.4, 0.4, saturation_range, 0.5/3.14) and sparse (0.3, 0.3, sparse range, 0.3/3.14).
ColorJitterRanges dense_jitter_ranges(const AugmentParams& p);
ColorJitterRanges sparse_jitter_ranges(const AugmentParams& p);

// One draw of ColorJitter.get_params (+ AdjustGamma).
struct ColorJitterDraw {
  std::array<int, 4> order = {0, 1, 2, 3};  // 0 brightness, 1 contrast, 2 saturation, 3 hue
  double brightness = 1, contrast = 1, saturation = 1, hue = 0;
  bool use_gamma = false;
  double gamma = 1, gain = 1;
};
ColorJitterDraw draw_color_jitter(const ColorJitterRanges& r, Rng& rng);
// Applies one draw to all images as if they were stacked into one (the contrast mean is the
// mean over all of them). Images must be CV_8UC3.
void apply_color_jitter(const std::vector<cv::Mat*>& images, const ColorJitterDraw& d);

void adjust_brightness(cv::Mat& rgb8, double factor);
// mean < 0: the image's own rounded grayscale mean.
void adjust_contrast(cv::Mat& rgb8, double factor, int mean = -1);
void adjust_saturation(cv::Mat& rgb8, double factor);
void adjust_hue(cv::Mat& rgb8, double hue_factor);  // hue_factor in [-0.5, 0.5]
void adjust_gamma(cv::Mat& rgb8, double gamma, double gain = 1.0);
// PIL's "L" conversion (CV_8UC1).
cv::Mat pil_grayscale(const cv::Mat& rgb8);
// Sum of the PIL grayscale values (for the contrast mean of stacked images).
std::uint64_t pil_grayscale_sum(const cv::Mat& rgb8);

// Step 2 on the right image (CV_8UC3, in place); returns the number of rectangles (0 when the
// p 0.5 draw says no).
int eraser_transform(cv::Mat& right8, Rng& rng);

// ---- geometry ---------------------------------------------------------------------------------

// The reference's resize_sparse_flow_map for a disparity: every pixel with valid >= 1 at (x, y)
// goes to (round(x*fx), round(y*fy)) (round half to even) with value d*fx, kept only when
// 0 < x' < round(w*fx) and 0 < y' < round(h*fy) (the reference's strict bounds: row and column 0
// stay empty); later pixels in raster order overwrite earlier ones. `out_size` (if not empty)
// overrides round(w*fx) x round(h*fy). Returns the disparity; *valid_out gets CV_32FC1 0/1.
cv::Mat resize_sparse_disp(const cv::Mat& disp, const cv::Mat& valid, double fx, double fy,
                           cv::Mat* valid_out, cv::Size out_size = cv::Size());

// ---- the augmentors ------------------------------------------------------------------------

// Dense ground truth (DEFOM DispAugmentor = RAFT-Stereo FlowAugmentor for disparity).
class DispAugmentor {
 public:
  explicit DispAugmentor(AugmentParams p);
  // Steps 1-6 (disp_right, when present, is carried through the geometry for do_flip "h").
  StereoSample operator()(const StereoSample& in, Rng& rng, AugmentTrace* trace = nullptr) const;
  const AugmentParams& params() const { return p_; }

 private:
  AugmentParams p_;
};

// Sparse ground truth (DEFOM SparseDispAugmentor = RAFT-Stereo SparseFlowAugmentor).
class SparseDispAugmentor {
 public:
  explicit SparseDispAugmentor(AugmentParams p);
  StereoSample operator()(const StereoSample& in, Rng& rng, AugmentTrace* trace = nullptr) const;
  const AugmentParams& params() const { return p_; }

 private:
  AugmentParams p_;
};

// RAFT-Stereo's names.
using FlowAugmentor = DispAugmentor;
using SparseFlowAugmentor = SparseDispAugmentor;

// The whole training path of one decoded sample: step 0 (if p.lr_swap), then the dense or the
// sparse augmentor. Throws DatasetError (naming the left file) when the sample has no ground
// truth or its images and disparity disagree in size.
StereoSample augment_sample(const StereoSample& in, bool sparse, const AugmentParams& p, Rng& rng,
                            AugmentTrace* trace = nullptr);

}  // namespace defom::data
