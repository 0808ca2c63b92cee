#include "eval/evaluate.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <iomanip>
#include <sstream>
#include <stdexcept>

#include "eval/submission.h"
#include "geometry/confidence.h"
#include "geometry/depth.h"
#include "io/dataset_registry.h"
#include "io/formats.h"
#include "viz/visualize.h"

namespace defom::eval {

namespace fs = std::filesystem;

namespace {

using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

// The scene folder of a <scene>/im0.png layout.
std::string scene_of(const data::SampleFiles& f) {
  return fs::path(f.left).parent_path().filename().string();
}

// Model-only timing: the tensors are built before the clock starts.
cv::Mat predict_timed(const infer::Predictor& predictor, const data::StereoSample& s,
                      const std::string& name, double* seconds) {
  if (s.left.empty() || s.right.empty()) throw std::invalid_argument(name + ": empty image");
  if (s.left.size() != s.right.size()) {
    throw std::invalid_argument(name + ": left image is " + std::to_string(s.left.cols) + "x" +
                                std::to_string(s.left.rows) + " but right image is " +
                                std::to_string(s.right.cols) + "x" + std::to_string(s.right.rows) +
                                " (a rectified pair has equal sizes)");
  }
  const torch::Tensor left = infer::image_to_tensor(s.left),
                      right = infer::image_to_tensor(s.right);
  torch::Tensor out;
  try {
    const auto t0 = Clock::now();
    out = predictor.predict(left, right);
    *seconds = seconds_since(t0);
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(name + ": " + e.what());
  }
  return infer::tensor_to_mat(out);
}

}  // namespace

std::string sample_stem(const data::SampleFiles& f, size_t index) {
  fs::path p(f.left);
  std::string stem = p.stem().string();
  if (stem == "im0" || stem == "view1") stem = p.parent_path().filename().string();
  return std::to_string(index) + "_" + stem;
}

std::vector<NamedMask> evaluation_regions(const data::StereoSample& s, const Protocol& protocol,
                                          bool textureless) {
  std::vector<NamedMask> regions;
  if (s.mask.empty()) return regions;
  if (protocol.name == "middlebury" || protocol.name == "eth3d") {
    // mask0nocc.png: 255 non-occluded, 128 occluded, 0 no ground truth (REFERENCE.md). The
    // order occ, noc, textureless is the reference's validate_middlebury_indetail order.
    const MiddleburyRegions r = middlebury_regions(s.mask);
    regions.push_back({"occ", r.occ});
    regions.push_back({"noc", r.noc});
    if (textureless && protocol.name == "middlebury") {
      // The reference computes the SSIM test per channel of the RGB image.
      regions.push_back({"textureless", textureless_mask(s.left, protocol.display_name.back())});
    }
  } else {
    regions.push_back({"noc", s.mask >= 0.5f});
  }
  return regions;
}

namespace {

// ---- sharded evaluation: per-image results as a fixed-size record of doubles ------------------
//
// Every field is an integer count below 2^53 or a double copied as is, so a sum in which the
// other ranks contribute zeros returns it bit for bit (-0.0 aside, which no field holds).

// The region names evaluation_regions gives ("all" first).
const std::vector<std::string>& region_vocabulary() {
  static const std::vector<std::string> names = {"all", "occ", "noc", "textureless"};
  return names;
}
constexpr size_t kRegionSlots = 4;  // all + up to three regions
constexpr size_t kImageHeader = 4;  // present, failed, runtime, region count
// The record's size follows the protocol's number of Bad-N thresholds (nb): used, name, status,
// pixels, nonfinite; the sums; has values, the values, has quantiles, them.
size_t region_doubles(size_t nb) {
  return 5 + nb + 3 + 2 + 1 + 1 + nb + 3 + 1 + kQuantilePercents.size();
}
size_t image_doubles(size_t nb) { return kImageHeader + kRegionSlots * region_doubles(nb); }

void encode_region(const std::string& name, const RegionResult& r, double* out) {
  const auto& names = region_vocabulary();
  const auto it = std::find(names.begin(), names.end(), name);
  if (it == names.end())
    throw std::logic_error("sharded evaluation: unknown region '" + name + "'");
  size_t k = 0;
  out[k++] = 1.0;  // slot used
  out[k++] = static_cast<double>(it - names.begin());
  out[k++] = static_cast<double>(r.status);
  out[k++] = static_cast<double>(r.pixels);
  out[k++] = static_cast<double>(r.nonfinite_predictions);
  for (const auto c : r.sums.bad_counts) out[k++] = static_cast<double>(c);
  out[k++] = static_cast<double>(r.sums.count);
  out[k++] = static_cast<double>(r.sums.d1_count);
  out[k++] = static_cast<double>(r.sums.protocol_bad_count);
  out[k++] = r.sums.sum_err;
  out[k++] = r.sums.sum_sq_err;
  out[k++] = r.values ? 1.0 : 0.0;
  if (r.values) {
    const MetricValues& v = *r.values;
    out[k++] = v.epe;
    for (const double b : v.bad) out[k++] = b;
    out[k++] = v.rms;
    out[k++] = v.d1;
    out[k++] = v.bad_protocol;
    out[k++] = v.quantiles ? 1.0 : 0.0;
    if (v.quantiles)
      for (const double q : *v.quantiles) out[k++] = q;
  }
}

std::pair<std::string, RegionResult> decode_region(const double* in,
                                                   const std::vector<double>& thresholds) {
  size_t k = 1;
  const std::string name = region_vocabulary().at(static_cast<size_t>(in[k++]));
  RegionResult r;
  r.sums = ErrorSums(thresholds);
  r.status = static_cast<RegionStatus>(static_cast<int>(in[k++]));
  r.pixels = static_cast<std::int64_t>(in[k++]);
  r.nonfinite_predictions = static_cast<std::int64_t>(in[k++]);
  for (auto& c : r.sums.bad_counts) c = static_cast<std::int64_t>(in[k++]);
  r.sums.count = static_cast<std::int64_t>(in[k++]);
  r.sums.d1_count = static_cast<std::int64_t>(in[k++]);
  r.sums.protocol_bad_count = static_cast<std::int64_t>(in[k++]);
  r.sums.sum_err = in[k++];
  r.sums.sum_sq_err = in[k++];
  if (in[k++] != 0.0) {
    MetricValues v;
    v.epe = in[k++];
    v.bad_thresholds = thresholds;
    v.bad.resize(thresholds.size());
    for (double& b : v.bad) b = in[k++];
    v.rms = in[k++];
    v.d1 = in[k++];
    v.bad_protocol = in[k++];
    if (in[k++] != 0.0) {
      std::array<double, kQuantilePercents.size()> q{};
      for (double& x : q) x = in[k++];
      v.quantiles = q;
    }
    r.values = v;
  }
  return {name, r};
}

}  // namespace

nlohmann::json ConfidenceSummary::to_json() const {
  return {{"method", "left-right consistency, exp(-|dL(x) - dR(x - dL(x))|)"},
          {"lr_tau", tau},
          {"pixels", pixels},
          {"consistent_fraction", consistent},
          {"fractions", fractions},
          {"sparsification_epe", curve},
          {"oracle_epe", oracle},
          {"area", area},
          {"oracle_area", oracle_area},
          {"random_area", random_area},
          {"lr_seconds_per_image", lr_seconds}};
}

std::string ConfidenceSummary::line() const {
  std::ostringstream o;
  o << std::fixed << std::setprecision(3) << "confidence (left-right, tau " << tau
    << " px): EPE of the most confident";
  for (size_t i = 0; i < fractions.size(); ++i)
    o << " " << std::lround(100 * fractions[i]) << "%: " << curve[i];
  o << " | area " << area << ", oracle " << oracle_area << ", random " << random_area << "; "
    << std::setprecision(1) << 100 * consistent << "% consistent; second forward "
    << std::setprecision(3) << lr_seconds << " s per image";
  return o.str();
}

std::string confidence_markdown_table(const std::vector<std::string>& names,
                                      const std::vector<ConfidenceSummary>& summaries) {
  std::ostringstream o;
  o << "| dataset | confidence area | oracle area | random area | consistent % |";
  const auto& f = summaries.empty() ? std::vector<double>{} : summaries[0].fractions;
  for (double x : f) o << " EPE@" << std::lround(100 * x) << "% |";
  o << "\n|---|---|---|---|---|";
  for (size_t i = 0; i < f.size(); ++i) o << "---|";
  o << "\n";
  for (size_t k = 0; k < summaries.size(); ++k) {
    const auto& s = summaries[k];
    o << std::fixed << std::setprecision(3) << "| " << names[k] << " | " << s.area << " | "
      << s.oracle_area << " | " << s.random_area << " | " << std::setprecision(2)
      << 100 * s.consistent << " |";
    for (double c : s.curve) o << " " << std::setprecision(3) << c << " |";
    o << "\n";
  }
  return o.str();
}

EvaluateResult evaluate_dataset(const infer::Predictor& predictor,
                                const data::StereoDataset& dataset, const Protocol& protocol,
                                const EvaluateOptions& opts) {
  EvaluateResult result(protocol);
  const size_t n = opts.limit >= 0
                       ? std::min<size_t>(dataset.size(), static_cast<size_t>(opts.limit))
                       : dataset.size();
  const Shard& shard = opts.shard;
  const bool sharded = shard.count > 1;
  if (sharded && (shard.rank < 0 || shard.rank >= shard.count || !shard.all_reduce_sum))
    throw std::invalid_argument("evaluate_dataset: invalid shard (rank " +
                                std::to_string(shard.rank) + " of " + std::to_string(shard.count) +
                                ", all-reduce given: " + (shard.all_reduce_sum ? "yes" : "no") +
                                ")");
  // Sharded: this rank's images go into their slots of `records`; the others stay zero.
  const size_t image_len = image_doubles(protocol.bad_thresholds.size());
  const size_t region_len = region_doubles(protocol.bad_thresholds.size());
  std::vector<double> records(sharded ? n * image_len : 0, 0.0);
  if (!opts.save_dir.empty()) fs::create_directories(opts.save_dir);
  std::vector<float> conf_err, conf_val;  // pooled valid pixels (with opts.confidence)
  size_t conf_ok = 0;
  double lr_total = 0;
  int lr_images = 0;
  if (sharded && opts.confidence)
    throw std::invalid_argument("evaluate_dataset: the confidence check runs in one process only");
  const size_t first = sharded ? static_cast<size_t>(shard.rank) : 0;
  const size_t stride = sharded ? static_cast<size_t>(shard.count) : 1;
  for (size_t i = first; i < n; i += stride) {
    const auto& files = dataset.sample(i);
    try {
      auto s = dataset.load(i);
      if (s.disp.empty())
        throw data::DatasetError(files.left + ": no ground truth to evaluate against");
      double secs = 0.0;
      const cv::Mat pred = predict_timed(predictor, s, files.left, &secs);
      const auto regions = evaluation_regions(s, protocol, opts.indetail);
      auto m = evaluate_image(pred, s.disp, s.valid, protocol, regions, files.left);
      if (sharded) {
        if (m.regions.size() + 1 > kRegionSlots)
          throw std::logic_error("sharded evaluation: too many regions");
        double* rec = &records[i * image_len];
        rec[0] = 1.0;
        rec[2] = secs;
        rec[3] = static_cast<double>(m.regions.size());
        encode_region("all", m.all, rec + kImageHeader);
        for (size_t k = 0; k < m.regions.size(); ++k)
          encode_region(m.regions[k].first, m.regions[k].second,
                        rec + kImageHeader + (k + 1) * region_len);
      } else {
        result.accumulator.add(m, secs);
      }
      if (opts.confidence) {
        data::StereoSample mirrored;
        geom::mirror_swap(s.left, s.right, mirrored.left, mirrored.right);
        double lr_secs = 0;
        const cv::Mat dr = geom::right_disparity_from_mirrored(
            predict_timed(predictor, mirrored, files.right, &lr_secs));
        lr_total += lr_secs, ++lr_images;
        const auto lr = geom::lr_consistency(pred, dr, opts.lr_tau);
        const cv::Mat valid = valid_mask(s.disp, s.valid, protocol);
        for (int y = 0; y < pred.rows; ++y) {
          for (int x = 0; x < pred.cols; ++x) {
            const float e = std::abs(pred.at<float>(y, x) - s.disp.at<float>(y, x));
            if (!valid.at<uint8_t>(y, x) || !std::isfinite(e)) continue;
            conf_err.push_back(e);
            conf_val.push_back(lr.confidence.at<float>(y, x));
            conf_ok += lr.occlusion.at<uint8_t>(y, x) == 0;
          }
        }
      }
      if (opts.log && opts.per_image_lines) {
        auto& log = *opts.log;
        log << protocol.display_name << " " << (i + 1) << "/" << n << " " << files.left << ": ";
        if (m.all.ok()) {
          const auto& v = *m.all.values;
          // "Bad3", "Bad0.5": the threshold as written, not in the fixed format of the numbers.
          log << std::fixed << std::setprecision(4) << "EPE " << v.epe << ", Bad"
              << std::defaultfloat << protocol.bad_threshold << std::fixed << " "
              << std::setprecision(2) << 100.0 * v.bad_protocol << "%";
        } else {
          log << status_name(m.all.status);
        }
        log << std::setprecision(3) << ", " << secs << " s\n" << std::flush;
      }
      if (!opts.save_dir.empty()) {
        const auto stem = (fs::path(opts.save_dir) / sample_stem(files, i)).string();
        cv::Mat valid = valid_mask(s.disp, s.valid, protocol);
        const float max_disp = viz::auto_max_disparity(s.disp, valid);
        io::write_pfm(stem + "_disp.pfm", pred);
        viz::write_disparity_png_color(stem + "_disp.png", pred, max_disp);
        viz::ErrorMapOptions eo;
        eo.abs_thresh = protocol.bad_threshold;
        eo.rel_thresh = protocol.name == "kitti" ? 0.05 : 0.0;
        viz::write_error_png(stem + "_error.png", pred, s.disp, valid, {}, eo);
        if (s.has_rig()) {
          // The sample's own calibration file (Middlebury/ETH3D calib.txt, KITTI calib): the
          // prediction as metric depth, Z = fx * B / (d + doffs).
          const cv::Mat depth = geom::depth_from_disparity(pred, s.rig);
          io::write_pfm(stem + "_depth.pfm", depth);
          viz::write_depth_png_color(stem + "_depth.png", depth);
        }
      }
    } catch (const std::exception& e) {
      if (opts.on_error == OnError::stop) throw;
      if (sharded) {
        records[i * image_len] = 0.0;
        records[i * image_len + 1] = 1.0;
      } else {
        ++result.errors;
      }
      if (opts.log) *opts.log << "error: " << files.left << ": " << e.what() << " (skipped)\n";
    }
    if (shard.progress) shard.progress();
  }
  if (sharded) {
    shard.all_reduce_sum(records);
    if (records.size() != n * image_len)
      throw std::logic_error("sharded evaluation: the all-reduce changed the record size");
    for (size_t i = 0; i < n; ++i) {
      const double* rec = &records[i * image_len];
      if (rec[1] != 0.0) ++result.errors;
      if (rec[0] == 0.0) continue;
      ImageMetrics m;
      m.name = dataset.sample(i).left;
      m.all = decode_region(rec + kImageHeader, protocol.bad_thresholds).second;
      const size_t regions = static_cast<size_t>(rec[3]);
      for (size_t k = 0; k < regions && k + 1 < kRegionSlots; ++k)
        m.regions.push_back(
            decode_region(rec + kImageHeader + (k + 1) * region_len, protocol.bad_thresholds));
      result.accumulator.add(m, rec[2]);
    }
  }
  if (opts.log) *opts.log << result.accumulator.summary().summary_line() << "\n" << std::flush;
  if (opts.confidence && !conf_err.empty()) {
    ConfidenceSummary c;
    const cv::Mat e(1, static_cast<int>(conf_err.size()), CV_32FC1, conf_err.data());
    const cv::Mat k(1, static_cast<int>(conf_val.size()), CV_32FC1, conf_val.data());
    c.fractions = geom::default_fractions();
    c.curve = geom::sparsification_curve(e, k, {}, c.fractions);
    c.oracle = geom::sparsification_oracle(e, {}, c.fractions);
    c.area = geom::sparsification_area(c.curve, c.fractions);
    c.oracle_area = geom::sparsification_area(c.oracle, c.fractions);
    // A random order's expected EPE is the mean at every fraction.
    c.random_area = geom::sparsification_area(
        std::vector<double>(c.fractions.size(), c.curve.back()), c.fractions);
    c.pixels = conf_err.size();
    c.consistent = static_cast<double>(conf_ok) / static_cast<double>(conf_err.size());
    c.lr_seconds = lr_images ? lr_total / lr_images : 0;
    c.tau = opts.lr_tau;
    if (opts.log) *opts.log << c.line() << "\n" << std::flush;
    result.confidence = c;
  }
  return result;
}

// ---- submissions -------------------------------------------------------------------------

std::string submission_format(const std::string& name) {
  const DatasetInfo* d = find_dataset(name);
  if (d && *d->submission) return d->submission;
  std::string expected;
  for (const DatasetInfo& row : dataset_registry())
    if (*row.submission) expected += (expected.empty() ? "" : ", ") + std::string(row.name);
  throw std::invalid_argument("no benchmark submission format for dataset \"" + name +
                              "\" (expected " + expected + ")");
}

nlohmann::json SubmissionResult::to_json() const {
  nlohmann::json j;
  nlohmann::json arr = nlohmann::json::array();
  double total = 0.0;
  for (const auto& im : images) {
    arr.push_back(
        {{"left", im.left}, {"name", im.name}, {"files", im.files}, {"runtime_s", im.runtime_s}});
    total += im.runtime_s;
  }
  j["images"] = images.size();
  j["errors"] = errors;
  j["mean_runtime_s"] =
      images.empty() ? nlohmann::json(nullptr) : nlohmann::json(total / images.size());
  j["per_image"] = std::move(arr);
  return j;
}

SubmissionResult write_submission_dataset(const infer::Predictor& predictor,
                                          const data::StereoDataset& dataset,
                                          const SubmissionOptions& opts) {
  if (opts.out_dir.empty()) throw std::invalid_argument("submission: no output folder given");
  if (opts.format != "kitti" && opts.format != "middlebury" && opts.format != "eth3d") {
    throw std::invalid_argument("submission: unknown format \"" + opts.format +
                                "\" (expected kitti, middlebury or eth3d)");
  }
  SubmissionResult result;
  const size_t n = opts.limit >= 0
                       ? std::min<size_t>(dataset.size(), static_cast<size_t>(opts.limit))
                       : dataset.size();
  const std::string what = opts.display_name.empty() ? dataset.name() : opts.display_name;
  for (size_t i = 0; i < n; ++i) {
    const auto& files = dataset.sample(i);
    try {
      const auto s = dataset.load(i);
      SubmissionImage im;
      im.left = files.left;
      if (i == 0) {
        for (int w = 0; w < opts.warmup; ++w)
          predict_timed(predictor, s, files.left, &im.runtime_s);
      }
      const cv::Mat pred = predict_timed(predictor, s, files.left, &im.runtime_s);
      if (opts.format == "kitti") {
        im.name = fs::path(files.left).stem().string();
        write_kitti_submission(opts.out_dir, im.name, pred);
        im.files.push_back(kitti_submission_path(opts.out_dir, im.name));
      } else if (opts.format == "middlebury") {
        im.name = scene_of(files);
        write_middlebury_submission(opts.out_dir, opts.middlebury_split, opts.middlebury_res,
                                    im.name, opts.method, pred, im.runtime_s);
        const auto p = middlebury_submission_paths(opts.out_dir, opts.middlebury_split,
                                                   opts.middlebury_res, im.name, opts.method);
        im.files = {p.disparity, p.time};
      } else {
        im.name = scene_of(files);
        write_eth3d_submission(opts.out_dir, im.name, pred, im.runtime_s);
        const auto p = eth3d_submission_paths(opts.out_dir, im.name);
        im.files = {p.disparity, p.time};
      }
      if (opts.log) {
        *opts.log << what << " " << (i + 1) << "/" << n << " " << files.left << ": " << std::fixed
                  << std::setprecision(3) << im.runtime_s << " s -> " << im.files.front() << "\n"
                  << std::flush;
      }
      result.images.push_back(std::move(im));
    } catch (const std::exception& e) {
      if (opts.on_error == OnError::stop) throw;
      ++result.errors;
      if (opts.log) *opts.log << "error: " << files.left << ": " << e.what() << " (skipped)\n";
    }
  }
  return result;
}

// ---- timing ------------------------------------------------------------------------------

double time_synthetic_forward(const infer::Predictor& predictor, int64_t h, int64_t w, int warmup) {
  if (h <= 0 || w <= 0) throw std::invalid_argument("timing: the input size must be positive");
  torch::Tensor left, right;
  {
    torch::NoGradGuard no_grad;
    const auto opts = torch::TensorOptions().dtype(torch::kInt64);
    const auto yy = torch::arange(h, opts).view({1, 1, h, 1});
    const auto xx = torch::arange(w, opts).view({1, 1, 1, w});
    const auto cc = torch::arange(3, opts).view({1, 3, 1, 1});
    left = torch::remainder(xx * 37 + yy * 101 + cc * 59 + (xx * yy) % 7 * 13, 256)
               .to(torch::kFloat32)
               .contiguous();
    right = torch::roll(left, {-4}, {3}).contiguous();
  }
  for (int i = 0; i < warmup; ++i) predictor.predict(left, right);
  const auto t0 = Clock::now();
  predictor.predict(left, right);
  return seconds_since(t0);
}

}  // namespace defom::eval
