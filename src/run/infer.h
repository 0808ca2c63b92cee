// defom_infer's work: expand the user's pair specification, run the predictor on each pair with
// progress, write the disparity PFM and a colourised PNG for each; with a calibration, rectify
// raw pairs first and write metric depth, point clouds and a left-right confidence.
#pragma once

#include <ostream>
#include <string>
#include <vector>

#include "infer/predictor.h"
#include "io/config.h"

namespace defom::run {

struct StereoPair {
  std::string left, right;
};

// `left`/`right` are two image files, two folders (their images paired in sorted order) or
// two glob patterns (e.g. 'data/*_L.png'). Throws std::invalid_argument naming the problem:
// nothing found, different counts, a missing file.
std::vector<StereoPair> expand_pairs(const std::string& left, const std::string& right);

struct InferOptions {
  std::string out;  // a .pfm path for one pair, else an output folder
  bool write_png = true;
  float max_disp = 0;  // colour range; 0 = the 99th percentile of each prediction
  double scale = 1.0;  // resize both images by this factor first (INTER_AREA when shrinking);
                       // the disparity is then in the resized image's pixels

  // ---- calibrated geometry (geometry/) ----
  // Output paths below are used as given for one pair; for several pairs each frame's outputs
  // get the left image's stem as a prefix of the file name (dir/depth.pfm ->
  // dir/<stem>_depth.pfm).
  // The camera: section (io/config.h CameraConfig: calib, rectify_alpha, confidence, lr_tau,
  // min/max depth, min_confidence), which defom_infer's flags set: one source for both.
  CameraConfig camera;
  std::string save_rectified;      // folder for the rectified pair and rectified.json
  bool raw_frame = false;          // also write the depth mapped back onto the raw left image
  std::vector<std::string> depth;  // .pfm (metres, inf invalid) and/or .png (16-bit mm, 0 invalid);
                                   // each also writes <name>_color.png (colourised, legend)
  std::string cloud;               // .ply (binary little-endian, metres)
  std::string cloud_preview;       // top-down splat .png of the cloud
};

struct InferResult {
  std::string pfm, png;
  std::vector<std::string> extra;  // depth, cloud, confidence, rectified images
  double seconds = 0;              // model time (both forwards with the confidence)
  double lr_seconds = 0;           // of which the second forward of the left-right check
};

// Runs every pair; prints one progress line per pair to `log`. Returns the outputs written.
std::vector<InferResult> run_inference(const infer::Predictor& predictor,
                                       const std::vector<StereoPair>& pairs,
                                       const InferOptions& opts, std::ostream& log);

}  // namespace defom::run
