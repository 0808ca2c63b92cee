#include "eval/dav2_affine.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <iomanip>
#include <sstream>
#include <stdexcept>

#include "data/datasets.h"
#include "eval/evaluate.h"
#include "infer/predictor.h"
#include "io/checkpoint.h"
#include "io/formats.h"
#include "models/fill.h"
#include "models/runtime.h"
#include "models/weights.h"
#include "util/atomic_file.h"
#include "util/clock.h"
#include "util/cv_maps.h"

namespace defom::eval {

namespace fs = std::filesystem;

namespace {

std::string fmt(const std::optional<double>& v, int precision) {
  if (!v) return "n/a";
  std::ostringstream o;
  o << std::fixed << std::setprecision(precision) << *v;
  return o.str();
}

nlohmann::json opt_json(const std::optional<double>& v) {
  return v ? nlohmann::json(*v) : nlohmann::json(nullptr);
}

}  // namespace

// ---- the math ----------------------------------------------------------------------------

std::optional<AffineFit> fit_scale_shift(const cv::Mat& x_in, const cv::Mat& gt_in,
                                         const cv::Mat& mask_in) {
  const cv::Mat x = util::as_float_map(x_in, "fit_scale_shift: x");
  const cv::Mat gt = util::as_float_map(gt_in, "fit_scale_shift: gt");
  if (x.size() != gt.size()) throw std::invalid_argument("fit_scale_shift: sizes differ");
  cv::Mat m = util::as_binary_mask(mask_in, gt.size(), "fit_scale_shift: mask");
  if (m.empty()) m = cv::Mat(gt.size(), CV_8UC1, cv::Scalar(1));
  // Two passes (means, then centred sums) in double for accuracy.
  std::int64_t n = 0;
  double sx = 0.0, sg = 0.0;
  for (int r = 0; r < gt.rows; ++r) {
    const float* px = x.ptr<float>(r);
    const float* pg = gt.ptr<float>(r);
    const uchar* pm = m.ptr<uchar>(r);
    for (int c = 0; c < gt.cols; ++c) {
      if (!pm[c] || !std::isfinite(px[c]) || !std::isfinite(pg[c])) continue;
      ++n;
      sx += px[c];
      sg += pg[c];
    }
  }
  if (n == 0) return std::nullopt;
  const double mx = sx / static_cast<double>(n), mg = sg / static_cast<double>(n);
  double sxx = 0.0, sxg = 0.0;
  for (int r = 0; r < gt.rows; ++r) {
    const float* px = x.ptr<float>(r);
    const float* pg = gt.ptr<float>(r);
    const uchar* pm = m.ptr<uchar>(r);
    for (int c = 0; c < gt.cols; ++c) {
      if (!pm[c] || !std::isfinite(px[c]) || !std::isfinite(pg[c])) continue;
      const double dx = px[c] - mx;
      sxx += dx * dx;
      sxg += dx * (pg[c] - mg);
    }
  }
  AffineFit fit;
  fit.pixels = n;
  if (sxx > 0.0) {
    fit.scale = sxg / sxx;
  } else {
    fit.scale = 0.0;
    fit.degenerate = true;
  }
  fit.shift = mg - fit.scale * mx;
  return fit;
}

Dav2ImageResult evaluate_dav2_image(const cv::Mat& idepth_in, const cv::Mat& gt_in,
                                    const cv::Mat& valid, const Protocol& protocol,
                                    const std::string& name, cv::Mat* aligned) {
  const cv::Mat idepth = util::as_float_map(idepth_in, "evaluate_dav2_image: depth");
  const cv::Mat gt = util::as_float_map(gt_in, "evaluate_dav2_image: gt");
  if (idepth.size() != gt.size()) {
    throw std::invalid_argument(name + ": depth is " + std::to_string(idepth.cols) + "x" +
                                std::to_string(idepth.rows) + " but ground truth is " +
                                std::to_string(gt.cols) + "x" + std::to_string(gt.rows));
  }
  const cv::Mat vm = valid_mask(gt, valid, protocol);
  Dav2ImageResult r;
  r.name = name;
  std::int64_t nonfinite = 0;
  for (int y = 0; y < gt.rows; ++y) {
    const uchar* pm = vm.ptr<uchar>(y);
    const float* pd = idepth.ptr<float>(y);
    for (int x = 0; x < gt.cols; ++x) {
      if (!pm[x]) continue;
      ++r.pixels;
      if (!std::isfinite(pd[x])) ++nonfinite;
    }
  }
  if (r.pixels == 0) {
    r.status = RegionStatus::kNoValidPixels;
    return r;
  }
  if (nonfinite > 0) {
    r.status = RegionStatus::kNonFinitePrediction;
    return r;
  }
  r.fit = *fit_scale_shift(idepth, gt, vm);
  const double s = r.fit.scale, t = r.fit.shift;
  double sum_err = 0.0, sum_ratio = 0.0;
  for (int y = 0; y < gt.rows; ++y) {
    const uchar* pm = vm.ptr<uchar>(y);
    const float* pd = idepth.ptr<float>(y);
    const float* pg = gt.ptr<float>(y);
    for (int x = 0; x < gt.cols; ++x) {
      if (!pm[x]) continue;
      const double a = s * pd[x] + t;
      sum_err += std::fabs(a - pg[x]);
      sum_ratio += pg[x] / std::max(a, kDav2RatioFloor);
    }
  }
  const double n = static_cast<double>(r.pixels);
  r.epe = sum_err / n;
  r.mean_ratio = sum_ratio / n;
  double sum_sq = 0.0;
  for (int y = 0; y < gt.rows; ++y) {
    const uchar* pm = vm.ptr<uchar>(y);
    const float* pd = idepth.ptr<float>(y);
    const float* pg = gt.ptr<float>(y);
    for (int x = 0; x < gt.cols; ++x) {
      if (!pm[x]) continue;
      const double a = s * pd[x] + t;
      const double d = pg[x] / std::max(a, kDav2RatioFloor) - r.mean_ratio;
      sum_sq += d * d;
    }
  }
  r.std_ratio = std::sqrt(sum_sq / n);
  r.status = RegionStatus::kOk;
  if (aligned) {
    aligned->create(idepth.size(), CV_32FC1);
    for (int y = 0; y < idepth.rows; ++y) {
      const float* pd = idepth.ptr<float>(y);
      float* pa = aligned->ptr<float>(y);
      for (int x = 0; x < idepth.cols; ++x) pa[x] = static_cast<float>(s * pd[x] + t);
    }
  }
  return r;
}

// ---- per dataset -------------------------------------------------------------------------

void Dav2Accumulator::add(const Dav2ImageResult& r, std::optional<double> runtime_s) {
  images_.push_back(r);
  runtimes_.push_back(runtime_s);
}

Dav2Summary Dav2Accumulator::summary() const {
  Dav2Summary s;
  s.protocol = protocol_;
  s.images = static_cast<int>(images_.size());
  double se = 0.0, ss = 0.0;
  for (const auto& im : images_) {
    if (!im.ok()) {
      ++s.images_skipped;
      continue;
    }
    ++s.images_used;
    se += im.epe;
    ss += im.std_ratio;
  }
  if (s.images_used > 0) {
    s.epe = se / s.images_used;
    s.std_ratio = ss / s.images_used;
  }
  return s;
}

std::string Dav2Summary::summary_line() const {
  std::string line = "DAv2 affine " + protocol.display_name + ": EPE " + fmt(epe, 6) + ", STD " +
                     fmt(std_ratio, 6) + " (" + std::to_string(images_used) + " images";
  if (images_skipped > 0) line += ", skipped " + std::to_string(images_skipped);
  return line + ")";
}

nlohmann::json Dav2Summary::to_json() const {
  nlohmann::json j;
  j["dataset"] = protocol.display_name;
  j["protocol"] = protocol.to_json();
  j["images"] = images;
  j["images_used"] = images_used;
  j["images_skipped"] = images_skipped;
  j["epe"] = opt_json(epe);
  j["std"] = opt_json(std_ratio);
  j["summary_line"] = summary_line();
  j["definition"] =
      "per image: least-squares scale/shift of the DAv2 inverse depth to gt over valid pixels; "
      "EPE = mean |aligned - gt|, STD = population std of gt / max(aligned, 0.05); dataset: "
      "means over images";
  return j;
}

nlohmann::json Dav2Accumulator::to_json(bool include_images) const {
  nlohmann::json j = summary().to_json();
  if (include_images) {
    nlohmann::json arr = nlohmann::json::array();
    for (size_t i = 0; i < images_.size(); ++i) {
      const auto& im = images_[i];
      nlohmann::json e;
      e["name"] = im.name;
      e["status"] = status_name(im.status);
      e["pixels"] = im.pixels;
      if (im.ok()) {
        e["scale"] = im.fit.scale;
        e["shift"] = im.fit.shift;
        e["degenerate"] = im.fit.degenerate;
        e["epe"] = im.epe;
        e["std"] = im.std_ratio;
        e["mean_ratio"] = im.mean_ratio;
      } else {
        e["epe"] = nullptr;
        e["std"] = nullptr;
      }
      e["runtime_s"] = opt_json(runtimes_[i]);
      arr.push_back(std::move(e));
    }
    j["per_image"] = std::move(arr);
  }
  return j;
}

std::string dav2_markdown_table(const std::vector<Dav2Summary>& summaries) {
  std::ostringstream o;
  o << "| dataset | images | skipped | EPE | STD |\n";
  o << "|---|---:|---:|---:|---:|\n";
  for (const auto& s : summaries) {
    o << "| " << s.protocol.display_name << " | " << s.images_used << " | " << s.images_skipped
      << " | " << fmt(s.epe, 3) << " | " << fmt(s.std_ratio, 4) << " |\n";
  }
  return o.str();
}

// ---- the model ---------------------------------------------------------------------------

Dav2DepthPredictor::Dav2DepthPredictor(const ModelConfig& cfg, const infer::PredictorOptions& opts)
    : min_size_(opts.min_size) {
  if (!cfg.depth_init) {
    throw std::invalid_argument(
        "--dav2-affine needs the DAv2 depth head: this model variant has none "
        "(model.depth_init: false); use a config with depth_init true");
  }
  if (opts.fill_deterministic && !opts.ckpt.empty()) {
    throw std::invalid_argument("give either a checkpoint or --fill-deterministic, not both");
  }
  if (!opts.fill_deterministic && opts.ckpt.empty() && cfg.dav2_checkpoint.empty()) {
    throw std::invalid_argument(
        "no weights: pass --ckpt FILE (a DEFOM-Stereo checkpoint), --set "
        "model.dav2_checkpoint=depth_anything_v2_<enc>.pth or --fill-deterministic");
  }
  ModelConfig c = cfg;
  c.use_defom_context = false;  // depth_feat is not needed for the depth
  c.use_defom_feature = false;
  c.scale_update = false;
  model_ = models::DEFOMStereo(c);
  if (opts.fill_deterministic) {
    models::fill_deterministic(*model_);
    weights_ = "fill-deterministic";
  } else if (!opts.ckpt.empty()) {
    // Only the DAv2 entries of the checkpoint matter (any variant's other parts are ignored).
    models::load_dav2_from_checkpoint(model_, opts.ckpt, opts.strict);
    weights_ = opts.ckpt;
  } else {
    if (!fs::exists(cfg.dav2_checkpoint)) {
      throw std::invalid_argument("model.dav2_checkpoint " + cfg.dav2_checkpoint +
                                  " not found (download depth_anything_v2_" + cfg.dinov2_encoder +
                                  ".pth, or give --ckpt / --fill-deterministic)");
    }
    models::load_dav2_checkpoint(model_, cfg.dav2_checkpoint);
    weights_ = cfg.dav2_checkpoint;
  }
  model_->eval();
  // The faster layout here for its convolutions (DAv2 runs none by Winograd).
  if (models::channels_last_is_faster()) model_->to_channels_last();
}

torch::Tensor Dav2DepthPredictor::predict(const torch::Tensor& left,
                                          const torch::Tensor& right) const {
  return infer::predict_padded(left, right, min_size_, [this](const auto& l, const auto& r) {
    return model_->relative_depth(l, r);
  });
}

cv::Mat Dav2DepthPredictor::predict(const cv::Mat& left, const cv::Mat& right,
                                    const std::string& name) const {
  return infer::predict_images(left, right, name,
                               [this](const auto& l, const auto& r) { return predict(l, r); });
}

// ---- datasets ----------------------------------------------------------------------------

Dav2Accumulator evaluate_dav2_dataset(const Dav2DepthPredictor& predictor,
                                      const data::StereoDataset& dataset, const Protocol& protocol,
                                      const Dav2RunOptions& opts, const std::string& save_dir,
                                      int* errors) {
  Dav2Accumulator acc(protocol);
  const size_t n = opts.limit >= 0
                       ? std::min<size_t>(dataset.size(), static_cast<size_t>(opts.limit))
                       : dataset.size();
  if (!save_dir.empty()) fs::create_directories(save_dir);
  for (size_t i = 0; i < n; ++i) {
    const auto& files = dataset.sample(i);
    try {
      const auto s = dataset.load(i);
      if (s.disp.empty())
        throw data::DatasetError(files.left + ": no ground truth to evaluate against");
      const auto lt = infer::image_to_tensor(s.left), rt = infer::image_to_tensor(s.right);
      const double t0 = util::monotonic_seconds();
      torch::Tensor d;
      try {
        d = predictor.predict(lt, rt);
      } catch (const std::invalid_argument& e) {
        throw std::invalid_argument(files.left + ": " + e.what());
      }
      const double secs = util::monotonic_seconds() - t0;
      const cv::Mat idepth = infer::tensor_to_mat(d);
      cv::Mat aligned;
      const auto r = evaluate_dav2_image(idepth, s.disp, s.valid, protocol, files.left,
                                         save_dir.empty() ? nullptr : &aligned);
      acc.add(r, secs);
      if (opts.log && opts.per_image_lines) {
        auto& log = *opts.log;
        log << "DAv2 " << protocol.display_name << " " << (i + 1) << "/" << n << " " << files.left
            << ": ";
        if (r.ok()) {
          log << std::setprecision(6) << std::defaultfloat << "scale " << r.fit.scale << ", shift "
              << r.fit.shift << std::fixed << std::setprecision(4) << ", EPE " << r.epe << ", STD "
              << r.std_ratio;
        } else {
          log << status_name(r.status);
        }
        log << std::fixed << std::setprecision(3) << ", " << secs << " s\n" << std::flush;
      }
      if (!save_dir.empty()) {
        const auto stem = (fs::path(save_dir) / sample_stem(files, i)).string();
        io::write_pfm(stem + "_idepth.pfm", idepth);
        if (r.ok()) io::write_pfm(stem + "_aligned.pfm", aligned);
      }
    } catch (const std::exception& e) {
      if (opts.on_error == OnError::stop) throw;
      if (errors) ++*errors;
      if (opts.log) *opts.log << "error: " << files.left << ": " << e.what() << " (skipped)\n";
    }
  }
  return acc;
}

nlohmann::json run_dav2_affine(const Dav2DepthPredictor& predictor, const Config& cfg,
                               const Dav2RunOptions& opts, std::ostream& log) {
  nlohmann::json doc;
  doc["mode"] = "dav2_affine";
  doc["model"] = {{"encoder", cfg.model.dinov2_encoder},
                  {"weights", predictor.weights()},
                  {"n_downsample", cfg.model.n_downsample}};
  doc["definition"] =
      "DAv2 inverse depth at 1/4 of the 32-padded input, bilinear (align_corners) to the padded "
      "size, unpadded; per image least-squares scale and shift to gt over the protocol's valid "
      "pixels; EPE = mean |aligned - gt|; STD = population std of gt / max(aligned, 0.05); "
      "dataset values are means over images";
  std::vector<Dav2Summary> summaries;
  for (const auto& name : cfg.eval.datasets) {
    const std::string protocol_name = eval_dataset_name(name, cfg.eval.middlebury_res);
    const auto protocol = protocol_by_name(protocol_name);
    const auto dataset = data::make_eval_dataset(name, cfg.data, cfg.eval.middlebury_res);
    log << "== DAv2 affine " << protocol.display_name << ": " << dataset->size() << " images ("
        << protocol.valid_rule() << ")\n";
    int errors = 0;
    const std::string save = opts.save_dir.empty() ? "" : opts.save_dir + "/" + protocol_name;
    Dav2RunOptions o = opts;
    if (!o.log) o.log = &log;
    o.on_error = cfg.eval.on_error;
    const auto acc = evaluate_dav2_dataset(predictor, *dataset, protocol, o, save, &errors);
    const auto summary = acc.summary();
    log << summary.summary_line() << "\n";
    auto j = acc.to_json(true);
    j["errors"] = errors;
    doc["datasets"][protocol_name] = j;
    summaries.push_back(summary);
  }
  const auto table = dav2_markdown_table(summaries);
  doc["table"] = table;
  log << "\n" << table;
  if (!opts.json_out.empty()) {
    util::write_file_atomic(opts.json_out, doc.dump(2) + "\n");
    log << "wrote " << opts.json_out << "\n";
  }
  return doc;
}

}  // namespace defom::eval
