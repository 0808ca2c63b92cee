// Disparity metrics, the maths: per-image errors over the protocol's valid pixels and the
// per-dataset accumulation (eval/metrics.h).
#include "eval/metrics.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "eval/metrics_internal.h"
#include "io/formats.h"
#include "util/cv_maps.h"

namespace defom::eval {

using detail::printf_string;
using util::as_binary_mask;
using util::as_float_map;

namespace {

void add_error(ErrorSums& s, float err, float gt, double protocol_threshold) {
  s.count += 1;
  s.sum_err += err;
  s.sum_sq_err += static_cast<double>(err) * err;
  for (std::size_t i = 0; i < s.bad_thresholds.size(); ++i) {
    if (err > static_cast<float>(s.bad_thresholds[i])) s.bad_counts[i] += 1;
  }
  const double agt = std::fabs(static_cast<double>(gt));
  if (err > static_cast<float>(kD1AbsThreshold) &&
      (agt == 0.0 || static_cast<double>(err) / agt > kD1RelThreshold)) {
    s.d1_count += 1;
  }
  if (err > static_cast<float>(protocol_threshold)) s.protocol_bad_count += 1;
}

// Nearest-rank quantiles of `errors` (reordered in place); errors must be non-empty.
std::array<double, kQuantilePercents.size()> quantiles_of(std::vector<float>& errors) {
  std::array<double, kQuantilePercents.size()> q{};
  const long long n = static_cast<long long>(errors.size());
  auto first = errors.begin();
  long long done = 0;  // [begin, begin+done) already holds the smallest `done` elements
  for (std::size_t i = 0; i < kQuantilePercents.size(); ++i) {
    long long k = (kQuantilePercents[i] * n + 99) / 100 - 1;  // ceil(p*n/100) - 1
    k = std::clamp(k, 0LL, n - 1);
    if (k >= done) {
      std::nth_element(first + done, first + k, errors.end());
      done = k + 1;
    }
    q[i] = errors[static_cast<std::size_t>(k)];
  }
  return q;
}

void finalize_region(RegionResult& r, std::vector<float>& errors) {
  if (r.pixels == 0) {
    r.status = RegionStatus::kNoValidPixels;
  } else if (r.nonfinite_predictions > 0) {
    r.status = RegionStatus::kNonFinitePrediction;
  } else {
    r.status = RegionStatus::kOk;
    MetricValues v = MetricValues::from_sums(r.sums);
    v.quantiles = quantiles_of(errors);
    r.values = v;
  }
  errors.clear();
  errors.shrink_to_fit();
}

std::optional<MetricValues> mean_of(const std::vector<const MetricValues*>& vs) {
  if (vs.empty()) return std::nullopt;
  MetricValues m;
  m.bad_thresholds = vs.front()->bad_thresholds;
  m.bad.assign(m.bad_thresholds.size(), 0.0);
  bool all_quantiles = true;
  std::array<double, kQuantilePercents.size()> qs{};
  for (const MetricValues* v : vs) {
    if (v->bad_thresholds != m.bad_thresholds)
      throw std::logic_error("metrics: images with different Bad-N thresholds in one mean");
    m.epe += v->epe;
    m.rms += v->rms;
    for (std::size_t i = 0; i < m.bad.size(); ++i) m.bad[i] += v->bad[i];
    m.d1 += v->d1;
    m.bad_protocol += v->bad_protocol;
    if (v->quantiles) {
      for (std::size_t i = 0; i < qs.size(); ++i) qs[i] += (*v->quantiles)[i];
    } else {
      all_quantiles = false;
    }
  }
  const double n = static_cast<double>(vs.size());
  m.epe /= n;
  m.rms /= n;
  for (double& b : m.bad) b /= n;
  m.d1 /= n;
  m.bad_protocol /= n;
  if (all_quantiles) {
    for (double& q : qs) q /= n;
    m.quantiles = qs;
  }
  return m;
}

}  // namespace

// ---- per image ---------------------------------------------------------------------------

ErrorSums& ErrorSums::operator+=(const ErrorSums& o) {
  if (bad_thresholds.empty() && count == 0) {
    bad_thresholds = o.bad_thresholds;
    bad_counts.assign(bad_thresholds.size(), 0);
  } else if (o.bad_thresholds != bad_thresholds && !(o.bad_thresholds.empty() && o.count == 0)) {
    throw std::logic_error("metrics: adding error sums with different Bad-N thresholds");
  }
  count += o.count;
  sum_err += o.sum_err;
  sum_sq_err += o.sum_sq_err;
  for (std::size_t i = 0; i < o.bad_counts.size(); ++i) bad_counts[i] += o.bad_counts[i];
  d1_count += o.d1_count;
  protocol_bad_count += o.protocol_bad_count;
  return *this;
}

MetricValues MetricValues::from_sums(const ErrorSums& s) {
  if (s.count <= 0) throw std::logic_error("MetricValues::from_sums: no pixels");
  const double n = static_cast<double>(s.count);
  MetricValues v;
  v.epe = s.sum_err / n;
  v.rms = std::sqrt(s.sum_sq_err / n);
  v.bad_thresholds = s.bad_thresholds;
  v.bad.resize(s.bad_counts.size());
  for (std::size_t i = 0; i < v.bad.size(); ++i)
    v.bad[i] = static_cast<double>(s.bad_counts[i]) / n;
  v.d1 = static_cast<double>(s.d1_count) / n;
  v.bad_protocol = static_cast<double>(s.protocol_bad_count) / n;
  return v;
}

std::optional<double> MetricValues::bad_at(double t) const {
  for (std::size_t i = 0; i < bad_thresholds.size() && i < bad.size(); ++i)
    if (bad_thresholds[i] == t) return bad[i];
  return std::nullopt;
}

const RegionResult* ImageMetrics::region(const std::string& region_name) const {
  if (region_name == "all") return &all;
  for (const auto& [n, r] : regions) {
    if (n == region_name) return &r;
  }
  return nullptr;
}

std::optional<double> ImageMetrics::share(const std::string& region_name) const {
  const RegionResult* r = region(region_name);
  if (r == nullptr || all.pixels == 0) return std::nullopt;
  return static_cast<double>(r->pixels) / static_cast<double>(all.pixels);
}

ImageMetrics evaluate_image(const cv::Mat& pred_in, const cv::Mat& gt_in, const cv::Mat& valid_in,
                            const Protocol& protocol, const std::vector<NamedMask>& regions,
                            const std::string& name) {
  const cv::Mat pred = as_float_map(pred_in, "evaluate_image: prediction");
  const cv::Mat gt = as_float_map(gt_in, "evaluate_image: ground truth");
  if (pred.size() != gt.size()) {
    throw std::invalid_argument("evaluate_image: prediction " + std::to_string(pred.cols) + "x" +
                                std::to_string(pred.rows) + " and ground truth " +
                                std::to_string(gt.cols) + "x" + std::to_string(gt.rows) +
                                " differ in size");
  }
  const cv::Mat valid = as_binary_mask(valid_in, gt.size(), "evaluate_image: valid mask");
  std::vector<cv::Mat> rmasks;
  for (const NamedMask& r : regions) {
    if (r.name.empty() || r.name == "all") {
      throw std::invalid_argument("evaluate_image: region names must be non-empty and not \"all\"");
    }
    rmasks.push_back(
        as_binary_mask(r.mask, gt.size(), "evaluate_image: region \"" + r.name + "\""));
  }

  ImageMetrics m;
  m.name = name;
  m.all.sums = ErrorSums(protocol.bad_thresholds);
  std::vector<RegionResult> rres(regions.size());
  for (RegionResult& r : rres) r.sums = ErrorSums(protocol.bad_thresholds);
  std::vector<float> all_errors;
  std::vector<std::vector<float>> region_errors(regions.size());
  const double thr = protocol.bad_threshold;

  for (int y = 0; y < gt.rows; ++y) {
    const float* g = gt.ptr<float>(y);
    const float* p = pred.ptr<float>(y);
    const unsigned char* v = valid.empty() ? nullptr : valid.ptr<unsigned char>(y);
    for (int x = 0; x < gt.cols; ++x) {
      if (!protocol.is_valid(g[x], v == nullptr || v[x] != 0)) continue;
      const bool finite = std::isfinite(p[x]);
      const float err = finite ? std::fabs(p[x] - g[x]) : 0.f;
      m.all.pixels += 1;
      if (finite) {
        add_error(m.all.sums, err, g[x], thr);
        all_errors.push_back(err);
      } else {
        m.all.nonfinite_predictions += 1;
      }
      for (std::size_t r = 0; r < rmasks.size(); ++r) {
        if (!rmasks[r].empty() && rmasks[r].at<unsigned char>(y, x) == 0) continue;
        rres[r].pixels += 1;
        if (finite) {
          add_error(rres[r].sums, err, g[x], thr);
          region_errors[r].push_back(err);
        } else {
          rres[r].nonfinite_predictions += 1;
        }
      }
    }
  }
  finalize_region(m.all, all_errors);
  for (std::size_t r = 0; r < regions.size(); ++r) {
    finalize_region(rres[r], region_errors[r]);
    m.regions.emplace_back(regions[r].name, std::move(rres[r]));
  }
  return m;
}

cv::Mat valid_mask(const cv::Mat& gt_in, const cv::Mat& valid_in, const Protocol& protocol) {
  const cv::Mat gt = as_float_map(gt_in, "valid_mask: ground truth");
  const cv::Mat valid = as_binary_mask(valid_in, gt.size(), "valid_mask: valid mask");
  cv::Mat out(gt.size(), CV_8UC1, cv::Scalar(0));
  for (int y = 0; y < gt.rows; ++y) {
    const float* g = gt.ptr<float>(y);
    const unsigned char* v = valid.empty() ? nullptr : valid.ptr<unsigned char>(y);
    unsigned char* o = out.ptr<unsigned char>(y);
    for (int x = 0; x < gt.cols; ++x) {
      o[x] = protocol.is_valid(g[x], v == nullptr || v[x] != 0) ? 255 : 0;
    }
  }
  return out;
}

// ---- per dataset -------------------------------------------------------------------------

Accumulator::Accumulator(Protocol protocol) : protocol_(std::move(protocol)) {}

void Accumulator::add(const ImageMetrics& m, std::optional<double> runtime_s) {
  images_.push_back(m);
  runtimes_.push_back(runtime_s);
}

const RegionSummary* DatasetSummary::region(const std::string& region_name) const {
  if (region_name == "all") return &all;
  for (const RegionSummary& r : regions) {
    if (r.name == region_name) return &r;
  }
  return nullptr;
}

std::optional<double> DatasetSummary::region_epe(const RegionSummary& r) const {
  const auto& v = protocol.epe_averaging == Averaging::kPooled ? r.pooled : r.mean;
  if (!v) return std::nullopt;
  return v->epe;
}

std::optional<double> DatasetSummary::region_bad(const RegionSummary& r) const {
  const auto& v = protocol.bad_averaging == Averaging::kPooled ? r.pooled : r.mean;
  if (!v) return std::nullopt;
  return v->bad_protocol;
}

DatasetSummary Accumulator::summary() const {
  DatasetSummary s;
  s.protocol = protocol_;
  s.images = static_cast<int>(images_.size());

  std::vector<std::string> names = {"all"};
  for (const ImageMetrics& m : images_) {
    for (const auto& [n, r] : m.regions) {
      (void)r;
      if (std::find(names.begin(), names.end(), n) == names.end()) names.push_back(n);
    }
  }
  for (const std::string& name : names) {
    RegionSummary rs;
    rs.name = name;
    std::vector<const MetricValues*> per_image;
    double share_sum = 0.0;
    int share_n = 0;
    for (const ImageMetrics& m : images_) {
      const RegionResult* r = m.region(name);
      if (r == nullptr || !r->ok()) {
        rs.images_skipped += 1;
        if (r != nullptr && r->status == RegionStatus::kNonFinitePrediction) {
          rs.images_skipped_nonfinite += 1;
        }
      } else {
        rs.images_used += 1;
        rs.pixels += r->pixels;
        rs.pooled_sums += r->sums;
        per_image.push_back(&*r->values);
      }
      if (const auto sh = m.share(name)) {
        share_sum += *sh;
        share_n += 1;
      }
    }
    rs.mean = mean_of(per_image);
    if (rs.pooled_sums.count > 0) rs.pooled = MetricValues::from_sums(rs.pooled_sums);
    if (share_n > 0) rs.share_mean = share_sum / share_n;
    if (name == "all") {
      s.all = std::move(rs);
    } else {
      s.regions.push_back(std::move(rs));
    }
  }
  s.epe = s.region_epe(s.all);
  s.bad = s.region_bad(s.all);

  double rt_sum = 0.0;
  int rt_n = 0;
  for (std::size_t i = 0; i < runtimes_.size(); ++i) {
    if (runtimes_[i] && static_cast<int>(i) >= protocol_.runtime_warmup_images) {
      rt_sum += *runtimes_[i];
      rt_n += 1;
    }
  }
  if (rt_n == 0) {
    for (const auto& r : runtimes_) {
      if (r) {
        rt_sum += *r;
        rt_n += 1;
      }
    }
  }
  if (rt_n > 0) {
    s.mean_runtime_s = rt_sum / rt_n;
    s.runtimes_averaged = rt_n;
  }
  return s;
}

}  // namespace defom::eval
