// DEFOM-Stereo (and, with its ablation switches off, the RAFT-Stereo baseline).
// State-dict keys reproduce the reference's exactly (../shared/golden/fill_check.json).
#pragma once

#include <torch/torch.h>

#include <map>
#include <string>
#include <vector>

#include "io/config.h"
#include "models/corr.h"
#include "models/extractor.h"
#include "models/sync_batchnorm.h"
#include "models/update.h"

namespace defom::models {

// Named intermediates of one forward, keyed as the golden files record them.
using Trace = std::map<std::string, torch::Tensor>;

// The forward's stages, each a LibTorch RecordFunction range (RecordScope::USER_SCOPE) named
// "defom::<stage>", which defom_bench times.
inline constexpr const char* kForwardStages[] = {
    "dav2", "encoders", "corr_volume", "lookups", "scale_updates", "delta_updates", "upsampling"};

// What forward() needs of the input height and width: the context encoder and the DPT context
// maps work at 1/2^n_downsample, half and a quarter of that (2^(n_downsample+2): 16 for the
// reference's n_downsample 2); any other size gives maps that do not line up.
int64_t input_size_multiple(int n_downsample);

struct DEFOMStereoImpl : torch::nn::Module {
  explicit DEFOMStereoImpl(const ModelConfig& cfg);

  // left/right: (B, 3, H, W) RGB 0..255, H and W multiples of input_size_multiple() (pad with
  // InputPadder first: the reference pads to 32); other sizes are an std::invalid_argument.
  // Returns every iteration's upsampled disparity, or only the last in test mode.
  // The first `scale_iters` iterations are scale updates, the rest delta updates.
  std::vector<torch::Tensor> forward(const torch::Tensor& left, const torch::Tensor& right,
                                     int iters, int scale_iters, bool test_mode,
                                     Trace* trace = nullptr);

  // The Depth Anything V2 relative inverse depth that the depth initialisation starts from
  // (DefomEncoderOutput::idepth at 1/4 of the input), upsampled bilinearly (align_corners, as
  // every DAv2 resize) to the input's H x W: the supplementary's DAv2 evaluation. Same inputs
  // and normalisation as forward(); (B, 1, H, W). Needs a variant with the depth head.
  torch::Tensor relative_depth(const torch::Tensor& left, const torch::Tensor& right);

  // ImageNet normalisation in the model's memory format: what forward() and relative_depth()
  // see of their 0..255 inputs.
  torch::Tensor normalize(const torch::Tensor& image) const;

  // Convex upsampling of a 1/f disparity by the mask head's 9-neighbour softmax weights.
  torch::Tensor upsample_disp(const torch::Tensor& disp, const torch::Tensor& mask) const;

  // Convolution weights to channels-last (NHWC) memory: mkldnn's fast path on CPU. Inputs are
  // converted in forward(); results are identical up to float summation order.
  void to_channels_last();
  bool channels_last = false;

  // BatchNorm layers to eval mode (the reference's freeze_bn): running statistics normalise and
  // stay as they are. model->train() puts them back into training mode.
  void freeze_bn();

  // Every BatchNorm layer normalises over the global batch of `group`'s ranks in training mode
  // (SyncBatchNorm); nullptr restores per-process BatchNorm.
  void set_batch_norm_group(const std::shared_ptr<BatchNormGroup>& group);

  // Unique parameters (shared modules counted once), optionally only trainable ones.
  std::vector<torch::Tensor> unique_parameters(bool trainable_only) const;
  // The same, with the first state-dict name of each (the optimizer's order).
  std::vector<std::pair<std::string, torch::Tensor>> unique_named_parameters(
      bool trainable_only) const;
  int64_t count_parameters(bool trainable_only) const;

  ModelConfig cfg;
  torch::Tensor img_mean, img_std;  // buffers "mean" and "std" (ImageNet x 255)
  DefomEncoder defomencoder{nullptr};
  BasicEncoder fnet{nullptr};
  torch::nn::ModuleList context_zqr_convs{nullptr};
  MultiUpdateBlock update_block{nullptr};
  MultiUpdateBlock scale_update_block{nullptr};
  MultiBasicEncoder cnet{nullptr};

 private:
  // Two (B, 3, H, W) images of one size, H and W multiples of input_size_multiple().
  void check_input(const torch::Tensor& left, const torch::Tensor& right) const;
};
TORCH_MODULE(DEFOMStereo);

}  // namespace defom::models
