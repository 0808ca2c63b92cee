// The dataset readers of the paper (training and evaluation sets), the decoding of every
// ground-truth encoding, and the training mix. Torch-free (OpenCV + nlohmann_json).
//
// Listing happens once, at construction: every problem (missing root, empty listing, a left image
// without its right image or its ground truth, ...) throws DatasetError naming the dataset and the
// path, e.g. "kitti15: no right image for .../image_2/000000_10.png (expected
// .../image_3/000000_10.png)". Listings are sorted lexicographically by full path (left image,
// then right image), so they are deterministic and match the reference's sorted globs. The
// reference's `glob` is mirrored: `*` matches within one path component and never matches a
// leading '.', directories are followed through symlinks.
//
// Dataset names are the rows of io/dataset_registry.h (known_train_datasets(),
// known_eval_datasets()); their roots are data.roots[<root key>] if set, else
// data.datasets_root/<folder> (resolve_dataset_root), both columns of the registry (the folders
// are the defaults of the reference's core/stereo_datasets.py, with the KITTI root + split
// convention "KITTI" + "12"/"15").
//
// Valid masks produced by load_sample (the evaluation and the loss apply their own bounds):
//   PFM: finite (dense) / finite and < 1024 (sparse: ETH3D, Middlebury; the reference's
//   `valid = disp < 1024` for readers without a mask, so 0 and negative values count); PNG16
//   KITTI/InStereo2K and PNG8: value > 0; CREStereo PNG16 (dense, the reference gives no mask): all
//   ones; Sintel: disparity > 0 and occlusion mask == 0 (reference readDispSintelStereo); VKITTI2:
//   0 < depth < 655 m (disp set to 0 elsewhere, as the reference); Falling Things, TartanAir, 3D
//   Ken Burns (depth -> disp): finite and > 0; Booster: finite and > 0. MiddEval3 training listings
//   additionally require mask0nocc == 255 (SampleFiles::valid_nocc_only).
// Note: for dense sets the reference recomputes valid = |disp| < 512 after augmentation and
// ignores the reader's mask; that is the loader's business.
#pragma once

#include <functional>
#include <memory>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "data/dataset.h"
#include "io/config.h"

namespace defom::data {

// ---- decoding ----------------------------------------------------------------------------------

// A .npy array (format versions 1.0, 2.0, 3.0): little-endian (or byte-order-free) float32 or
// float64, C order, shape (H, W) or (H, W, 1). Returns CV_32FC1 or CV_64FC1 of the file's values.
// Throws DatasetError naming the file (bad magic, unsupported dtype/order/shape, sizes that do not
// match the file, truncated data).
cv::Mat read_npy(const std::string& path);

// OpenCV's EXR codec is off unless OPENCV_IO_ENABLE_OPENEXR is set when the codec is first used;
// this sets it to 1 (unless the environment already sets it) once per process. Called by the EXR
// decoding; call it yourself before cv::imwrite of an EXR.
void ensure_openexr_enabled();

// Ground truth of one file in the given encoding (CV_32FC1) and its valid mask (CV_32FC1 0/1,
// same size) following the table above. `files` supplies the metadata path (Falling Things,
// 3D Ken Burns), the occlusion mask (Sintel) and the sparse flag (PFM). Throws DatasetError
// "<dataset>: <file>: <problem>".
cv::Mat decode_disparity(const std::string& path, DispEncoding encoding, const SampleFiles& files,
                         cv::Mat* valid);

// Decodes one listed sample: images (read_image_rgb), left ground truth + valid, right-view
// ground truth when files.disp_right is set, the raw mask when files.mask is set. Checks that
// every map has the left image's size (DatasetError naming both files and both sizes). Every
// io::FormatError becomes a DatasetError with the dataset name prepended.
StereoSample load_sample(const SampleFiles& files);

// ---- readers -----------------------------------------------------------------------------------

enum class Split {
  Train,  // the split with ground truth ("training"/"TRAIN"/"train")
  Test,   // the benchmark test split, listed without ground truth (FlyingThings3D: TEST, with GT)
};

struct DatasetOptions {
  Split split = Split::Train;
  // Evaluation listing (as the reference's is_eval): MiddEval3 keeps only the scenes of
  // MiddEval3/official_train.txt and does not restrict valid to mask0nocc == 255.
  bool evaluation = false;
  // Scene Flow and Sintel render pass: "clean", "final", or "" = both (the reference's training:
  // all clean samples, then all final ones). "things" always uses "final" unless set.
  std::string pass;
  // Resolution used for the name "middlebury" (eval.middlebury_res).
  MiddleburyRes middlebury_res = MiddleburyRes::H;
  // "things": the reference's 400-image validation subset of FlyingThings3D TEST (else all).
  bool things_subset = true;
  // Receives warnings (e.g. MiddEval3/official_train.txt missing); null = print to std::cerr.
  std::function<void(const std::string&)> warn;
};

// A dataset backed by a fixed list of samples (what every reader returns).
class ListDataset : public StereoDataset {
 public:
  // Sets every sample's `dataset` and `sparse` fields to name / sparse.
  ListDataset(std::string name, bool sparse, std::vector<SampleFiles> samples);
  std::string name() const override { return name_; }
  bool sparse() const override { return sparse_; }
  const std::vector<SampleFiles>& samples() const override { return samples_; }

 private:
  std::string name_;
  bool sparse_;
  std::vector<SampleFiles> samples_;
};

// Scene Flow `root` = .../SceneFlow (Freiburg layout):
//   FlyingThings3D/frames_<pass>pass/{TRAIN,TEST}/<A|B|C>/<seq>/left/<frame>.png (+ right/)
//   Monkaa/frames_<pass>pass/<scene>/left/<frame>.png
//   Driving/frames_<pass>pass/<focal>/<direction>/<speed>/left/<frame>.png
//   GT: the same path with frames_<pass>pass -> disparity and .png -> .pfm, left/ and right/.
// Training (split Train): FlyingThings3D TRAIN + Monkaa + Driving, per pass (clean then final
// when pass is ""). Split Test: FlyingThings3D TEST only. Dense PFM, right-view GT.
std::unique_ptr<StereoDataset> make_sceneflow(const std::string& root, const std::string& pass = "",
                                              Split split = Split::Train);
// Evaluation "things": FlyingThings3D TEST of one pass (default final), restricted to the
// validation subset (things_validation_indices of the sorted TEST listing) when `subset`.
std::unique_ptr<StereoDataset> make_things_test(const std::string& root,
                                                const std::string& pass = "final",
                                                bool subset = true);

// KITTI 2012 (`year` 2012, root .../KITTI12): {training,testing}/colored_0|colored_1/*_10.png,
//   GT training/disp_occ/*_10.png.
// KITTI 2015 (`year` 2015, root .../KITTI15): {training,testing}/image_2|image_3/*_10.png,
//   GT training/disp_occ_0/*_10.png. Both 16-bit PNG / 256, sparse, no right-view GT.
std::unique_ptr<StereoDataset> make_kitti(const std::string& root, int year,
                                          Split split = Split::Train);

// MiddEval3 (root .../Middlebury): MiddEval3/{training,test}<res>/<scene>/im0.png, im1.png,
//   training GT disp0GT.pfm + mask0nocc.png (both required). With `official_only`, only the
//   scenes listed in MiddEval3/official_train.txt (one per line, blank lines ignored; a listed
//   scene that is missing is an error); if that file does not exist all scenes are used and a
//   warning is given. Sparse.
std::unique_ptr<StereoDataset> make_middlebury_eval3(
    const std::string& root, const std::string& res, Split split = Split::Train,
    bool official_only = false, bool evaluation = false,
    const std::function<void(const std::string&)>& warn = nullptr);
// Middlebury 2005 / 2006 (`year` 2005|2006, root .../Middlebury): <year>/<scene>/ with GT
//   disp1.png (left, view1) and disp5.png (right view, optional) as 8-bit PNG disparities; one
//   sample for the scene-level view1.png/view5.png pair if present and one per
//   Illum<i>/Exp<e>/view1.png + view5.png (each illumination/exposure combination; the
//   reference lists these in comments only). A scene without any pair or without disp1.png is an
//   error. Sparse.
// Middlebury 2014 (`year` 2014): 2014/<scene>/im0.png with im1.png, im1E.png, im1L.png (E/L when
//   present; im1.png required), GT disp0.pfm, right-view disp1.pfm (optional). Sparse.
// Middlebury 2021 (`year` 2021): 2021/data/<scene>/im0.png, im1.png, disp0.pfm (+ disp1.pfm if
//   present), plus ambient/L0/im0e<k>.png + im1e<k>.png for k = 0..3 where im0e<k> exists (the
//   reference's choice), all with the scene's disp0.pfm. Sparse.
std::unique_ptr<StereoDataset> make_middlebury_collection(const std::string& root, int year);

// ETH3D (root .../ETH3D): two_view_{training,testing}/<scene>/im0.png, im1.png; GT
//   two_view_training_gt/<scene>/disp0GT.pfm (+ mask0nocc.png as the mask when present). Sparse.
std::unique_ptr<StereoDataset> make_eth3d(const std::string& root, Split split = Split::Train);

// Sintel Stereo (root .../SintelStereo): training/<pass>_left/<scene>/frame_<n>.png with
//   training/<pass>_right/..., GT training/disparities/<scene>/frame_<n>.png (RGB encoding) and
//   mask training/occlusions/<scene>/frame_<n>.png (required). Passes: every training/*_left
//   folder ("clean_left", "final_left") for pass "", else only <pass>_left. Dense.
std::unique_ptr<StereoDataset> make_sintel_stereo(const std::string& root,
                                                  const std::string& pass = "");

// Falling Things (root .../FallingThings): fat/single/<object>/<scene>/<n>.left.jpg and
//   fat/mixed/<scene>/<n>.left.jpg, right <n>.right.jpg, GT depth <n>.left.depth.png
//   (+ <n>.right.depth.png), fx from _camera_settings.json in the same folder (required). Dense.
std::unique_ptr<StereoDataset> make_falling_things(const std::string& root);

// TartanAir (root .../TartanAir): <env>/<env>/<Easy|Hard>/<P###>/image_left/<n>_left.png,
//   right image_right/<n>_right.png, GT depth_left/<n>_left_depth.npy
//   (+ depth_right/<n>_right_depth.npy), disp = 80 / depth. Dense.
std::unique_ptr<StereoDataset> make_tartan_air(const std::string& root);

// Carla HR-VS (root .../HRVS/carla-highres): trainingF/<scene>/im0.png, im1.png, disp0GT.pfm
//   (+ disp1GT.pfm). Dense.
std::unique_ptr<StereoDataset> make_carla_highres(const std::string& root);

// IRS (root .../IRSDataset): <category>/<scene>/l_<n>.png, r_<n>.png, d_<n>.pfm; scenes whose path
//   contains "QAOfficeAndSecurityRoom2_Night" are skipped (the reference's "bad scenes"). Dense.
std::unique_ptr<StereoDataset> make_irs(const std::string& root);

// CREStereo (root .../CreStereo): <subset>/<n>_left.jpg, <n>_right.jpg, GT <n>_left.disp.png
//   (+ <n>_right.disp.png), 16-bit PNG / 32. Dense.
std::unique_ptr<StereoDataset> make_crestereo(const std::string& root);

// InStereo2K (root .../InStereo2K): part*/<scene>/left.png (split Test: test/<scene>/left.png),
//   right.png, GT left_disp.png (+ right_disp.png), 16-bit PNG / 100. Sparse.
std::unique_ptr<StereoDataset> make_instereo2k(const std::string& root, Split split = Split::Train);

// Booster (root .../Booster_Dataset): <train|test>/balanced/<scene>/camera_00/im<k>.png and
//   camera_02/im<k>.png; GT <scene>/disp_00.npy (+ disp_02.npy). Train: every left image with every
//   right image of the scene (the reference's cartesian product over illuminations); Test: pairs
//   zipped in sorted order, no GT. Sparse.
std::unique_ptr<StereoDataset> make_booster(const std::string& root, Split split = Split::Train);

// 3D Ken Burns (root .../3dkenburns): <scene>/<frame>-<v>l-image.png with <frame>-<v>r-image.png
//   (v = b|t), GT <frame>-<v>l-depth.exr (+ r) beside the image or in the sibling folder
//   <scene>-depth/, metadata <scene>/<frame>-meta.json (fltFov). Dense.
std::unique_ptr<StereoDataset> make_3dkenburns(const std::string& root);

// Virtual KITTI 2 (root .../VKITTI2): Scene<k>/<variant>/frames/rgb/Camera_0/rgb_<n>.jpg, right
//   Camera_1/rgb_<n>.jpg, GT frames/depth/Camera_0/depth_<n>.png (+ Camera_1). Dense.
std::unique_ptr<StereoDataset> make_vkitti2(const std::string& root);

// A user dataset (io/config.h CustomDatasetConfig) named `name` (custom:<name>): the samples of
// its list file (in the file's order) or of its globs (sorted, paired by order). Listing errors
// name the list file and line, or the glob and the first unmatched file.
std::unique_ptr<StereoDataset> make_custom_dataset(const std::string& name,
                                                   const CustomDatasetConfig& cfg);

// ---- by name -----------------------------------------------------------------------------------

// Root key and default folder of a dataset name (table above); DatasetError for unknown names.
std::string dataset_root_key(const std::string& name);
std::string default_dataset_folder(const std::string& name);
std::string resolve_dataset_root(const std::string& name, const DataConfig& data);

// Any name of known_train_datasets() or known_eval_datasets(), or custom:<name> of data.custom.
// "middlebury" resolves to
// middlebury_<opts.middlebury_res>; "things" = make_things_test(pass or "final",
// opts.things_subset); MiddEval3 honours opts.evaluation (official scene list, valid).
std::unique_ptr<StereoDataset> make_dataset(const std::string& name, const DataConfig& data,
                                            const DatasetOptions& opts = {});
// make_dataset with evaluation = true, split Train (the evaluation sets are training splits).
std::unique_ptr<StereoDataset> make_eval_dataset(const std::string& name, const DataConfig& data,
                                                 MiddleburyRes middlebury_res = MiddleburyRes::H);

// The reference's fetch_dataset: the concatenation, in order, of each named dataset repeated
// folds[k] times (folds may be a single entry for all). "sceneflow" counts as the reference's
// clean*fold + final*fold. The mix does not copy repeated samples: size() and sample(i) index
// into the parts; each SampleFiles carries its own `sparse` flag and `dataset` name, and load(i)
// delegates to the part. samples() materialises the whole repeated list on first use (memory!).
// Its name() is the names joined by '+', sparse() is true only if every part is sparse.
std::unique_ptr<StereoDataset> make_training_mix(const std::vector<std::string>& names,
                                                 const std::vector<int>& folds,
                                                 const DataConfig& data);

}  // namespace defom::data
