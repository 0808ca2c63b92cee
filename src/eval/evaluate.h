// Evaluation of a predictor on a dataset under a protocol: the one path used by defom_eval and
// by training validation. Prints a line per image and the reference's summary line.
// Also: benchmark submission files for a test split (no ground truth), and the timing of one
// forward on a synthetic input (the paper's "time for a 960x540 input").
//
// Runtimes (per image, in the JSON, the FPS part of the summary lines and the submission time
// files) are measured around the model only: Predictor::predict on tensors that are already
// built, i.e. padding to 32, the forward and the unpadding; image decoding, the cv::Mat <->
// tensor conversions, metrics and file writing are outside the timed span.
#pragma once

#include <functional>
#include <nlohmann/json.hpp>
#include <optional>
#include <ostream>
#include <string>
#include <vector>

#include "data/dataset.h"
#include "eval/metrics.h"
#include "infer/predictor.h"

namespace defom::eval {

// Evaluation split over the ranks of a distributed run (validation during training): this
// process evaluates the samples i with i % count == rank, the per-image results are exchanged
// with all_reduce_sum (an elementwise sum over the ranks, in place: every rank fills only its
// own images' slots, so each value arrives unchanged) and accumulated in index order. Every rank
// then returns exactly what one process evaluating every sample returns (runtimes excepted: each
// image is timed where it ran). `progress` is called after each of this rank's images.
struct Shard {
  int rank = 0;
  int count = 1;
  std::function<void()> progress;
  std::function<void(std::vector<double>&)> all_reduce_sum;
};

struct EvaluateOptions {
  std::ostream* log = nullptr;  // per-image and summary lines; nullptr = silent
  bool per_image_lines = true;
  std::string save_dir;              // colourised disparity, error map and PFM per image when set
  bool indetail = false;             // Middlebury regions: occluded, non-occluded, textureless
  OnError on_error = OnError::stop;  // skip: report a bad sample and continue
  int64_t limit = -1;                // evaluate only the first N samples (-1: all)
  Shard shard;                       // count > 1: this rank's share only (see Shard)
  // Left-right consistency confidence (geometry/confidence.h): a second forward per image on the
  // mirrored, swapped pair; its sparsification curve over all valid pixels of the dataset.
  bool confidence = false;
  double lr_tau = 1.0;
};

// The sparsification of the left-right confidence, pooled over the valid pixels of all images:
// EPE of the most confident fraction f of the pixels for f in `fractions`, beside the oracle
// (pixels ordered by their true error) and a random ordering (expected: the mean EPE at every
// fraction); areas by the trapezoid rule over the fractions.
struct ConfidenceSummary {
  std::vector<double> fractions, curve, oracle;
  double area = 0, oracle_area = 0, random_area = 0;
  double consistent = 0;  // fraction of valid pixels passing the check (|dL - dR| <= tau)
  double lr_seconds = 0;  // mean time of the second forward per image
  double tau = 1.0;
  size_t pixels = 0;
  nlohmann::json to_json() const;
  std::string line() const;  // one log line: the curve and the three areas
};

struct EvaluateResult {
  Accumulator accumulator;
  int errors = 0;  // samples that could not be evaluated (on_error skip)
  std::optional<ConfidenceSummary> confidence;  // with EvaluateOptions::confidence
  explicit EvaluateResult(Protocol p) : accumulator(std::move(p)) {}
};

// Markdown table of the confidence summaries (one row per dataset).
std::string confidence_markdown_table(const std::vector<std::string>& names,
                                      const std::vector<ConfidenceSummary>& summaries);

// Files written with save_dir, per sample i: <save_dir>/<sample_stem>_disp.pfm (the prediction),
// _disp.png (colourised, the GT's 99th percentile as range) and _error.png (KITTI devkit colours);
// for samples with a calibration file (StereoSample::rig) also _depth.pfm (metres, inf invalid)
// and _depth.png (colourised with a legend).
EvaluateResult evaluate_dataset(const infer::Predictor& predictor,
                                const data::StereoDataset& dataset, const Protocol& protocol,
                                const EvaluateOptions& opts);

// "<index>_<stem>": the scene folder for <scene>/im0.png layouts (Middlebury, ETH3D), else the
// left image's file stem (KITTI "000000_10", Scene Flow "0006"); index is the sample's index.
std::string sample_stem(const data::SampleFiles& files, size_t index);

// Middlebury/ETH3D regions from the raw mask0nocc.png values (CV_32FC1): "occ" (== 128) and
// "noc" (== 255), plus "textureless" (textureless_mask of the RGB left image at `res`) when
// `textureless`; other protocols with a mask: "noc" (mask >= 0.5). Empty mask: no regions.
std::vector<NamedMask> evaluation_regions(const data::StereoSample& sample,
                                          const Protocol& protocol, bool textureless);

// ---- submissions -------------------------------------------------------------------------

// The benchmark file format of an evaluation dataset name: "kitti" (kitti12, kitti15),
// "middlebury" (middlebury, middlebury_F/H/Q), "eth3d"; std::invalid_argument for anything
// else (things has no benchmark server).
std::string submission_format(const std::string& dataset_name);

struct SubmissionOptions {
  std::ostream* log = nullptr;            // one progress line per image; nullptr = silent
  std::string out_dir;                    // the submission root (formats in submission.h)
  std::string format;                     // kitti | middlebury | eth3d
  std::string method = "DEFOM";           // Middlebury: disp0<METHOD>.pfm, time<METHOD>.txt
  std::string middlebury_split = "test";  // "test" or "training" (folder <split><res>)
  char middlebury_res = 'H';
  std::string display_name;          // in progress lines, e.g. "KITTI2015 test"
  OnError on_error = OnError::stop;  // skip: report a bad sample and continue
  int64_t limit = -1;
  // Untimed forwards on the first sample before the timed ones, so that one-off start-up costs
  // (allocations, thread pools) do not end up in the first image's runtime.
  int warmup = 1;
};

struct SubmissionImage {
  std::string left;                // the input left image
  std::string name;                // KITTI image name / Middlebury or ETH3D scene
  std::vector<std::string> files;  // written
  double runtime_s = 0.0;          // model only
};

struct SubmissionResult {
  std::vector<SubmissionImage> images;
  int errors = 0;
  nlohmann::json to_json() const;
};

// Runs the predictor on every sample (ground truth, if any, is ignored) and writes the
// benchmark files: KITTI <out>/disp_0/<name>.png (name = left file stem), Middlebury
// <out>/<split><res>/<scene>/disp0<METHOD>.pfm + time<METHOD>.txt, ETH3D
// <out>/low_res_two_view/<scene>.pfm + <scene>.txt ("runtime <s>"); scene = the left image's
// folder name.
SubmissionResult write_submission_dataset(const infer::Predictor& predictor,
                                          const data::StereoDataset& dataset,
                                          const SubmissionOptions& opts);

// ---- timing ------------------------------------------------------------------------------

// Seconds of one Predictor::predict (the predictor's iterations) on a synthetic h x w pair
// (a fixed 0..255 pattern, the right image a 4-pixel shift of the left), after
// `warmup` untimed forwards on the same input.
double time_synthetic_forward(const infer::Predictor& predictor, int64_t h = 540, int64_t w = 960,
                              int warmup = 1);

}  // namespace defom::eval
