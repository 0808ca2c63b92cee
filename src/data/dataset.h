// Stereo datasets: each reader lists its samples once (sorted, deterministic) and decodes one
// sample on demand. Torch-free: samples are OpenCV matrices; the loader batches them into tensors.
#pragma once

#include <memory>
#include <opencv2/core.hpp>
#include <stdexcept>
#include <string>
#include <vector>

#include "geometry/calib.h"

namespace defom::data {

// A dataset problem found while listing or decoding (message names the dataset and the path).
class DatasetError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// How a ground-truth file encodes disparity (REFERENCE.md "Ground-truth formats").
enum class DispEncoding {
  None,                // no ground truth (test splits)
  Pfm,                 // Scene Flow, Middlebury, ETH3D, Carla HR-VS, IRS; inf = invalid
  Png16Kitti,          // 16-bit / 256, 0 invalid
  Png16InStereo,       // 16-bit / 100
  Png16CREStereo,      // 16-bit / 32
  Png8,                // Middlebury 2005/2006: value itself, 0 invalid
  SintelRgb,           // d = R*4 + G/2^6 + B/2^14
  VKitti2Depth,        // depth cm in 16-bit PNG, disp = 0.532725*725.0087/(depth/100)
  FallingThingsDepth,  // 16-bit depth, disp = fx*6*100/depth (fx from _camera_settings.json)
  TartanAirNpy,        // depth .npy, disp = 80/depth
  BoosterNpy,          // disparity .npy
  KenBurnsExr,         // EXR depth + metadata (baseline, focal)
  Exr,                 // custom sets: EXR disparity (first channel), as PFM for validity
  Depth,               // custom sets: depth map (.png 16-bit, .npy, .pfm, .exr by extension),
                       // disp = SampleFiles::depth_to_disp / value - depth_doffs
};

// One sample's files, as listed.
struct SampleFiles {
  std::string left, right;
  std::string disp;        // left-view ground truth (empty if none)
  std::string disp_right;  // right-view ground truth, when the dataset has it (enables L/R swap)
  std::string calib;  // the sample's calibration file where the dataset ships one (Middlebury /
                      // ETH3D calib.txt, KITTI calib_cam_to_cam / calib), or a custom set's
                      // calib; read by the camera's parser (geometry/calib.h) in load_sample
  std::string mask;   // extra mask file where the dataset gives one (e.g. Middlebury mask0nocc.png,
                      // Sintel occlusions), empty otherwise
  DispEncoding encoding = DispEncoding::None;
  // Added by the readers (datasets.h):
  std::string meta;     // metadata the decoder needs: Falling Things _camera_settings.json (fx),
                        // 3D Ken Burns <frame>-meta.json (fltFov); empty otherwise
  std::string dataset;  // name of the dataset that listed the sample (error messages, mixes)
  bool sparse = false;  // the listing dataset's sparse() (selects the augmentor per sample)
  bool valid_nocc_only = false;  // valid also requires mask == 255 (MiddEval3 training, as the
                                 // reference's readDispMiddlebury; evaluation listings keep it off)
  bool valid_mask_nonzero = false;  // custom sets, mask_use valid: valid also requires mask != 0
                                    // (the mask is then not kept in StereoSample::mask)
  double depth_to_disp = 0.0;       // DispEncoding::Depth: fx * baseline * depth_scale
  double depth_doffs = 0.0;         // and cx1 - cx0 (a calibration's; Middlebury's doffs)
};

// One decoded sample. Images are CV_32FC3 RGB 0..255; disparities CV_32FC1, positive, in pixels.
// Invalid pixels keep what the decoding gives (inf/NaN from PFM or 1/0 depth, 0 from PNG), as
// in the reference: always combine disp with valid.
struct StereoSample {
  cv::Mat left, right;
  cv::Mat disp;        // empty when the dataset has no ground truth
  cv::Mat valid;       // CV_32FC1 0/1, same size as disp
  cv::Mat disp_right;  // empty unless SampleFiles::disp_right is set
  cv::Mat mask;        // the raw extra mask (CV_32FC1 of the file's values), empty if none
  // The rectified rig of SampleFiles::calib (fx, cx0, cx1, baseline: depth = fx * B / (d +
  // doffs)); fx == 0 when the sample has no calibration file.
  geom::RectifiedIntrinsics rig;
  bool has_rig() const { return rig.fx > 0; }
  SampleFiles files;
};

class StereoDataset {
 public:
  virtual ~StereoDataset() = default;
  virtual std::string name() const = 0;
  // Sparse ground truth (KITTI, Middlebury, ETH3D, InStereo2K, Booster) selects the sparse
  // augmentor.
  virtual bool sparse() const = 0;
  virtual const std::vector<SampleFiles>& samples() const = 0;
  // Number of samples and sample i. Virtual so that a repeated mix (datasets.h
  // make_training_mix) need not materialise its folds: prefer these over samples().
  virtual size_t size() const { return samples().size(); }
  virtual const SampleFiles& sample(size_t i) const { return samples().at(i); }
  // Decodes sample i; throws DatasetError naming the file on any problem. The default decodes
  // sample(i) with data::load_sample (datasets.h).
  virtual StereoSample load(size_t i) const;
};

}  // namespace defom::data
