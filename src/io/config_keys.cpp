// The configuration's one table of keys (fields()): a new field needs one line here, with its
// description (and its checks in io/config_validate.cpp); parsing, printing, equality, the key
// reference (config_keys_markdown) and the "did you mean" suggestions all walk it
// (io/config_schema.cpp). Also the words of the enumerated keys and of a data.custom entry.
#include <string>
#include <vector>

#include "io/config.h"
#include "io/config_schema.h"

namespace defom {
namespace config_detail {

// One table row: the key's section and name, a function returning a reference to the field, and
// the key's one-line description (config_keys_markdown, docs/configuration.md "Every key"): what
// it does and its allowed values, no trailing period.
// clang-format off
#define DEFOM_FIELD(sec, field, description)                                             \
  Field{#sec, #field, +[](Config& c) -> decltype((c.sec.field)) { return c.sec.field; }, \
        description}
// clang-format on

// One row per key, in print order: long because it is the whole table (a row is a key, its
// description the docs' "Every key" line), not because it does much.
const std::vector<Field>& fields() {
  static const std::vector<Field> table = {
      DEFOM_FIELD(model, dinov2_encoder,
                  "Size of the Depth Anything V2 ViT (reference dinov2_encoder): vits, vitb, vitl "
                  "or vitg"),
      DEFOM_FIELD(model, idepth_scale,
                  "Scale of the initial disparity from the DAv2 inverse depth (reference "
                  "idepth_scale): `d0 = idepth / max(idepth) * idepth_scale * w / 2^n_downsample "
                  "+ 0.01`: > 0"),
      DEFOM_FIELD(model, hidden_dims,
                  "Hidden-state widths of the ConvGRUs at 1/4, 1/8 and 1/16 resolution (reference "
                  "hidden_dims): exactly 3 values, each > 0"),
      DEFOM_FIELD(model, corr_levels,
                  "Levels of the correlation pyramid (reference corr_levels): 1 to 4"),
      DEFOM_FIELD(model, corr_radius,
                  "Radius r of the pyramid lookup, 2r+1 samples per level (reference corr_radius): "
                  ">= 1"),
      DEFOM_FIELD(model, scale_list,
                  "Scale factors s of the scale lookup, which samples around `x - s * disp` "
                  "(reference scale_list): not empty, each > 0"),
      DEFOM_FIELD(model, scale_corr_radius,
                  "Radius R of the scale lookup, 2R+1 samples per scale (reference "
                  "scale_corr_radius): >= 0"),
      DEFOM_FIELD(model, n_downsample,
                  "Resolution of the disparity updates, 1/2^n_downsample of the input (reference "
                  "n_downsample): 2 (1/4) or 3 (1/8)"),
      DEFOM_FIELD(model, context_norm,
                  "Normalisation of the context encoder cnet (reference context_norm): batch, "
                  "group, instance or none"),
      DEFOM_FIELD(model, n_gru_layers,
                  "Number of ConvGRU levels, from 1/4 up to 1/16 (reference n_gru_layers): 1 to 3"),
      DEFOM_FIELD(model, use_defom_context,
                  "CCE (paper Table 3): add the DAv2 DPT context maps into the context encoder "
                  "cnet"),
      DEFOM_FIELD(model, use_defom_feature,
                  "CFE (paper Table 3): add the DAv2 DPT fused map into the feature encoder fnet"),
      DEFOM_FIELD(model, depth_init,
                  "DI (paper Table 3): initial disparity from the DAv2 inverse depth; false "
                  "starts from zero"),
      DEFOM_FIELD(model, scale_update,
                  "SU (paper Table 3): build the scale update block; false needs "
                  "train.scale_iters and eval.scale_iters 0 (all four switches false = the "
                  "RAFT-Stereo baseline)"),
      DEFOM_FIELD(model, drop_path_rate,
                  "Drop-path rate of the DAv2 context terms added into cnet, in training only: "
                  "[0, 1)"),
      DEFOM_FIELD(model, dav2_checkpoint,
                  "Depth Anything V2 .pth loaded into defomencoder.depth_anything when a training "
                  "run starts without train.restore_ckpt; empty = none (random DINOv2 weights)"),
      DEFOM_FIELD(model, precision,
                  "Arithmetic of the model's convolutions and matrix products: fp32 or bf16 (CPU "
                  "autocast; the correlation stays fp32)"),
      DEFOM_FIELD(model, winograd,
                  "The encoders' and update blocks' 3x3 convolutions by Winograd F(4x4, 3x3) "
                  "where faster: false (the reference's direct convolutions), true (needs "
                  "model.precision fp32 and an NCHW model) or auto (wherever those hold; in a "
                  "bf16 model the wide ones where fp32 Winograd beats bf16)"),
      DEFOM_FIELD(train, name,
                  "Run name: its files go to `<checkpoint_dir>/<name>/` and `<log_dir>/<name>/`: "
                  "not empty"),
      DEFOM_FIELD(train, batch_size, "Training batch size (reference batch_size): >= 1"),
      DEFOM_FIELD(train, lr,
                  "Peak learning rate of AdamW's one-cycle schedule (reference lr): > 0"),
      DEFOM_FIELD(train, wdecay, "AdamW weight decay (reference wdecay): >= 0"),
      DEFOM_FIELD(train, num_steps,
                  "Training steps; the one-cycle schedule spans num_steps + 100 (reference "
                  "num_steps): >= 1"),
      DEFOM_FIELD(train, image_size,
                  "Training crop [height, width] (reference image_size): positive multiples of 32"),
      DEFOM_FIELD(train, train_iters,
                  "Update iterations of a training forward (reference train_iters): >= 1"),
      DEFOM_FIELD(train, scale_iters,
                  "The first N of the train.train_iters iterations are scale updates (reference "
                  "scale_iters): 0 to train.train_iters"),
      DEFOM_FIELD(train, train_datasets,
                  "Training sets, mixed (reference train_datasets): names of the reference's "
                  "fetch_dataset (sceneflow, kitti15, middlebury_2014, ...; an unknown name's "
                  "error lists them) or `custom:<name>` of data.custom; at least one"),
      DEFOM_FIELD(train, train_folds,
                  "Repeat count of each training set in the mix (reference train_folds): one "
                  "entry for all sets or one per set, each >= 1"),
      DEFOM_FIELD(train, spatial_scale,
                  "Augmentation: the random rescaling is 2^U(min, max) (reference spatial_scale): "
                  "[min, max], min <= max"),
      DEFOM_FIELD(train, saturation_range,
                  "Augmentation: range of the colour jitter's saturation factor for dense ground "
                  "truth (reference saturation_range): [min, max], 0 <= min <= max"),
      DEFOM_FIELD(train, img_gamma,
                  "Augmentation: range of a random gamma applied after the colour jitter "
                  "(reference img_gamma): [min, max], each > 0; [] = off"),
      DEFOM_FIELD(train, do_flip,
                  "Augmentation flip (reference do_flip): v (both images and the disparity upside "
                  "down, p 0.1), h (left/right swap and mirror, p 0.5, with a right-view "
                  "disparity only) or \"\" (off)"),
      DEFOM_FIELD(train, noyjitter,
                  "Augmentation: no vertical jitter (up to ±2 rows) of the right crop for dense "
                  "ground truth (reference noyjitter)"),
      DEFOM_FIELD(train, clip_grad_norm, "Gradient-norm clipping threshold: > 0"),
      DEFOM_FIELD(train, bn_mode,
                  "BatchNorm of the context encoder in training: train (trains throughout; "
                  "SyncBatchNorm in a distributed run), frozen (eval mode from step 0) or "
                  "until_validation (trains until step train.val_freq, frozen after)"),
      DEFOM_FIELD(train, channels_last,
                  "Memory format of training's convolutions: false (NCHW), true (channels-last) "
                  "or auto (the faster one here for the model: channels-last with AVX-512 "
                  "unless the model runs Winograd)"),
      DEFOM_FIELD(train, seed,
                  "Random seed of the initial weights and of the loader's order and augmentation"),
      DEFOM_FIELD(train, num_workers,
                  "Data loader threads, each building whole batches (reference num_workers); 0 = "
                  "built in the training thread: >= 0"),
      DEFOM_FIELD(train, device, "Training device: cpu, cuda or `cuda:<index>`"),
      DEFOM_FIELD(train, restore_ckpt,
                  "Checkpoint whose weights a new run starts from (reference restore_ckpt); "
                  "empty = initialised weights (and model.dav2_checkpoint)"),
      DEFOM_FIELD(train, restore_strict,
                  "Whether train.restore_ckpt must match the model's keys exactly; false keeps "
                  "missing weights initialised and ignores unexpected ones"),
      DEFOM_FIELD(train, checkpoint_dir,
                  "Folder of the runs' checkpoints and resolved configs, one subfolder per "
                  "train.name: not empty"),
      DEFOM_FIELD(train, log_dir,
                  "Folder of the runs' logs (train.jsonl, TensorBoard events), one subfolder per "
                  "train.name: not empty"),
      DEFOM_FIELD(train, val_freq,
                  "Validate (and, with bn_mode until_validation, freeze BatchNorm) every N steps "
                  "(reference val_freq): >= 1"),
      DEFOM_FIELD(train, save_latest_ckpt_freq,
                  "Write the resume point latest.pth (weights, optimiser, step, loader position, "
                  "RNG state) every N steps: >= 1"),
      DEFOM_FIELD(train, save_ckpt_freq,
                  "Save the weights as `<step>_<name>.pth` every N steps: >= 1"),
      DEFOM_FIELD(train, log_freq,
                  "Log the means of the training scalars over every N steps: >= 1"),
      DEFOM_FIELD(train, val_dataset,
                  "Validation set of training: an evaluation set name or `custom:<name>`; empty "
                  "= the first of eval.datasets (none when that is empty)"),
      DEFOM_FIELD(eval, valid_iters,
                  "Update iterations in test mode (reference valid_iters; the --iters of "
                  "defom_infer, defom_eval and defom_bench): >= 1"),
      DEFOM_FIELD(eval, scale_iters,
                  "The first N of the eval.valid_iters iterations are scale updates (reference "
                  "scale_iters; the --scale-iters of defom_infer, defom_eval and defom_bench): 0 "
                  "to eval.valid_iters"),
      DEFOM_FIELD(eval, datasets,
                  "Evaluation sets (defom_eval's and defom_sweep's --dataset): things, kitti12, "
                  "kitti15, eth3d, middlebury (at "
                  "eval.middlebury_res), middlebury_F, middlebury_H, middlebury_Q or "
                  "`custom:<name>`"),
      DEFOM_FIELD(eval, middlebury_res,
                  "Resolution of the evaluation set middlebury (defom_eval's and defom_sweep's "
                  "--res): F, H or Q "
                  "(or full, half, quarter; printed as the letter)"),
      DEFOM_FIELD(eval, on_error,
                  "A sample that cannot be read or evaluated (defom_eval's and defom_sweep's "
                  "--on-error): stop (the run fails naming the file) or skip (reported, counted "
                  "in the JSON, the rest evaluated)"),
      DEFOM_FIELD(data, datasets_root,
                  "Folder holding the datasets under the reference's folder names (relative to "
                  "the working directory; defom_eval's and defom_sweep's --root): not empty"),
      DEFOM_FIELD(data, roots,
                  "One dataset's folder, set as `data.roots.<name>=<path>`; without an entry (or "
                  "with an empty one) `<datasets_root>/<the reference's folder name>`"),
      DEFOM_FIELD(data, custom,
                  "User datasets, named `custom:<name>` and set as "
                  "`data.custom.<name>.<key>=<value>` (the keys below); names of letters, digits, "
                  "`_` and `-`"),
      DEFOM_FIELD(camera, calib,
                  "Calibration file(s) of the rig for defom_infer (OpenCV FileStorage, "
                  "`left.yaml,right.yaml` ROS camera_info, KITTI calib_cam_to_cam.txt, "
                  "Middlebury/ETH3D calib.txt); empty = the pairs are rectified, disparity only"),
      DEFOM_FIELD(camera, rectify_alpha,
                  "Rectification: stereoRectify's alpha (fisheye: balance), 0 = only valid "
                  "pixels, 1 = all pixels kept: [0, 1]"),
      DEFOM_FIELD(camera, confidence,
                  "Left-right check: a second forward on the mirrored, swapped pair gives a "
                  "confidence and an occlusion map"),
      DEFOM_FIELD(camera, lr_tau, "Left-right consistency threshold (px): >= 0"),
      DEFOM_FIELD(camera, min_depth,
                  "Point cloud: drop points nearer than this (m), 0 = no bound: >= 0"),
      DEFOM_FIELD(camera, max_depth,
                  "Point cloud: drop points farther than this (m), 0 = no bound: >= 0, > "
                  "camera.min_depth when set"),
      DEFOM_FIELD(camera, min_confidence,
                  "Point cloud: drop points whose left-right confidence is below this: [0, 1]; "
                  "> 0 needs camera.confidence"),
      DEFOM_FIELD(dist, world_size,
                  "Distributed training: number of defom_train processes (torchrun's WORLD_SIZE; "
                  "defom_train --world-size); 1 = a single process: >= 1"),
      DEFOM_FIELD(dist, rank,
                  "This process's global rank (RANK; --rank): 0 to dist.world_size - 1; rank 0 "
                  "logs and writes the files"),
      DEFOM_FIELD(dist, local_rank,
                  "This process's rank on its machine (LOCAL_RANK; --local-rank); -1 = dist.rank"),
      DEFOM_FIELD(dist, local_world_size,
                  "Processes on this machine, which split its cores (LOCAL_WORLD_SIZE); -1 = "
                  "dist.world_size (every rank on this machine)"),
      DEFOM_FIELD(dist, master_addr,
                  "Address of rank 0's machine, which hosts the rendezvous (MASTER_ADDR; "
                  "--master-addr): not empty"),
      DEFOM_FIELD(dist, master_port,
                  "Free TCP port on rank 0's machine (MASTER_PORT; --master-port): 1 to 65535"),
      DEFOM_FIELD(dist, timeout_s,
                  "Seconds a rank waits for the others to connect or to join a collective before "
                  "the run stops with an error: >= 1"),
  };
  return table;
}
#undef DEFOM_FIELD

// The enumerated keys' words (EnumWords): a new enumeration needs its words here and its
// accessor type in config_schema.h's Accessor.
#define DEFOM_ENUM_WORDS(E, expected_text, ...)                            \
  template <>                                                              \
  const std::vector<std::pair<E, const char*>>& EnumWords<E>::words() {    \
    static const std::vector<std::pair<E, const char*>> w = {__VA_ARGS__}; \
    return w;                                                              \
  }                                                                        \
  template <>                                                              \
  const char* EnumWords<E>::expected() {                                   \
    return expected_text;                                                  \
  }
DEFOM_ENUM_WORDS(Precision, "fp32 or bf16", {Precision::fp32, "fp32"}, {Precision::bf16, "bf16"})
DEFOM_ENUM_WORDS(BnMode, "train, frozen or until_validation", {BnMode::train, "train"},
                 {BnMode::frozen, "frozen"}, {BnMode::until_validation, "until_validation"})
DEFOM_ENUM_WORDS(MemoryFormat,
                 "false (NCHW), true (channels-last) or auto (channels-last on CPUs where it is "
                 "faster)",
                 {MemoryFormat::nchw, "false"}, {MemoryFormat::channels_last, "true"},
                 {MemoryFormat::automatic, "auto"})
DEFOM_ENUM_WORDS(MiddleburyRes, "F, H or Q (full, half, quarter resolution; or those words)",
                 {MiddleburyRes::F, "F"}, {MiddleburyRes::H, "H"}, {MiddleburyRes::Q, "Q"},
                 {MiddleburyRes::F, "full"}, {MiddleburyRes::H, "half"},
                 {MiddleburyRes::Q, "quarter"})
DEFOM_ENUM_WORDS(OnError, "stop or skip (report the sample and go on)", {OnError::stop, "stop"},
                 {OnError::skip, "skip"})
DEFOM_ENUM_WORDS(WinogradMode,
                 "false (direct convolutions), true (Winograd; needs fp32 and NCHW) or auto "
                 "(Winograd in every fp32 NCHW model)",
                 {WinogradMode::off, "false"}, {WinogradMode::on, "true"},
                 {WinogradMode::automatic, "auto"})
#undef DEFOM_ENUM_WORDS

const std::vector<CustomField>& custom_fields() {
  using C = CustomDatasetConfig;
  static const std::vector<CustomField> table = {
      {"list", &C::list,
       "List file, one sample per line `left right [disparity] [mask]` (paths relative to the "
       "list file, `#` starts a comment); instead of the globs"},
      {"left", &C::left,
       "Glob of the left images (instead of list, with right); the globs pair up by sorted "
       "order"},
      {"right", &C::right, "Glob of the right images (with left)"},
      {"gt", &C::gt, "Glob of the ground-truth files (optional, with left and right)"},
      {"mask", &C::mask, "Glob of the masks (optional, needs gt); see mask_use"},
      {"disparity", &C::disparity,
       "Ground-truth encoding: pfm (inf = invalid), png16 (value / 256), png8 (the value), npy, "
       "exr (first channel) or depth (a depth map turned into disparity with fx and baseline or "
       "calib); 0 = invalid in png16, png8 and depth"},
      {"sparse", &C::sparse,
       "Sparse ground truth: the sparse augmentor and the KITTI-like evaluation defaults"},
      {"depth_scale", &C::depth_scale,
       "With disparity depth: file units per metre (1000 for millimetres): > 0"},
      {"fx", &C::fx, "With disparity depth: focal length (px): > 0 unless calib is given"},
      {"baseline", &C::baseline, "With disparity depth: baseline (m): > 0 unless calib is given"},
      {"calib", &C::calib,
       "With disparity depth only: a calibration file of the rectified rig instead of fx "
       "and baseline (its doffs is subtracted)"},
      {"mask_use", &C::mask_use,
       "Meaning of the mask: valid (0 = no ground truth) or noc (non-occluded where set: an "
       "evaluation region only)"},
      {"bad_threshold", &C::bad_threshold,
       "Headline Bad-N threshold (px); 0 = 3 when sparse (as KITTI), 1 when dense (as Scene "
       "Flow): >= 0"},
      {"bad_thresholds", &C::bad_thresholds,
       "Bad-N thresholds of the tables and JSON (px, increasing, at most 8); [] = 0.5, 1, 2, 3, "
       "4"},
      {"max_disparity", &C::max_disparity,
       "Largest disparity scored, valid gt < max_disparity (px); 0 = no bound when sparse, 192 "
       "when dense: >= 0"},
  };
  return table;
}

}  // namespace config_detail

using config_detail::enum_word;

std::string to_string(Precision value) { return enum_word(value); }
std::string to_string(BnMode value) { return enum_word(value); }
std::string to_string(MemoryFormat value) { return enum_word(value); }
std::string to_string(MiddleburyRes value) { return enum_word(value); }
std::string to_string(OnError value) { return enum_word(value); }
std::string to_string(WinogradMode value) { return enum_word(value); }

}  // namespace defom
