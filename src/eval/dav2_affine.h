// Evaluation of the Depth Anything V2 depth alone (the paper's supplementary, "Evaluation of
// Depth Anything V2"): the frozen DAv2 relative inverse depth, aligned per image to the
// ground-truth disparity by a least-squares scale and shift, then
//   EPE = mean |aligned - gt| and STD = std(gt / max(aligned, 0.05)) over the valid pixels,
// both averaged over the images of a dataset (mean EPE, mean STD). A perfect affine-invariant
// depth has EPE 0 and STD 0 (the ratio is 1 everywhere).
//
// Choices (the paper gives only the definitions above):
//  - The depth is what DEFOM-Stereo's depth initialisation sees: `defomencoder` on the
//    normalised, 32-padded pair (REFERENCE.md steps 1-4), `DefomEncoderOutput::idepth` at
//    1/4 of the padded size (oh, ow). It is upsampled to the padded size bilinearly with
//    align_corners=True (the natural choice, as every DAv2/DEFOM resize is), then unpadded to
//    the input size, so it lives on the ground truth's pixel grid.
//  - Valid pixels: the dataset's evaluation protocol (metrics.h, Protocol::is_valid), e.g.
//    gt > 0 for KITTI, gt < 1000 for Middlebury; the fit, the EPE and the STD use the same
//    pixels. A non-finite depth at a valid pixel makes the image n/a (as metrics.h does).
//  - Least squares: minimise sum (s*x + t - gt)^2 in double over the valid pixels, closed form
//    s = cov(x, gt) / var(x), t = mean(gt) - s * mean(x) (centred sums). A constant depth
//    (var(x) = 0) gives s = 0, t = mean(gt) (the minimum-norm solution; flagged degenerate).
//  - STD is the population standard deviation (ddof = 0, numpy's default) of the ratio.
//  - Per-image values are averaged with equal weight per image (as the per-image EPE of the
//    stereo protocols); images without valid pixels are skipped and counted.
#pragma once

#include <torch/torch.h>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <optional>
#include <ostream>
#include <string>
#include <vector>

#include "data/dataset.h"
#include "eval/metrics.h"
#include "infer/predictor.h"
#include "io/config.h"
#include "models/defom_stereo.h"

namespace defom::eval {

// The ratio's floor: gt / max(aligned, kDav2RatioFloor).
constexpr double kDav2RatioFloor = 0.05;

// ---- the math (torch-free) ---------------------------------------------------------------

struct AffineFit {
  double scale = 0.0;
  double shift = 0.0;
  std::int64_t pixels = 0;
  bool degenerate = false;  // var(x) == 0: scale 0, shift mean(gt)
};

// Least-squares gt ≈ scale * x + shift over the pixels where `mask` is set (CV_8UC1 != 0,
// CV_32FC1 >= 0.5, empty = all) and both x and gt are finite. x, gt: CV_32FC1 of equal size.
// nullopt when there is no such pixel. std::invalid_argument on type/size mismatch.
std::optional<AffineFit> fit_scale_shift(const cv::Mat& x, const cv::Mat& gt,
                                         const cv::Mat& mask = {});

struct Dav2ImageResult {
  std::string name;
  RegionStatus status = RegionStatus::kNoValidPixels;
  std::int64_t pixels = 0;  // valid pixels
  AffineFit fit;            // meaningful when ok()
  double epe = 0.0;         // mean |aligned - gt|
  double std_ratio = 0.0;   // population std of gt / max(aligned, 0.05)
  double mean_ratio = 0.0;  // mean of that ratio (for reference)
  bool ok() const { return status == RegionStatus::kOk; }
};

// One image: `idepth` (CV_32FC1, the inverse depth at the gt's size), `gt` and `valid` as for
// evaluate_image; valid pixels = Protocol::is_valid. `aligned` (optional) receives
// scale * idepth + shift over the whole image.
Dav2ImageResult evaluate_dav2_image(const cv::Mat& idepth, const cv::Mat& gt, const cv::Mat& valid,
                                    const Protocol& protocol, const std::string& name = "",
                                    cv::Mat* aligned = nullptr);

struct Dav2Summary {
  Protocol protocol;
  int images = 0;                    // added
  int images_used = 0;               // ok
  int images_skipped = 0;            // n/a (no valid pixels or non-finite depth)
  std::optional<double> epe;         // mean over used images
  std::optional<double> std_ratio;   // mean over used images
  std::string summary_line() const;  // "DAv2 affine <display>: EPE <e>, STD <s> (<n> images)"
  nlohmann::json to_json() const;
};

class Dav2Accumulator {
 public:
  explicit Dav2Accumulator(Protocol protocol) : protocol_(std::move(protocol)) {}
  void add(const Dav2ImageResult& r, std::optional<double> runtime_s = std::nullopt);
  Dav2Summary summary() const;
  nlohmann::json to_json(bool include_images = true) const;  // summary + "per_image"
  const std::vector<Dav2ImageResult>& images() const { return images_; }

 private:
  Protocol protocol_;
  std::vector<Dav2ImageResult> images_;
  std::vector<std::optional<double>> runtimes_;
};

// | dataset | images | skipped | EPE | STD |  (EPE 3 decimals, STD 4; "n/a" when missing).
std::string dav2_markdown_table(const std::vector<Dav2Summary>& summaries);

// ---- the model ---------------------------------------------------------------------------

// DAv2 inverse depth of the left image. Builds only what the depth needs: the model of `cfg`
// with CCE, CFE and SU switched off (DINOv2 + depth_head; the state-dict keys are those of the
// full model, so the fill and checkpoints give identical DAv2 weights). Weights as the
// Predictor's options give them, in order: fill_deterministic, else `ckpt`, a full DEFOM-Stereo
// checkpoint whose DAv2 part is used (keys outside the built model, e.g. depth_feat, are ignored;
// missing DAv2 keys are an error unless !strict), else cfg.dav2_checkpoint
// (models::load_dav2_checkpoint). std::invalid_argument when cfg.depth_init is false (no
// depth_head) or no weights are given.
class Dav2DepthPredictor {
 public:
  Dav2DepthPredictor(const ModelConfig& cfg, const infer::PredictorOptions& opts);

  // (B,3,H,W) RGB 0..255 pairs -> (B,1,H,W) inverse depth of the left images (see above).
  torch::Tensor predict(const torch::Tensor& left, const torch::Tensor& right) const;
  // CV_32FC3 RGB 0..255 -> CV_32FC1. `name` is used in errors.
  cv::Mat predict(const cv::Mat& left, const cv::Mat& right, const std::string& name = "") const;

  models::DEFOMStereo& model() const { return model_; }
  const std::string& weights() const { return weights_; }  // where the weights came from

 private:
  mutable models::DEFOMStereo model_{nullptr};
  std::string weights_;
  int64_t min_size_ = 32;
};

// ---- datasets ----------------------------------------------------------------------------

// The datasets, the Middlebury resolution and what a bad sample does come from the config
// (eval.datasets, eval.middlebury_res, eval.on_error).
struct Dav2RunOptions {
  std::string json_out;         // all numbers as JSON (atomic) when set
  std::string save_dir;         // per image <dataset>/<stem>_idepth.pfm (raw, full size) and
                                // _aligned.pfm when set
  std::ostream* log = nullptr;  // per-image lines (also summary lines, table to `log` below)
  bool per_image_lines = true;
  OnError on_error = OnError::stop;  // run_dav2_affine: eval.on_error
  int64_t limit = -1;
};

Dav2Accumulator evaluate_dav2_dataset(const Dav2DepthPredictor& predictor,
                                      const data::StereoDataset& dataset, const Protocol& protocol,
                                      const Dav2RunOptions& opts, const std::string& save_dir,
                                      int* errors = nullptr);

// Every dataset of cfg.eval.datasets in turn: summary lines, the EPE/STD table, JSON (returned, and
// written to json_out when set).
nlohmann::json run_dav2_affine(const Dav2DepthPredictor& predictor, const Config& cfg,
                               const Dav2RunOptions& opts, std::ostream& log);

}  // namespace defom::eval
