// The single configuration of defom: defaults -> YAML file(s) -> `--set a.b=c` overrides.
// Names are the reference's argument names (../shared/REFERENCE.md) so its scripts carry over.
// This header is torch-free on purpose: every binary and most tests include it.
#pragma once

#include <map>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace defom {

// The enumerated settings: read once, when the configuration loads (an unknown word is an error
// naming the key and the words it takes), and printed back as the same words (to_string).
enum class Precision { fp32, bf16 };                         // model.precision
enum class BnMode { train, frozen, until_validation };       // train.bn_mode
enum class MemoryFormat { nchw, channels_last, automatic };  // train.channels_last: false|true|auto
enum class WinogradMode { off, on, automatic };              // model.winograd: false|true|auto
enum class MiddleburyRes { F, H, Q };  // eval.middlebury_res (full|half|quarter)
enum class OnError { stop, skip };     // eval.on_error

// The YAML word of each value ("fp32", "until_validation", "auto", "H", "skip").
std::string to_string(Precision value);
std::string to_string(BnMode value);
std::string to_string(MemoryFormat value);
std::string to_string(WinogradMode value);
std::string to_string(MiddleburyRes value);
std::string to_string(OnError value);

// The model's architecture (reference argparse names) plus the Table-3 ablation switches.
struct ModelConfig {
  std::string dinov2_encoder = "vits";  // vits | vitb | vitl | vitg
  double idepth_scale = 0.5;
  std::vector<int> hidden_dims = {128, 128, 128};
  int corr_levels = 2;
  int corr_radius = 4;
  std::vector<double> scale_list = {0.125, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0};
  int scale_corr_radius = 2;
  int n_downsample = 2;
  std::string context_norm = "batch";  // batch | group | instance | none
  int n_gru_layers = 3;
  // Ablation switches (paper Table 3). All off and no scale update = RAFT-Stereo baseline.
  bool use_defom_context = true;  // CCE: DPT context maps added into cnet
  bool use_defom_feature = true;  // CFE: DPT fused map added into fnet
  bool depth_init = true;         // DI: initial disparity from DAv2 inverse depth (else zero)
  bool scale_update = true;       // SU: build scale_update_block (set false when scale_iters are 0)
  double drop_path_rate = 0.2;    // cnet drop-path on the DAv2 context terms (training only)
  std::string dav2_checkpoint;    // Depth Anything V2 .pth loaded into defomencoder.depth_anything
  Precision precision = Precision::fp32;
  // The encoders' and update blocks' 3x3 convolutions by Winograd F(4x4, 3x3) where faster
  // (models/kernels/winograd_conv): fewer products, rounding ~3x the direct convolution's
  // (golden parity holds). auto: in every fp32 NCHW model (models::winograd_applies), and in a
  // bf16 model the wide convolutions where fp32 Winograd beats the bf16 direct one
  // (models::bf16_winograd_applies); true insists (a bf16 or channels-last setting is a config
  // error); false: the reference's direct convolutions.
  WinogradMode winograd = WinogradMode::automatic;

  // True when any DAv2 part is needed (CFE, CCE or DI).
  bool uses_dav2() const { return use_defom_context || use_defom_feature || depth_init; }
};

struct TrainConfig {
  std::string name = "defom-stereo";
  int batch_size = 8;
  double lr = 2e-4;
  double wdecay = 1e-5;
  int num_steps = 200000;
  std::vector<int> image_size = {320, 736};  // crop H, W
  int train_iters = 18;
  int scale_iters = 8;
  std::vector<std::string> train_datasets = {"sceneflow"};
  std::vector<int> train_folds = {1};
  // Augmentation (reference names).
  std::vector<double> spatial_scale = {-0.2, 0.4};
  std::vector<double> saturation_range = {0.0, 1.4};
  std::vector<double> img_gamma;  // empty = off
  std::string do_flip;            // "" | h | v
  bool noyjitter = false;
  // Optimisation details.
  double clip_grad_norm = 1.0;
  // BatchNorm of the context encoder in training (../shared/REFERENCE.md, Training recipe):
  //   train             trains throughout; SyncBatchNorm over the ranks of a distributed run
  //                     (the authors' runs, which produced the paper's checkpoints)
  //   frozen            eval mode from step 0: running statistics kept (freeze_bn()'s intent;
  //                     for fine-tuning on tiny batches)
  //   until_validation  trains until the first validation (step val_freq), frozen after: what
  //                     the reference's single-process train_stereo.py does
  BnMode bn_mode = BnMode::train;
  // Memory format of training's convolutions: false (NCHW, the parity default) | true
  // (channels-last) | auto (channels-last where it is the faster one: CPUs with AVX-512, see
  // models::channels_last_is_faster). Channels-last gradients agree with the reference's to
  // ~1e-3 relative instead of 1e-4 (summation order). models::use_channels_last resolves it.
  MemoryFormat channels_last = MemoryFormat::nchw;
  int seed = 1234;
  int num_workers = 2;
  std::string device = "cpu";
  // Checkpoints and logs.
  std::string restore_ckpt;
  bool restore_strict = true;
  std::string checkpoint_dir = "checkpoints";
  std::string log_dir = "runs";
  int val_freq = 10000;
  int save_latest_ckpt_freq = 1000;
  int save_ckpt_freq = 10000;
  int log_freq = 100;
  // Validation during training: an evaluation dataset name or custom:<name>; "" = the first of
  // eval.datasets (if any).
  std::string val_dataset;

  // train_folds resolved per dataset: a single entry applies to every dataset in train_datasets,
  // otherwise the lists pair up one to one (validate() checks the lengths).
  std::vector<int> folds() const {
    if (train_folds.size() == 1) return std::vector<int>(train_datasets.size(), train_folds[0]);
    return train_folds;
  }
};

struct EvalConfig {
  int valid_iters = 32;
  int scale_iters = 8;
  // things | kitti12 | kitti15 | eth3d | middlebury (at middlebury_res) | middlebury_F|H|Q
  std::vector<std::string> datasets = {"things"};
  MiddleburyRes middlebury_res = MiddleburyRes::H;
  // A sample that cannot be read or evaluated: stop the run, or report it and go on.
  OnError on_error = OnError::stop;
};

// A user's own dataset, declared as data.custom.<name> and named "custom:<name>" wherever a
// dataset is named (train.train_datasets, train.val_dataset, eval.datasets, defom_eval --dataset).
// The samples come from `list` (a text file, one sample per line: "left right [disparity]
// [mask]", paths relative to the list file, '#' starts a comment) or from the globs left/right
// (and gt, mask), matched by sorted order. Relative `list` and glob paths are relative to the
// working directory (as data.datasets_root).
struct CustomDatasetConfig {
  std::string list;
  std::string left, right, gt, mask;  // globs (instead of list)
  // Ground-truth encoding: pfm (inf = invalid) | png16 (value / 256, 0 = invalid) | png8 (the
  // value itself, 0 = invalid) | npy (float32/64 disparity) | exr (first channel) | depth (a
  // depth map: .png 16-bit, .npy, .pfm or .exr by extension; disp = fx * baseline / (value /
  // depth_scale), value 0 = invalid).
  std::string disparity = "pfm";
  bool sparse = false;             // sparse ground truth: sparse augmentor, KITTI-like defaults
  double depth_scale = 1.0;        // depth: file units per metre (1000 for millimetres)
  double fx = 0.0;                 // depth: focal length in pixels
  double baseline = 0.0;           // depth: baseline in metres
  std::string calib;               // depth: instead of fx + baseline, a calibration file of the
                                   // rectified rig (geometry/calib.h formats); its doffs too
  std::string mask_use = "valid";  // the mask column/glob: valid (mask 0 = no ground truth) or
                                   // noc (non-occluded where set: an evaluation region only)
  // Evaluation protocol: the headline Bad-N threshold (px; 0 = 3 when sparse as KITTI, 1 when
  // dense as Scene Flow), the Bad-N thresholds the tables and JSON report (px, increasing;
  // empty = 0.5, 1, 2, 3, 4 as for the paper's sets) and the largest disparity scored (valid
  // gt < max_disparity; 0 = no bound when sparse, 192 when dense).
  double bad_threshold = 0.0;
  std::vector<double> bad_thresholds;
  double max_disparity = 0.0;
};
bool operator==(const CustomDatasetConfig& a, const CustomDatasetConfig& b);
inline bool operator!=(const CustomDatasetConfig& a, const CustomDatasetConfig& b) {
  return !(a == b);
}

struct DataConfig {
  std::string datasets_root = "datasets";
  // Per-dataset roots; an empty value means datasets_root/<reference folder name>.
  std::map<std::string, std::string> roots;
  // User datasets by name (see CustomDatasetConfig).
  std::map<std::string, CustomDatasetConfig> custom;
};

// "custom:<name>" names a data.custom entry.
constexpr const char* kCustomPrefix = "custom:";
inline bool is_custom_dataset(const std::string& name) { return name.rfind(kCustomPrefix, 0) == 0; }
inline std::string custom_dataset_key(const std::string& name) {
  return is_custom_dataset(name) ? name.substr(7) : std::string();
}

// A calibrated camera for defom_infer (and defom_eval --confidence's lr_tau): the calibration
// and what is derived from it (geometry/). defom_infer's flags --calib, --rectify-alpha,
// --confidence, --lr-tau, --min-depth, --max-depth and --min-confidence set these keys.
struct CameraConfig {
  // Calibration file(s) (geometry/calib.h: OpenCV FileStorage, 'left.yaml,right.yaml' ROS
  // camera_info, KITTI calib_cam_to_cam.txt, Middlebury/ETH3D calib.txt); '' = the pairs are
  // rectified and only disparity is computed. Relative to the working directory.
  std::string calib;
  double rectify_alpha = 0.0;  // stereoRectify's alpha (fisheye: balance), [0, 1]
  bool confidence = false;     // left-right check: a second forward on the mirrored pair
  double lr_tau = 1.0;         // consistency threshold (px)
  double min_depth = 0.0;      // point cloud filters (m; 0 = no bound)
  double max_depth = 0.0;
  double min_confidence = 0.0;  // [0, 1], needs confidence
};

// A distributed run: several defom_train processes (train/distributed.h). defom_train fills
// these from torchrun's environment (RANK, WORLD_SIZE, LOCAL_RANK, LOCAL_WORLD_SIZE,
// MASTER_ADDR, MASTER_PORT), then from its flags (--rank, --world-size, --local-rank,
// --master-addr, --master-port).
struct DistConfig {
  int world_size = 1;
  int rank = 0;
  int local_rank = -1;        // rank on this machine; -1 = rank (every rank on this machine)
  int local_world_size = -1;  // processes on this machine (they split its cores); -1 = world_size
  // The two with their -1 defaults resolved.
  int resolved_local_rank() const { return local_rank < 0 ? rank : local_rank; }
  int resolved_local_world_size() const {
    return local_world_size < 0 ? world_size : local_world_size;
  }
  std::string master_addr = "127.0.0.1";  // rank 0's machine (hosts the rendezvous)
  int master_port = 29500;
  // Seconds a rank waits for the others to connect or to join a collective before the run stops
  // with an error (PyTorch's default process-group timeout). A dead peer is detected at once.
  int timeout_s = 1800;
};

struct Config {
  ModelConfig model;
  TrainConfig train;
  EvalConfig eval;
  DataConfig data;
  CameraConfig camera;
  DistConfig dist;
};

// Field-by-field equality (every field of every section; doubles compared exactly).
bool operator==(const Config& a, const Config& b);
inline bool operator!=(const Config& a, const Config& b) { return !(a == b); }

// Every configuration problem: the message names the key, and the file and line where known.
class ConfigError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// One `a.b=c` override (value in YAML syntax, lists as [1,2]) and, when a binary's flag wrote it
// (`--dataset` for eval.datasets), that flag: errors then say "set at --dataset" rather than
// quoting the assignment.
struct ConfigOverride {
  std::string assignment;
  std::string flag;  // "" for --set and the library's own overrides
  ConfigOverride(std::string a, std::string f = "")
      : assignment(std::move(a)), flag(std::move(f)) {}
  ConfigOverride(const char* a) : assignment(a) {}
  bool operator==(const ConfigOverride& o) const {
    return assignment == o.assignment && flag == o.flag;
  }
};

// Layers the YAML files in order over the defaults, then applies the overrides; then validates.
// Throws ConfigError.
Config load_config(const std::vector<std::string>& files,
                   const std::vector<ConfigOverride>& overrides = {});

// Applies one YAML document (already read) or one override onto cfg; `origin` names it in errors.
// A document's `include:` files (one name or a list) are applied before its own keys, resolved
// relative to the directory of `origin`; data.roots entries merge into the existing map.
void apply_yaml_text(Config& cfg, const std::string& yaml_text, const std::string& origin);
void apply_override(Config& cfg, const ConfigOverride& override_);

// Range and consistency checks (throws ConfigError naming the key).
void validate(const Config& cfg);

// The fully resolved configuration as YAML (what --print-config prints and runs save).
std::string to_yaml(const Config& cfg);

// Writes to_yaml(cfg) to path atomically (temp file + rename).
void save_config(const Config& cfg, const std::string& path);

// The dataset names validate() accepts (the reference's names): train.train_datasets as in the
// reference fetch_dataset, eval.datasets as in its evaluate_stereo.py (plus "middlebury").
const std::vector<std::string>& known_train_datasets();
const std::vector<std::string>& known_eval_datasets();

// The evaluation set a name means: "middlebury" at `res` is "middlebury_<res>" (F, H or Q);
// every other name is itself.
std::string eval_dataset_name(const std::string& name, MiddleburyRes res);

// Every key `section.name` in to_yaml order (the maps are `data.roots`, set as
// `data.roots.<name>=<path>`, and `data.custom`, set as `data.custom.<name>.<key>=<value>`).
std::vector<std::string> config_keys();

// Every key with its default (as to_yaml prints it) and its one-line description: a markdown
// table `| key | default | what it does |`, one row per key in to_yaml order, then the keys of
// one data.custom.<name> entry (what --print-keys prints; docs/configuration.md "Every key").
std::string config_keys_markdown();

// Root of one dataset: data.roots[name] if set, else datasets_root/default_dir.
std::string dataset_root(const DataConfig& data, const std::string& name,
                         const std::string& default_dir);

}  // namespace defom
