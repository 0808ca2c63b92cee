#include "infer/predictor.h"

#include <cstring>
#include <stdexcept>

#include "models/fill.h"
#include "models/padder.h"
#include "models/runtime.h"
#include "models/weights.h"

namespace defom::infer {

Predictor::Predictor(const Config& cfg, const PredictorOptions& opts)
    : model_(models::DEFOMStereo(cfg.model)),
      iters_(cfg.eval.valid_iters),
      scale_iters_(cfg.eval.scale_iters),
      min_size_(opts.min_size) {
  if (opts.fill_deterministic && !opts.ckpt.empty()) {
    throw std::invalid_argument("give either a checkpoint or --fill-deterministic, not both");
  }
  if (opts.fill_deterministic) {
    models::fill_deterministic(*model_);
  } else if (!opts.ckpt.empty()) {
    models::load_checkpoint(model_, opts.ckpt, opts.strict);
  } else {
    throw std::invalid_argument(
        "no weights: pass --ckpt FILE (a DEFOM-Stereo checkpoint) or --fill-deterministic");
  }
  model_->eval();
  // The faster layout on this CPU for this model (models::use_channels_last: channels-last
  // with AVX-512 unless the model runs Winograd); golden parity holds in both (tests/models).
  if (models::use_channels_last(MemoryFormat::automatic, cfg.model)) model_->to_channels_last();
}

Predictor::Predictor(models::DEFOMStereo model, int iters, int scale_iters)
    : model_(std::move(model)), iters_(iters), scale_iters_(scale_iters) {}

torch::Tensor predict_padded(const torch::Tensor& left, const torch::Tensor& right,
                             int64_t min_size, const PairFn& fn) {
  if (left.sizes() != right.sizes()) {
    throw std::invalid_argument("left and right images differ in size");
  }
  const int64_t h = left.size(2), w = left.size(3);
  if (h < min_size || w < min_size) {
    throw std::invalid_argument("image " + std::to_string(w) + "x" + std::to_string(h) +
                                " is too small (minimum " + std::to_string(min_size) + "x" +
                                std::to_string(min_size) + ")");
  }
  torch::InferenceMode guard;
  models::InputPadder padder(h, w, 32);
  return padder.unpad(fn(padder.pad(left), padder.pad(right)));
}

cv::Mat predict_images(const cv::Mat& left, const cv::Mat& right, const std::string& name,
                       const PairFn& predict) {
  const std::string where = name.empty() ? "" : name + ": ";
  if (left.empty() || right.empty()) throw std::invalid_argument(where + "empty image");
  if (left.size() != right.size()) {
    throw std::invalid_argument(where + "left image is " + std::to_string(left.cols) + "x" +
                                std::to_string(left.rows) + " but right image is " +
                                std::to_string(right.cols) + "x" + std::to_string(right.rows) +
                                " (a rectified pair has equal sizes)");
  }
  try {
    return tensor_to_mat(predict(image_to_tensor(left), image_to_tensor(right)));
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(where + e.what());
  }
}

torch::Tensor Predictor::predict(const torch::Tensor& left, const torch::Tensor& right) const {
  return predict_padded(left, right, min_size_, [this](const auto& l, const auto& r) {
    return model_->forward(l, r, iters_, scale_iters_, /*test_mode=*/true).back();
  });
}

cv::Mat Predictor::predict(const cv::Mat& left, const cv::Mat& right,
                           const std::string& name) const {
  return predict_images(left, right, name,
                        [this](const auto& l, const auto& r) { return predict(l, r); });
}

torch::Tensor image_to_tensor(const cv::Mat& rgb) {
  CV_Assert(rgb.type() == CV_32FC3);
  cv::Mat c = rgb.isContinuous() ? rgb : rgb.clone();
  return torch::from_blob(c.data, {1, c.rows, c.cols, 3}, torch::kFloat32)
      .permute({0, 3, 1, 2})
      .contiguous();
}

cv::Mat tensor_to_mat(const torch::Tensor& disp) {
  auto t = disp.detach().to(torch::kFloat32).contiguous();
  const int64_t h = t.size(-2), w = t.size(-1);
  t = t.reshape({h, w});
  cv::Mat m(static_cast<int>(h), static_cast<int>(w), CV_32FC1);
  std::memcpy(m.data, t.data_ptr<float>(), sizeof(float) * static_cast<size_t>(h * w));
  return m;
}

}  // namespace defom::infer
