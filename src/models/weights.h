// Moving weights between checkpoint files and the model: the single loader every binary uses.
// File parsing is io/checkpoint (safe unpickler); this matches keys and shapes and copies.
#pragma once

#include <torch/torch.h>

#include <string>
#include <vector>

#include "io/checkpoint.h"
#include "models/defom_stereo.h"

namespace defom::models {

struct LoadReport {
  size_t loaded = 0;
  std::vector<std::string> missing;     // in the model, not in the file
  std::vector<std::string> unexpected;  // in the file, not in the model
};

// The model's state dict (parameters and buffers, reference key order and names).
io::StateDict state_dict(const torch::nn::Module& module);

// Copies `sd` into `module` (keys relative to `module`), all or nothing: every tensor is
// checked first and a refused `sd` leaves the module unchanged. Always errors: a wrong shape
// (naming the key and both shapes), a wrong element type (floating for a floating tensor,
// integral for an integral one; values are converted to the module's dtype) and NaN/infinity.
// With `strict`, any missing or unexpected key is an error listing them. Throws
// io::CheckpointError whose message starts with `origin` (the file path).
LoadReport load_state_dict(torch::nn::Module& module, const io::StateDict& sd, bool strict,
                           const std::string& origin);

// The checks of load_state_dict without copying anything (the report it would return, with
// `loaded` 0): for callers with rules of their own to check before loading.
LoadReport check_state_dict(const torch::nn::Module& module, const io::StateDict& sd, bool strict,
                            const std::string& origin);

// A full DEFOM-Stereo checkpoint (the authors' .pth or ours; {'model': ...} and `module.`
// handled by io::load_state_dict).
LoadReport load_checkpoint(DEFOMStereo& model, const std::string& path, bool strict);

// Depth Anything V2 weights (`depth_anything_v2_{vits,vitb,vitl}.pth`: pretrained.*,
// depth_head.*) into defomencoder.depth_anything. Strict on the keys the file has; depth_feat
// keeps its initialisation. A variant without depth_head skips those keys (reported).
LoadReport load_dav2_checkpoint(DEFOMStereo& model, const std::string& path);

// The Depth Anything V2 part of a full DEFOM-Stereo checkpoint of any variant
// (defomencoder.depth_anything.* without depth_feat) into `model`'s; the file's other entries
// are ignored. An error when the file has no such entries, and with `strict` when the model's
// DINOv2 or depth_head keys are not all there. Nothing is copied from a refused file.
LoadReport load_dav2_from_checkpoint(DEFOMStereo& model, const std::string& path, bool strict);

// Writes the model's state dict in a format PyTorch's torch.load reads (atomic).
void save_checkpoint(const DEFOMStereo& model, const std::string& path);

}  // namespace defom::models
