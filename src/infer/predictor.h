// Inference on stereo pairs: the model built from the config, weights from a checkpoint (or the
// deterministic fill for parity checks), padding to a multiple of 32 and test-mode iterations.
// Used by defom_infer, defom_eval and training validation.
#pragma once

#include <torch/torch.h>

#include <functional>
#include <opencv2/core.hpp>
#include <string>

#include "io/config.h"
#include "models/defom_stereo.h"

namespace defom::infer {

struct PredictorOptions {
  std::string ckpt;                 // full DEFOM checkpoint; empty with fill_deterministic
  bool fill_deterministic = false;  // ../shared/golden/FILL.md weights instead of a checkpoint
  bool strict = true;               // strict checkpoint key matching
  int64_t min_size = 32;            // smaller inputs are refused
};

class Predictor {
 public:
  // The model of cfg.model, run for cfg.eval.valid_iters iterations of which the first
  // cfg.eval.scale_iters are scale updates (validate() checks them against the model).
  Predictor(const Config& cfg, const PredictorOptions& opts);
  // Wraps an existing model (training validation: its config's eval iterations); no weights
  // are loaded.
  Predictor(models::DEFOMStereo model, int iters, int scale_iters);

  // (B,3,H,W) RGB 0..255 -> (B,1,H,W) disparity; pads and unpads internally.
  torch::Tensor predict(const torch::Tensor& left, const torch::Tensor& right) const;
  // CV_32FC3 RGB 0..255 images of equal size -> CV_32FC1 disparity. `name` is used in errors.
  cv::Mat predict(const cv::Mat& left, const cv::Mat& right, const std::string& name = "") const;

  models::DEFOMStereo& model() const { return model_; }
  int iters() const { return iters_; }
  int scale_iters() const { return scale_iters_; }

 private:
  mutable models::DEFOMStereo model_{nullptr};  // forward() is not const in LibTorch
  int iters_, scale_iters_;
  int64_t min_size_ = 32;
};

// A model's forward on a padded (B,3,H,W) RGB 0..255 pair.
using PairFn = std::function<torch::Tensor(const torch::Tensor& left, const torch::Tensor& right)>;

// The input handling every prediction shares (Predictor, the DAv2 analysis): checks the pair
// (equal sizes, H and W at least `min_size`), pads it to a multiple of 32 as the reference's
// InputPadder, runs `fn` on it in inference mode and crops its (B,C,H',W') output back to H x W.
// std::invalid_argument naming the problem.
torch::Tensor predict_padded(const torch::Tensor& left, const torch::Tensor& right,
                             int64_t min_size, const PairFn& fn);
// The cv::Mat front end: CV_32FC3 RGB 0..255 images of equal size -> CV_32FC1 from
// `predict` (a tensor pair function that pads itself); errors start with `name`.
cv::Mat predict_images(const cv::Mat& left, const cv::Mat& right, const std::string& name,
                       const PairFn& predict);

// cv::Mat (H,W,3 float) <-> tensor (1,3,H,W) float.
torch::Tensor image_to_tensor(const cv::Mat& rgb);
cv::Mat tensor_to_mat(const torch::Tensor& disp);  // (1,1,H,W) or (H,W) -> CV_32FC1

}  // namespace defom::infer
