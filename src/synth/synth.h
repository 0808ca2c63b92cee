// defom_synth: a synthetic stereo set with exact ground truth, written in the Scene Flow layout
// so that the Scene Flow readers (datasets.h make_sceneflow / make_things_test), the augmentation
// and the evaluation run on it unchanged. Torch-free (OpenCV only).
//
// Scenes. Each scene is a stack of planar layers in the left camera's coordinates: a background
// (a fronto-parallel or slanted plane; for the Driving part a far wall plus a ground plane whose
// disparity grows towards the bottom) and objects (rotated rectangles, ellipses, star-shaped
// polygons) nearer than the background. A layer's disparity is linear in the left pixel position,
// d(x, y) = a + b x + c y, and its texture is stored on the left pixel grid (a random crop of a
// photograph at a random scale/rotation/colour, or procedural value noise / stripes). Both views
// are rendered with a per-pixel z-buffer (the largest disparity covering a pixel wins):
//   left pixel (x, y)  shows the layer's texel (x, y) exactly;
//   right pixel (xr, y) shows the layer point x = (xr + a + c y) / (1 - b), i.e. xr = x - d(x, y),
//     sampled from the texture with linear interpolation along the row.
// Shapes are tested analytically at the exact (sub-pixel) position in both views, so occlusions
// and the left- and right-view disparity maps are exact. Consequence used by the tests: for every
// right pixel xr with right-view disparity dR whose left correspondent x = xr + dR is visible in
// the left view (left pixels floor(x) and floor(x) + 1 show the right pixel's layer), the left
// disparity interpolated linearly at x is dR and the right clean image at xr equals the left clean
// image interpolated linearly at x (up to float rounding; <= 1 grey level in the 8-bit files), when
// photometric differences are off. With integer_disparity, left pixel x and right pixel x - d
// agree exactly wherever the right disparity there is d.
//
// Layout (<out> is the Scene Flow root, e.g. data.roots.sceneflow: <out>):
//   <out>/FlyingThings3D/frames_{clean,final}pass/{TRAIN,TEST}/<A|B|C>/<seq>/{left,right}/<f>.png
//   <out>/FlyingThings3D/disparity/{TRAIN,TEST}/<A|B|C>/<seq>/{left,right}/<f>.pfm
//   <out>/Monkaa/frames_{clean,final}pass/<scene>/{left,right}/<f>.png     (+ disparity/)
//   <out>/Driving/frames_{clean,final}pass/<focal>/<direction>/<speed>/{left,right}/<f>.png (+ ..)
//   <out>/defom_synth.json   options and counts (written first with "complete": false, rewritten
//                            with "complete": true at the end)
// The training split (make_sceneflow, Split::Train) requires all three sub-collections, so `train`
// pairs are divided into FlyingThings3D TRAIN, Monkaa and Driving; `test` pairs are FlyingThings3D
// TEST (make_sceneflow Split::Test and make_things_test, whose 400-image validation subset is
// permutation(n)[:400], i.e. every TEST image when n <= 400). FlyingThings3D sequences hold
// `frames_per_sequence` frames numbered from 0006 (sequences 0000.. in A, then B, C every 750
// TRAIN / 50 TEST sequences, like the real set), Monkaa scenes synth_<k> frames from 0000, Driving
// the 8 folders {15mm,35mm}_focallength/scene_{backwards,forwards}/{fast,slow} in turn, frames from
// 0001. Disparities (PFM, dense, positive, both views) lie in (0, max_disp). The final pass is the
// clean pass with a mild Gaussian blur and sensor noise.
//
// Determinism: scene k of a part is drawn from std::mt19937_64 seeded from (seed, part, k) and
// everything after is deterministic, so the output is byte-identical for the same options and
// texture folder whatever the number of threads.
#pragma once

#include <cstddef>
#include <cstdint>
#include <iosfwd>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace defom::synth {

// The photographs Debian's opencv-doc ships (loaded once: *.jpg, *.jpeg, *.png, sorted by name).
inline constexpr const char* kSynthTextureDir = "/usr/share/doc/opencv-doc/examples/data";

struct SynthOptions {
  std::string out;   // root of the generated tree (required)
  int train = 1000;  // training pairs in total: FlyingThings3D TRAIN + Monkaa + Driving
  int test = 100;    // FlyingThings3D TEST pairs
  // Of `train`, the pairs written as Monkaa / Driving; -1 = automatic (10% each, at least 1 each
  // when train >= 3: make_sceneflow's training split requires all three sub-collections).
  int monkaa = -1;
  int driving = -1;
  int height = 256, width = 512;
  std::uint64_t seed = 0;
  // Gain/bias/gamma jitter and slight noise, independently per view (clean and final pass).
  bool photometric = true;
  float max_disp = 64;  // every disparity lies in (0, max_disp)
  // Each scene's disparities are raised by a random shift in [0, disp_shift) px, the scene laid
  // out in (0, max_disp - shift) first, so that every disparity still lies in (0, max_disp). A
  // shifted scene has no far background: near scenes as Middlebury's (the Aloe pair at quarter
  // resolution lies in 10.75-52.75 px), or cameras whose principal points differ (Middlebury's
  // doffs). 0 (the default) draws nothing: the same scenes as before the option existed.
  float disp_shift = 0;
  // Objects per FlyingThings3D scene; Monkaa (larger objects) and Driving use half as many.
  int min_objects = 5, max_objects = 15;
  int frames_per_sequence = 10;
  bool final_pass = true;  // also write frames_finalpass (the training mix counts clean + final)
  // Folder of photographs used as textures; "" or a missing folder = procedural textures only.
  std::string texture_dir = kSynthTextureDir;
  int threads = 2;  // worker threads over scenes (<= 0: std::thread::hardware_concurrency())
  // Replace an earlier defom_synth output in `out` (only if <out>/defom_synth.json exists; its
  // FlyingThings3D/Monkaa/Driving folders are deleted first). Without it an existing output is an
  // error, so that two generations never mix.
  bool overwrite = false;
  // Exactness check mode, not for training: every layer is fronto-parallel at an integer disparity,
  // so each left pixel's correspondent x - d falls on a right pixel centre.
  bool integer_disparity = false;
  // "sceneflow" (the tree above) or "list": the custom-dataset list layout (io/config.h
  // CustomDatasetConfig) with the same scenes, byte for byte:
  //   <out>/{train,test}/{left,right}/<k>.png   the final pass (clean when final_pass is off),
  //                                             k = 000000.. in generation order
  //   <out>/{train,test}/disparity/<k>.pfm      left-view disparity
  //   <out>/train.txt, <out>/test.txt           "train/left/<k>.png train/right/<k>.png
  //                                             train/disparity/<k>.pfm" per line (written last)
  // Train pairs are those of FlyingThings3D TRAIN, Monkaa and Driving in that order, test pairs
  // those of FlyingThings3D TEST, so `test` equals make_sceneflow(out, "final", Split::Test).
  std::string layout = "sceneflow";
  // Also the TEST pairs as a raw calibrated camera takes them, for the camera tools
  // (write_synthetic_rig below): <out>/rig/.
  bool rig = false;
};

struct SynthReport {
  std::string out;
  int things_train = 0, monkaa = 0, driving = 0, things_test = 0;  // pairs per part
  int textures = 0;                  // photographs loaded from texture_dir
  std::size_t files = 0;             // image and disparity files written
  float min_disp = 0, max_disp = 0;  // over every written disparity map (both views)
  double seconds = 0;
};

// The parts of the generated tree.
enum class SynthPart { ThingsTrain, Monkaa, Driving, ThingsTest };

// Where one generated pair lives, relative to `out`.
struct SynthPair {
  SynthPart part = SynthPart::ThingsTrain;
  int index = 0;      // index within the part (with `part` and the seed: the scene's RNG seed)
  std::string sub;    // FlyingThings3D, Monkaa or Driving
  std::string seq;    // e.g. TRAIN/A/0003, synth_0001, 15mm_focallength/scene_forwards/fast
  std::string frame;  // e.g. 0006
  // <sub>/frames_<pass>pass/<seq>/<view>/<frame>.png, pass "clean"|"final", view "left"|"right".
  std::string image(const std::string& pass, const std::string& view) const;
  // <sub>/disparity/<seq>/<view>/<frame>.pfm
  std::string disparity(const std::string& view) const;
};

// Part sizes resolved from the options (monkaa/driving -1 -> automatic); throws
// std::invalid_argument on invalid options (negative counts, parts that do not fit in `train`,
// a size below 16x16, max_disp not in [4, width], disp_shift not in [0, max_disp - 4],
// min/max_objects out of order, ...).
struct SynthCounts {
  int things_train = 0, monkaa = 0, driving = 0, things_test = 0;
};
SynthCounts synthetic_counts(const SynthOptions& opts);

// Every pair the options produce, in generation order: FlyingThings3D TRAIN, Monkaa, Driving,
// FlyingThings3D TEST.
std::vector<SynthPair> synthetic_layout(const SynthOptions& opts);

// One rendered scene in memory: clean images CV_32FC3 RGB 0..255 (photometric differences applied
// when enabled; the files hold them rounded to 8 bits), disparities CV_32FC1 of both views (the
// files hold them bit-exactly), and the index of the layer each pixel shows (CV_32SC1; 0 = the
// background, then the other layers back to front; not written to files).
struct SynthScene {
  cv::Mat left, right, disp_left, disp_right;
  cv::Mat layer_left, layer_right;
};
// Renders scene `index` of `part` (textures: photographs as load_synthetic_textures returns, may
// be empty). Deterministic.
SynthScene render_synthetic_scene(const SynthOptions& opts, SynthPart part, int index,
                                  const std::vector<cv::Mat>& photos);
// Files of the texture folder that are never textures: opencv-doc's Aloe pair and its ground truth
// (left, right, ground truth: defom_demo's default real pair is built from this list), the
// quickstart's real-image evaluation, so crops of them in the training set would leak the test
// images into training.
inline constexpr const char* kSynthHeldOutTextures[] = {"aloeL.jpg", "aloeR.jpg", "aloeGT.png"};

// The photographs of `dir` as CV_8UC3 RGB (longest side at most 512; images below 64 pixels or
// almost uniform are skipped, and so are kSynthHeldOutTextures), sorted by file name. Empty when
// `dir` is "" or not a folder.
// Decoded by `threads` threads (<= 0: all cores); the result does not depend on it.
std::vector<cv::Mat> load_synthetic_textures(const std::string& dir, int threads = 2);

// The TEST pairs of the output as the raw images of a calibrated camera
// (geom::example_raw_rig at the set's size): each rendered pair is taken as the rig's rectified
// view (stereoRectify, alpha 0) and mapped back through the inverse rectification. Writes
//   <out>/rig/rig.yml                 the raw calibration (OpenCV FileStorage: K1 D1 K2 D2 R T, m)
//   <out>/rig/raw/{left,right}/<k>.png the raw, distorted pair (0 where a ray leaves the view)
//   <out>/rig/disparity/<k>.pfm       ground truth in the rectified left view
//   <out>/rig/depth/<k>.pfm           its depth fx * B / d (metres)
// k = 000000.. in TEST order; the pairs are read back from the files just written (final pass,
// clean when final_pass is off). Returns the number of files written.
std::size_t write_synthetic_rig(const SynthOptions& opts, std::ostream* progress = nullptr);

// Generates the whole tree (layout above). Progress lines go to `progress` when not null. Throws
// std::invalid_argument for invalid options, std::runtime_error for I/O problems or an existing
// output without `overwrite`.
SynthReport generate_synthetic(const SynthOptions& opts, std::ostream* progress = nullptr);

// Why `opts.out` does not hold what generate_synthetic(opts) would write: "" when its
// defom_synth.json records a complete generation with exactly these options (every recorded
// field: size, counts, seed, disparity range and shift, textures and the held-out list, passes,
// layout), else one line naming the first difference (no marker, an unfinished generation, a
// field recorded with another value or not at all by an older defom_synth). Reads nothing but the
// marker; the worker thread count is not an option of the output. Throws std::invalid_argument
// for invalid options.
std::string synthetic_output_difference(const SynthOptions& opts);

}  // namespace defom::synth
