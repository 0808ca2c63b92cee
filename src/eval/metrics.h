// Disparity metrics: the ONE implementation used by training validation and by defom_eval.
// Torch-free (OpenCV only) so it is cheap to test.
//
// Terms
//  - error e = |pred - gt| per pixel, computed in float32 like the reference
//    (`torch.abs(disp_pr - disp_gt)`); sums are accumulated in double.
//  - "Bad t" = fraction of valid pixels with e > t (strictly greater: an error exactly on the
//    threshold is not an outlier, as `epe > t` in the reference). Reported ×100 (percent).
//  - D1 (KITTI benchmark) = fraction with e > 3 px AND e / |gt| > 5 % (the devkit's rule; the
//    ratio is evaluated in double, so exactly 5 % is not an outlier).
//  - EPE = AvgErr = mean e; RMS = sqrt(mean e²); A50/A90/A95/A99 = error quantiles by the
//    nearest-rank rule: the smallest e such that at least q·n of the n errors are <= e, i.e. the
//    sorted error at index ceil(q·n) - 1 (q·n evaluated exactly in integers).
//  - Valid pixel: the protocol's rule on (gt, valid-mask value), see Protocol::is_valid.
//    Masks (valid and region) may be CV_32FC1 (set where >= 0.5, as `valid >= 0.5`) or CV_8UC1
//    (set where non-zero); an empty cv::Mat means "no mask" (all pixels set).
//
// n/a, never NaN: a region with no valid pixels, or with a non-finite prediction at a valid
// pixel, has no values (std::nullopt, JSON null, "n/a" in text). The reference skips such
// FlyingThings images (`if np.isnan(epe[val].mean()): continue`) and would print NaN for the
// other sets; here every set skips them and the summaries say how many were skipped.
//
// Reference: DEFOM-Stereo's evaluate_stereo.py (the RAFT-Stereo one with DEFOM's thresholds),
// see ../shared/REFERENCE.md "Evaluation protocol (reference)". Per set:
//  - FlyingThings3D TEST: val = (valid >= 0.5) & (|gt| < 192); out = epe > 1.0;
//    EPE = mean of per-image EPEs; Out1.0 = mean of the concatenated `out[val]` of all images,
//    i.e. pooled over all valid pixels. Prints
//    `Validation FlyingThings: EPE {epe}, Out1.0 {out}, {fps:.2f}-FPS ({runtime:.3f}s)`.
//  - KITTI 2012/2015 train: valid = gt > 0 (the dataset's reader), val = valid >= 0.5;
//    out = epe > 3.0; EPE = mean of per-image EPEs; Out3 pooled. Prints
//    `Validation KITTI{split}: EPE {epe}, Out3 {out3}, {fps:.2f}-FPS ({runtime:.3f}s)`.
//  - Middlebury F/H/Q train: val = (valid >= 0.5) & (gt < 1000) (the reader marks inf
//    invalid); out = epe > 2.0; EPE and Out2 = means of per-image values. Prints
//    `Validation Middlebury{split}: EPE {epe}, Out2 {out2}`.
//  - ETH3D two-view train: valid = gt < 1024 (inf invalid); out = epe > 1.0; EPE and Out1 =
//    means of per-image values. Prints `Validation ETH3D: EPE %f, Out1 %f`.
//  `{x}` is Python's str() of a float64 (shortest round-trip repr, see format_python_float);
//  rates are ×100. The runtime is the mean over images with index > 50 (the reference's
//  `if val_id > 50`); with fewer timed images the mean of all timed images is used, and the
//  FPS part is left out when no runtime was given.
// Assumptions beyond the reference (documented deviations for inputs it never sees):
//  - every rule also requires a finite gt (KITTI: inf > 0 would be "valid"; Middlebury/ETH3D:
//    -inf < 1000 would be), so an error can never be inf or NaN;
//  - images/regions without valid pixels are skipped for means (the reference: NaN);
//  - a non-finite prediction at a valid pixel makes the image n/a (the reference: NaN EPE,
//    skipped for FlyingThings); the pixel counts still say how many pixels were valid.
#pragma once

#include <array>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "io/config.h"

namespace defom::eval {

// The Bad-N thresholds reported for the paper's sets (Bad 0.5/1/2/3/4; a custom set may list
// its own, data.custom.<name>.bad_thresholds), and the quantiles (percent).
constexpr std::array<double, 5> kDefaultBadThresholds = {0.5, 1.0, 2.0, 3.0, 4.0};
constexpr std::array<int, 4> kQuantilePercents = {50, 90, 95, 99};
// KITTI D1: e > kD1AbsThreshold px and e / |gt| > kD1RelThreshold.
constexpr double kD1AbsThreshold = 3.0;
constexpr double kD1RelThreshold = 0.05;

// How a per-dataset number is formed from its images.
enum class Averaging {
  kPerImageMean,  // mean over images of the per-image value
  kPooled,        // over all valid pixels of all images
};
const char* averaging_name(Averaging a);  // "per_image_mean" | "pooled"

// How the reference prints its summary numbers.
enum class LineStyle {
  kPythonRepr,  // f"{x}" of a float64: shortest round-trip repr
  kPrintfF,     // "%f": six decimals
};

// A data set's evaluation protocol, as data.
struct Protocol {
  std::string name;          // "things", "kitti", "middlebury", "eth3d" (or a custom name)
  std::string display_name;  // as in the summary line: "FlyingThings", "KITTI2015", "MiddleburyH"

  // Valid-pixel rule: (valid-mask value set) && isfinite(gt) && each enabled bound on g, where
  // g = |gt| when abs_gt else gt. Bounds are strict.
  bool abs_gt = false;
  std::optional<double> gt_greater_than;  // g > this
  std::optional<double> gt_less_than;     // g < this

  double bad_threshold = 1.0;  // the reported error rate: e > bad_threshold
  // The Bad-N columns of tables and JSON (increasing, px).
  std::vector<double> bad_thresholds{kDefaultBadThresholds.begin(), kDefaultBadThresholds.end()};
  Averaging bad_averaging = Averaging::kPooled;
  Averaging epe_averaging = Averaging::kPerImageMean;  // the reference: per-image mean for all

  // Summary line: "Validation <display_name>: EPE <epe>, <bad_label> <bad%>[, FPS part]".
  std::string bad_label = "Out1";  // e.g. "Out1.0" (things), "Out3", "Out2", "Out1"
  LineStyle line_style = LineStyle::kPythonRepr;
  bool print_fps = false;          // things and KITTI print "{fps:.2f}-FPS ({s:.3f}s)"
  int runtime_warmup_images = 51;  // runtimes of images with index < this are not averaged

  bool is_valid(float gt, bool mask_set = true) const;
  std::string valid_rule() const;  // human-readable, e.g. "valid >= 0.5 && |gt| < 192 && ..."
  nlohmann::json to_json() const;
};

// The reference protocols.
Protocol things_protocol();                                  // FlyingThings3D TEST
Protocol kitti_protocol(const std::string& split = "2015");  // "2012" or "2015"
Protocol middlebury_protocol(char res = 'H');                // 'F', 'H' or 'Q'
Protocol eth3d_protocol();
// By the reference's --datasets names: things, kitti12, kitti15, middlebury_F/H/Q, eth3d
// (also kitti2012, kitti2015, middleburyF/H/Q, kitti = kitti15). std::invalid_argument else.
Protocol protocol_by_name(const std::string& name);
// A user dataset custom:<name> (data.custom.<name>): KITTI-like when sparse (valid gt > 0, Bad 3
// pooled), Scene Flow-like when dense (|gt| < 192, Bad 1 pooled); the entry's bad_threshold and
// max_disparity replace the defaults when set (> 0), its bad_thresholds (when not empty) the
// reported Bad-N columns. EPE is the mean of per-image EPEs.
Protocol custom_protocol(const std::string& name, const CustomDatasetConfig& cfg);
// The protocol of any dataset name defom_eval and validation accept: protocol_by_name's names,
// "middlebury" (at middlebury_res) and custom:<name> of data (std::invalid_argument if it is not
// declared).
Protocol protocol_for_dataset(const std::string& name, const DataConfig& data,
                              MiddleburyRes middlebury_res = MiddleburyRes::H);

// ---- per image ---------------------------------------------------------------------------

// The additive part of a region's metrics (finite errors at valid pixels only).
struct ErrorSums {
  std::int64_t count = 0;  // pixels with a finite error
  double sum_err = 0.0;
  double sum_sq_err = 0.0;
  std::vector<double> bad_thresholds;    // the protocol's Bad-N thresholds (px)
  std::vector<std::int64_t> bad_counts;  // e > bad_thresholds[i]
  std::int64_t d1_count = 0;
  std::int64_t protocol_bad_count = 0;  // e > Protocol::bad_threshold

  ErrorSums() = default;
  explicit ErrorSums(const std::vector<double>& thresholds)
      : bad_thresholds(thresholds), bad_counts(thresholds.size(), 0) {}
  // Empty sums (no thresholds) take o's thresholds; different thresholds: std::logic_error.
  ErrorSums& operator+=(const ErrorSums& o);
};

// Values derived from a region; rates are fractions in [0, 1] (×100 only when printed).
struct MetricValues {
  double epe = 0.0;  // = AvgErr
  double rms = 0.0;
  std::vector<double> bad_thresholds;  // px, as the protocol's
  std::vector<double> bad;             // Bad bad_thresholds[i]
  double d1 = 0.0;
  double bad_protocol = 0.0;  // Bad Protocol::bad_threshold
  // A50, A90, A95, A99; absent for pooled values (they would need every error).
  std::optional<std::array<double, kQuantilePercents.size()>> quantiles;

  static MetricValues from_sums(const ErrorSums& s);  // requires s.count > 0; no quantiles
  // Bad t when t is one of bad_thresholds, else nullopt.
  std::optional<double> bad_at(double t) const;
};

enum class RegionStatus {
  kOk,
  kNoValidPixels,        // n/a
  kNonFinitePrediction,  // n/a: NaN/inf prediction at a valid pixel
};
const char* status_name(RegionStatus s);  // "ok" | "no_valid_pixels" | "non_finite_prediction"

struct RegionResult {
  RegionStatus status = RegionStatus::kNoValidPixels;
  std::int64_t pixels = 0;                 // valid pixels in the region (incl. non-finite preds)
  std::int64_t nonfinite_predictions = 0;  // of those, with a NaN/inf prediction
  ErrorSums sums;                          // finite errors only
  std::optional<MetricValues> values;      // nullopt = n/a
  bool ok() const { return status == RegionStatus::kOk; }
};

// A named region mask (CV_32FC1 >= 0.5 or CV_8UC1 != 0), e.g. {"noc", noc_mask}.
struct NamedMask {
  std::string name;
  cv::Mat mask;
};

struct ImageMetrics {
  std::string name;
  RegionResult all;
  std::vector<std::pair<std::string, RegionResult>> regions;  // in the order given
  bool ok() const { return all.ok(); }
  const RegionResult* region(const std::string& region_name) const;  // nullptr if absent
  // Share of the valid pixels that lie in the region (pixels / all.pixels); nullopt if the
  // region is absent or the image has no valid pixels.
  std::optional<double> share(const std::string& region_name) const;
};

// Metrics of one image. pred and gt: CV_32FC1 (CV_64FC1 is converted) of the same size;
// valid: CV_32FC1 / CV_8UC1 or empty; regions: masks of the same size. The region results
// are over valid ∧ region. std::invalid_argument on type or size mismatch.
ImageMetrics evaluate_image(const cv::Mat& pred, const cv::Mat& gt, const cv::Mat& valid,
                            const Protocol& protocol, const std::vector<NamedMask>& regions = {},
                            const std::string& name = "");

// The protocol's valid pixels as CV_8UC1 0/255 (valid: as for evaluate_image).
cv::Mat valid_mask(const cv::Mat& gt, const cv::Mat& valid, const Protocol& protocol);

// ---- per dataset -------------------------------------------------------------------------

struct RegionSummary {
  std::string name;                    // "all" or the region's name
  int images_used = 0;                 // images whose region was ok
  int images_skipped = 0;              // images whose region was n/a
  int images_skipped_nonfinite = 0;    // of those, because of non-finite predictions
  std::int64_t pixels = 0;             // valid pixels of the used images
  ErrorSums pooled_sums;               // of the used images
  std::optional<MetricValues> mean;    // mean of per-image values (quantiles: mean of A50 etc.)
  std::optional<MetricValues> pooled;  // from pooled_sums (no quantiles)
  // Mean over images with valid pixels of the region's share of them (reference:
  // portion_list); 1 for "all".
  std::optional<double> share_mean;
};

struct DatasetSummary {
  Protocol protocol;
  int images = 0;  // images added
  RegionSummary all;
  std::vector<RegionSummary> regions;
  // The reported numbers, per the protocol's averaging (bad as a fraction).
  std::optional<double> epe;
  std::optional<double> bad;
  std::optional<double> mean_runtime_s;  // see the runtime rule in the header comment
  int runtimes_averaged = 0;

  const RegionSummary* region(const std::string& region_name) const;
  // EPE / Bad of a region per the protocol's averaging (nullopt if absent or n/a).
  std::optional<double> region_epe(const RegionSummary& r) const;
  std::optional<double> region_bad(const RegionSummary& r) const;
  // The reference's print line (see the header comment); "n/a" for missing values, plus
  // " (skipped N images without valid pixels/with non-finite predictions)" when any were.
  std::string summary_line() const;
  // The reference's Middlebury "in detail" line over "all" and every region:
  // "Validation MiddleburyH: All(100.0%): EPE .. Out2 .., \nOcc(p%): EPE .. Out2 .., ..."
  // with values rounded to 8 decimals; region display names: occ → Occ, noc → NOcc,
  // textureless → NonTexture, others as given.
  std::string detail_line() const;
  nlohmann::json to_json() const;
};

class Accumulator {
 public:
  explicit Accumulator(Protocol protocol);
  // runtime_s: the model's time for this image (optional).
  void add(const ImageMetrics& m, std::optional<double> runtime_s = std::nullopt);
  DatasetSummary summary() const;
  // summary().to_json() plus "per_image": [to_json(image), ...].
  nlohmann::json to_json(bool include_images = true) const;
  const Protocol& protocol() const { return protocol_; }
  const std::vector<ImageMetrics>& images() const { return images_; }

 private:
  Protocol protocol_;
  std::vector<ImageMetrics> images_;
  std::vector<std::optional<double>> runtimes_;
};

// ---- output ------------------------------------------------------------------------------

nlohmann::json to_json(const MetricValues& v);  // rates in percent, px values as is
nlohmann::json to_json(const RegionResult& r);
nlohmann::json to_json(const ImageMetrics& m);

// A markdown table users can paste, one row per dataset (plus one per region when
// with_regions):
// | dataset | images | skipped | EPE | Bad0.5 | Bad1 | Bad2 | Bad3 | Bad4 | D1 | RMS | A50 | ...
// EPE, RMS and A50..A99 are means of per-image values; the Bad and D1 columns (percent) use
// each protocol's averaging (pooled for FlyingThings/KITTI, per-image mean for Middlebury/
// ETH3D). px values with 3 decimals, percentages with 2; "n/a" for missing values.
std::string markdown_table(const std::vector<DatasetSummary>& summaries, bool with_regions = false);

// Python's str()/repr() of a float64: shortest round-trip digits, fixed notation for
// exponents -4..15 ("0.456", "100.0"), else "1e-05" / "1.5e+16"; "nan", "inf", "-inf".
std::string format_python_float(double v);

// ---- Middlebury "in detail" --------------------------------------------------------------

// Regions from MiddEval3's mask0nocc.png: occluded = 128, non-occluded = 255 (0 = no GT).
// `mask`: CV_8UC1 or CV_32FC1 (e.g. io::read_disparity_png8). Returns CV_8UC1 0/255 masks.
struct MiddleburyRegions {
  cv::Mat occ;
  cv::Mat noc;
};
MiddleburyRegions middlebury_regions(const cv::Mat& nocc_mask);
MiddleburyRegions read_middlebury_regions(const std::string& mask0nocc_png);

// Textureless pixels, as the reference's `compute_nontexture` (evaluate_stereo.py):
//  1. `image` is the left image at the evaluated resolution `res` ('F', 'H' or 'Q'): 1 or 3
//     channels (any order), 8-bit or float, 0..255 or 0..1. It is upsampled by s = 1, 2, 4
//     (bilinear, align_corners=True, to (s·h, s·w)) - this is what "computed at F" means in
//     the reference: the H/Q image brought back to about F size, not the F image itself - and
//     divided by its maximum (over all channels) if that exceeds 1.
//  2. Per channel, SSIM between the image x and each of its four one-pixel shifts y
//     (y(i,j) = x(i-1,j), x(i+1,j), x(i,j-1), x(i,j+1), replicated at the border), with a
//     33×33 box window (uniform average pooling over replicate padding, the reference's
//     weighted_avg_pool with unit weights) and c1 = 0.01², c2 = 0.03²:
//     ((2μxμy + c1)(2σxy + c2)) / ((μx² + μy² + c1)(σx² + σy² + c2)).
//  3. Each SSIM map is average-pooled by s×s (stride s) back to h×w - the SSIM maps are pooled,
//     not the mask - and compared with the threshold 0.95 (+0.02 for H, +0.03 for Q), strictly.
//  4. Textureless = all four shifts above the threshold in every channel.
// Returns CV_8UC1 0/255 of the input size. `base_threshold` overrides the base 0.95.
// Precision: box sums run in double (OpenCV), the reference's avg_pool2d sums 33×33 floats in
// float (on the GPU, in its own order), so σ² = E[x²] - μ² carries ~1e-7 absolute noise there,
// i.e. up to ~1e-3 in SSIM where σ² ≈ 0 next to c2 = 9e-4. Checked against a LibTorch port of
// compute_nontexture on aloeL.jpg (opencv-doc, 1282×1110 as F, INTER_AREA halves/quarters as
// H/Q): 523 of 1.42M pixels differ at F (0.04 %; 0.4 % of the 126547 textureless ones), 76 at
// H, 47 at Q, all within 1e-3 of the threshold at H/Q (and all but 52 at F).
cv::Mat textureless_mask(const cv::Mat& image, char res, double base_threshold = 0.95);

// The regions of the reference's validate_middlebury_indetail, ready for evaluate_image:
// {"occ", ...}, {"noc", ...}, {"textureless", ...}.
std::vector<NamedMask> middlebury_detail_regions(const cv::Mat& nocc_mask,
                                                 const cv::Mat& left_image, char res);

}  // namespace defom::eval
