// The configuration's one table of keys (fields()): a new field needs one line there, with its
// description (and its checks in io/config_validate.cpp); parsing, printing, equality, the key
// reference (config_keys_markdown) and the "did you mean" suggestions all walk it. Also the
// YAML printer (to_yaml).
#include "io/config_schema.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <limits>
#include <locale>
#include <sstream>
#include <variant>

#include "io/config.h"
#include "util/atomic_file.h"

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
                  "Compute the encoders' and update blocks' 3x3 convolutions by Winograd F(4x4, "
                  "3x3) where faster; needs model.precision fp32"),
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
                  "or auto (channels-last on CPUs where it is faster)"),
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
#undef DEFOM_ENUM_WORDS

template <class E>
std::string enum_word(E value) {
  for (const auto& [v, w] : EnumWords<E>::words())
    if (v == value) return w;
  return "?";
}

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

const CustomField* find_custom_field(const std::string& name) {
  for (const CustomField& f : custom_fields())
    if (name == f.name) return &f;
  return nullptr;
}

std::vector<std::string> custom_field_names() {
  std::vector<std::string> names;
  for (const CustomField& f : custom_fields()) names.push_back(f.name);
  return names;
}

// Custom dataset names become part of keys (data.custom.<name>.<key>) and of dataset names
// (custom:<name>): letters, digits, '_' and '-' only.
bool valid_custom_name(const std::string& name) {
  if (name.empty() || name.size() > 128) return false;
  return std::all_of(name.begin(), name.end(), [](char ch) {
    return std::isalnum(static_cast<unsigned char>(ch)) || ch == '_' || ch == '-';
  });
}

const std::vector<std::string>& section_names() {
  static const std::vector<std::string> names = {"model", "train",  "eval",
                                                 "data",  "camera", "dist"};
  return names;
}

const Field* find_field(const std::string& section, const std::string& name) {
  for (const Field& f : fields())
    if (section == f.section && name == f.name) return &f;
  return nullptr;
}

// ---------------------------------------------------------------------------------------------
// Suggestions

// Edit distance of a and b, or `bound` as soon as it is known to be at least `bound` (a row's
// minimum never decreases further down), so that nearest() need not finish hopeless candidates.
size_t levenshtein(const std::string& a, const std::string& b,
                   size_t bound = std::numeric_limits<size_t>::max()) {
  std::vector<size_t> prev(b.size() + 1), cur(b.size() + 1);
  for (size_t j = 0; j <= b.size(); ++j) prev[j] = j;
  for (size_t i = 1; i <= a.size(); ++i) {
    cur[0] = i;
    size_t row_min = cur[0];
    for (size_t j = 1; j <= b.size(); ++j) {
      const size_t subst = prev[j - 1] + (a[i - 1] == b[j - 1] ? 0 : 1);
      cur[j] = std::min({prev[j] + 1, cur[j - 1] + 1, subst});
      row_min = std::min(row_min, cur[j]);
    }
    if (row_min >= bound) return bound;
    std::swap(prev, cur);
  }
  return prev[b.size()];
}

// The first candidate at the smallest edit distance. Candidates that cannot beat the best so far
// (the length difference bounds the distance from below) are skipped: the suggestion cost was
// most of fuzz/fuzz_config's time on inputs full of unknown keys.
std::string nearest(const std::string& word, const std::vector<std::string>& candidates) {
  std::string best;
  size_t best_d = std::numeric_limits<size_t>::max();
  for (const std::string& c : candidates) {
    const size_t gap = word.size() > c.size() ? word.size() - c.size() : c.size() - word.size();
    if (gap >= best_d) continue;
    const size_t d = levenshtein(word, c, best_d);
    if (d < best_d) best_d = d, best = c;
  }
  return best;
}

std::string did_you_mean(const std::string& word, const std::vector<std::string>& candidates) {
  // No key or name is anywhere near this long; the edit distances would cost O(length) each
  // (a hostile multi-megabyte --set key took seconds; found by fuzz/fuzz_config).
  if (word.size() > 128) return std::string();
  const std::string best = nearest(word, candidates);
  return best.empty() ? std::string() : " (did you mean '" + best + "'?)";
}

// Keys of earlier versions: an unknown-key error says what replaced them.
std::string renamed_hint(const std::string& key) {
  if (key == "train.freeze_bn")
    return " (train.freeze_bn was replaced by train.bn_mode: true is 'frozen', false is 'train';"
           " see configs/sceneflow.yaml)";
  if (key == "train.dist_timeout_s") return " (train.dist_timeout_s was renamed dist.timeout_s)";
  return std::string();
}

// Candidate full keys for an unknown key: every field, as section.name.
std::vector<std::string> key_candidates() {
  std::vector<std::string> keys;
  for (const Field& f : fields()) keys.push_back(f.key());
  return keys;
}

std::string unknown_key_hint(const std::string& key) {
  const std::string renamed = renamed_hint(key);
  return renamed.empty() ? did_you_mean(key, key_candidates()) : renamed;
}

// ---------------------------------------------------------------------------------------------
// Printing

std::string format_double(double v) {
  if (std::isnan(v)) return ".nan";
  if (std::isinf(v)) return v > 0 ? ".inf" : "-.inf";
  char buf[64];
  if (v == std::floor(v) && std::fabs(v) < 1e15) {
    std::snprintf(buf, sizeof buf, "%.1f", v);  // integral values: "200000.0", not "2e+05"
    return buf;
  }
  for (int precision = 1; precision <= 17; ++precision) {
    std::snprintf(buf, sizeof buf, "%.*g", precision, v);
    double back = 0;
    if (parse_double_text(buf, back) && back == v) break;
  }
  // Keep a '.' in the mantissa ("1.0e-05", not "1e-05") so YAML 1.1 readers (PyYAML) also see
  // a float.
  std::string s = buf;
  const size_t e = s.find('e');
  if (s.find('.') == std::string::npos) s.insert(e == std::string::npos ? s.size() : e, ".0");
  return s;
}

// Plain when unambiguous, otherwise double-quoted with escapes.
std::string format_string(const std::string& s) {
  auto safe_char = [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '.' || c == '/' ||
           c == '-' || c == '+';
  };
  bool plain =
      !s.empty() && s != "null" && s != "Null" && s != "NULL" &&
      (std::isalnum(static_cast<unsigned char>(s[0])) || s[0] == '_' || s[0] == '.' || s[0] == '/');
  for (char c : s) plain = plain && safe_char(c);
  if (plain) return s;
  std::string out = "\"";
  for (unsigned char c : s) {
    switch (c) {
      case '"':
        out += "\\\"";
        break;
      case '\\':
        out += "\\\\";
        break;
      case '\n':
        out += "\\n";
        break;
      case '\t':
        out += "\\t";
        break;
      case '\r':
        out += "\\r";
        break;
      default:
        if (c < 0x20 || c == 0x7f) {
          char buf[8];
          std::snprintf(buf, sizeof buf, "\\x%02x", c);
          out += buf;
        } else {
          out += static_cast<char>(c);
        }
    }
  }
  return out + "\"";
}

template <class T, class F>
std::string format_list(const std::vector<T>& v, F format_one) {
  std::string out = "[";
  for (size_t i = 0; i < v.size(); ++i) out += (i ? ", " : "") + format_one(v[i]);
  return out + "]";
}

// The value of one key of a custom dataset entry as YAML text.
std::string format_custom_value(const CustomDatasetConfig& entry, const CustomField& f) {
  return std::visit(
      [&](auto member) -> std::string {
        const auto& v = entry.*member;
        using T = std::decay_t<decltype(v)>;
        if constexpr (std::is_same_v<T, std::string>) {
          return format_string(v);
        } else if constexpr (std::is_same_v<T, bool>) {
          return v ? "true" : "false";
        } else if constexpr (std::is_same_v<T, std::vector<double>>) {
          return format_list(v, format_double);
        } else {
          return format_double(v);
        }
      },
      f.member);
}

// The value of one field as YAML text (a map is printed in flow style).
std::string format_value(const Config& cfg, const Field& field) {
  return std::visit(
      [&](auto get) -> std::string {
        const auto& v = get(const_cast<Config&>(cfg));
        using T = std::decay_t<decltype(v)>;
        if constexpr (std::is_same_v<T, std::string>) {
          return format_string(v);
        } else if constexpr (std::is_enum_v<T>) {
          return enum_word(v);
        } else if constexpr (std::is_same_v<T, int>) {
          return std::to_string(v);
        } else if constexpr (std::is_same_v<T, double>) {
          return format_double(v);
        } else if constexpr (std::is_same_v<T, bool>) {
          return v ? "true" : "false";
        } else if constexpr (std::is_same_v<T, std::vector<int>>) {
          return format_list(v, [](int x) { return std::to_string(x); });
        } else if constexpr (std::is_same_v<T, std::vector<double>>) {
          return format_list(v, format_double);
        } else if constexpr (std::is_same_v<T, std::vector<std::string>>) {
          return format_list(v, format_string);
        } else if constexpr (std::is_same_v<T, CustomMap>) {
          std::string out = "{";
          bool first = true;
          for (const auto& [k, entry] : v) {
            out += (first ? "" : ", ") + format_string(k) + ": {";
            bool first_key = true;
            for (const CustomField& f : custom_fields()) {
              out += (first_key ? "" : ", ") + std::string(f.name) + ": " +
                     format_custom_value(entry, f);
              first_key = false;
            }
            out += "}";
            first = false;
          }
          return out + "}";
        } else {
          std::string out = "{";
          bool first = true;
          for (const auto& [k, val] : v) {
            out += (first ? "" : ", ") + format_string(k) + ": " + format_string(val);
            first = false;
          }
          return out + "}";
        }
      },
      field.get);
}

}  // namespace config_detail

using namespace config_detail;

std::string to_string(Precision value) { return enum_word(value); }
std::string to_string(BnMode value) { return enum_word(value); }
std::string to_string(MemoryFormat value) { return enum_word(value); }
std::string to_string(MiddleburyRes value) { return enum_word(value); }
std::string to_string(OnError value) { return enum_word(value); }

std::vector<std::string> config_keys() { return key_candidates(); }

namespace {

// One markdown table cell: '|' escaped.
std::string markdown_cell(const std::string& text) {
  std::string out;
  for (const char ch : text) {
    if (ch == '|') out += '\\';
    out += ch;
  }
  return out;
}

std::string markdown_row(const std::string& key, const std::string& value, const char* doc) {
  return "| `" + markdown_cell(key) + "` | " + markdown_cell(value) + " | " + markdown_cell(doc) +
         " |\n";
}

}  // namespace

std::string config_keys_markdown() {
  const Config defaults;
  std::string out = "| key | default | what it does |\n|---|---|---|\n";
  for (const Field& f : fields()) out += markdown_row(f.key(), format_value(defaults, f), f.doc);
  const CustomDatasetConfig custom;
  for (const CustomField& f : custom_fields())
    out += markdown_row(std::string("data.custom.<name>.") + f.name, format_custom_value(custom, f),
                        f.doc);
  return out;
}

bool operator==(const CustomDatasetConfig& a, const CustomDatasetConfig& b) {
  for (const CustomField& f : custom_fields()) {
    const bool same = std::visit([&](auto member) { return a.*member == b.*member; }, f.member);
    if (!same) return false;
  }
  return true;
}

bool operator==(const Config& a, const Config& b) {
  for (const Field& f : fields()) {
    const bool same = std::visit(
        [&](auto get) {
          const auto& va = get(const_cast<Config&>(a));
          const auto& vb = get(const_cast<Config&>(b));
          return va == vb;
        },
        f.get);
    if (!same) return false;
  }
  return true;
}

std::string to_yaml(const Config& cfg) {
  std::string out = "# defom configuration, fully resolved (every key of every section)\n";
  std::string section;
  for (const Field& f : fields()) {
    if (section != f.section) {
      section = f.section;
      out += section + ":\n";
    }
    if (std::holds_alternative<CustomMap& (*)(Config&)>(f.get)) {
      const CustomMap& m = std::get<CustomMap& (*)(Config&)>(f.get)(const_cast<Config&>(cfg));
      if (m.empty()) {
        out += std::string("  ") + f.name + ": {}\n";
        continue;
      }
      out += std::string("  ") + f.name + ":\n";
      for (const auto& [name, entry] : m) {
        out += "    " + format_string(name) + ":\n";  // names are plain (valid_custom_name)
        for (const CustomField& cf : custom_fields())
          out += std::string("      ") + cf.name + ": " + format_custom_value(entry, cf) + "\n";
      }
      continue;
    }
    const bool is_map = std::holds_alternative<StringMap& (*)(Config&)>(f.get);
    if (is_map) {
      const StringMap& m = std::get<StringMap& (*)(Config&)>(f.get)(const_cast<Config&>(cfg));
      if (m.empty()) {
        out += std::string("  ") + f.name + ": {}\n";
      } else {
        out += std::string("  ") + f.name + ":\n";
        for (const auto& [k, v] : m) {
          // YAML limits implicit keys to 1024 characters; longer ones need the explicit form
          // (found by fuzz/fuzz_config: the printed config did not load back).
          const std::string key = format_string(k);
          if (key.size() > 1000) {
            out += "    ? " + key + "\n    : " + format_string(v) + "\n";
          } else {
            out += "    " + key + ": " + format_string(v) + "\n";
          }
        }
      }
      continue;
    }
    out += std::string("  ") + f.name + ": " + format_value(cfg, f) + "\n";
  }
  return out;
}

void save_config(const Config& cfg, const std::string& path) {
  try {
    util::write_file_atomic(path, to_yaml(cfg));
  } catch (const std::exception& e) {
    fail(std::string("save_config: ") + e.what());  // the message names the path
  }
}

std::string dataset_root(const DataConfig& data, const std::string& name,
                         const std::string& default_dir) {
  auto it = data.roots.find(name);
  if (it != data.roots.end() && !it->second.empty()) return it->second;
  std::string root = data.datasets_root;
  if (default_dir.empty()) return root;
  if (!root.empty() && root.back() == '/') return root + default_dir;
  return root + "/" + default_dir;
}

}  // namespace defom
