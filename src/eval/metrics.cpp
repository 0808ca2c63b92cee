#include "eval/metrics.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "io/formats.h"

namespace defom::eval {

namespace {

std::string printf_string(const char* fmt, double v) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), fmt, v);
  return buf;
}

// "0.5" -> "0.5", 1.0 -> "1", as used in JSON keys and table headers.
std::string threshold_key(double t) { return printf_string("%g", t); }

// Python's "{}".format(t) of a float threshold: 1.0 -> "1.0".
std::string python_threshold(double t) { return format_python_float(t); }

cv::Mat as_float_map(const cv::Mat& m, const char* what) {
  if (m.empty()) throw std::invalid_argument(std::string(what) + ": empty map");
  if (m.dims != 2 || m.channels() != 1 || (m.depth() != CV_32F && m.depth() != CV_64F)) {
    throw std::invalid_argument(std::string(what) +
                                ": expected a single-channel CV_32F or CV_64F map");
  }
  if (m.depth() == CV_32F) return m;
  cv::Mat f;
  m.convertTo(f, CV_32F);
  return f;
}

// A mask as CV_8UC1 0/1: CV_32F/CV_64F set where >= 0.5, integer types where non-zero.
// An empty mask gives an empty result (= all set).
cv::Mat as_binary_mask(const cv::Mat& m, const cv::Size& size, const std::string& what) {
  if (m.empty()) return {};
  if (m.dims != 2 || m.channels() != 1) {
    throw std::invalid_argument(what + ": expected a single-channel mask");
  }
  if (m.size() != size) {
    throw std::invalid_argument(what + ": size " + std::to_string(m.cols) + "x" +
                                std::to_string(m.rows) + " differs from the disparity's " +
                                std::to_string(size.width) + "x" + std::to_string(size.height));
  }
  cv::Mat out;
  if (m.depth() == CV_32F || m.depth() == CV_64F) {
    cv::compare(m, 0.5, out, cv::CMP_GE);  // NaN compares false: not set
  } else {
    cv::compare(m, 0, out, cv::CMP_NE);
  }
  return out / 255;
}

void add_error(ErrorSums& s, float err, float gt, double protocol_threshold) {
  s.count += 1;
  s.sum_err += err;
  s.sum_sq_err += static_cast<double>(err) * err;
  for (std::size_t i = 0; i < kBadThresholds.size(); ++i) {
    if (err > static_cast<float>(kBadThresholds[i])) s.bad_counts[i] += 1;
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
  bool all_quantiles = true;
  std::array<double, kQuantilePercents.size()> qs{};
  for (const MetricValues* v : vs) {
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

nlohmann::json opt_json(const std::optional<double>& v, double scale = 1.0) {
  if (!v) return nullptr;
  return *v * scale;
}

nlohmann::json sums_json(const ErrorSums& s) {
  nlohmann::json j;
  j["count"] = s.count;
  j["sum_err"] = s.sum_err;
  j["sum_sq_err"] = s.sum_sq_err;
  nlohmann::json bad = nlohmann::json::object();
  for (std::size_t i = 0; i < kBadThresholds.size(); ++i) {
    bad["bad" + threshold_key(kBadThresholds[i])] = s.bad_counts[i];
  }
  j["bad_counts"] = bad;
  j["d1_count"] = s.d1_count;
  j["protocol_bad_count"] = s.protocol_bad_count;
  return j;
}

std::string region_display_name(const std::string& name) {
  if (name == "all") return "All";
  if (name == "occ") return "Occ";
  if (name == "noc") return "NOcc";
  if (name == "textureless") return "NonTexture";
  return name;
}

double round8(double v) { return std::round(v * 1e8) / 1e8; }

std::string fmt_px(const std::optional<double>& v) {
  return v ? printf_string("%.3f", *v) : std::string("n/a");
}
std::string fmt_pct(const std::optional<double>& v) {
  return v ? printf_string("%.2f", *v * 100.0) : std::string("n/a");
}

// Bilinear upsampling by an integer factor with align_corners=True (PyTorch's
// F.interpolate(..., scale_factor=s, mode='bilinear', align_corners=True)).
cv::Mat upsample_align_corners(const cv::Mat& src, int s) {
  const int h = src.rows, w = src.cols, H = h * s, W = w * s;
  struct Tap {
    int i0, i1;
    float l1;
  };
  auto axis = [](int in, int out) {
    std::vector<Tap> taps(static_cast<std::size_t>(out));
    const float scale = out > 1 ? static_cast<float>(in - 1) / static_cast<float>(out - 1) : 0.f;
    for (int o = 0; o < out; ++o) {
      const float pos = scale * static_cast<float>(o);
      const int i0 = std::min(static_cast<int>(pos), in - 1);
      const int i1 = std::min(i0 + 1, in - 1);
      taps[static_cast<std::size_t>(o)] = {i0, i1, pos - static_cast<float>(i0)};
    }
    return taps;
  };
  const std::vector<Tap> ty = axis(h, H), tx = axis(w, W);
  cv::Mat dst(H, W, CV_32F);
  for (int y = 0; y < H; ++y) {
    const Tap& a = ty[static_cast<std::size_t>(y)];
    const float* r0 = src.ptr<float>(a.i0);
    const float* r1 = src.ptr<float>(a.i1);
    const float l0y = 1.f - a.l1;
    float* d = dst.ptr<float>(y);
    for (int x = 0; x < W; ++x) {
      const Tap& b = tx[static_cast<std::size_t>(x)];
      const float l0x = 1.f - b.l1;
      d[x] = l0y * (l0x * r0[b.i0] + b.l1 * r0[b.i1]) + a.l1 * (l0x * r1[b.i0] + b.l1 * r1[b.i1]);
    }
  }
  return dst;
}

// Mean over s×s blocks with stride s (F.avg_pool2d(x, s, s)); output floor(H/s)×floor(W/s).
cv::Mat avg_pool(const cv::Mat& src, int s) {
  if (s == 1) return src;
  const int h = src.rows / s, w = src.cols / s;
  cv::Mat dst(h, w, CV_32F, cv::Scalar(0));
  const float inv = 1.f / static_cast<float>(s * s);
  for (int y = 0; y < h; ++y) {
    float* d = dst.ptr<float>(y);
    for (int dy = 0; dy < s; ++dy) {
      const float* r = src.ptr<float>(y * s + dy);
      for (int x = 0; x < w; ++x) {
        float acc = 0.f;
        for (int dx = 0; dx < s; ++dx) acc += r[x * s + dx];
        d[x] += acc;
      }
    }
    for (int x = 0; x < w; ++x) d[x] *= inv;
  }
  return dst;
}

}  // namespace

// ---- protocols ---------------------------------------------------------------------------

const char* averaging_name(Averaging a) {
  return a == Averaging::kPooled ? "pooled" : "per_image_mean";
}

const char* status_name(RegionStatus s) {
  switch (s) {
    case RegionStatus::kOk:
      return "ok";
    case RegionStatus::kNoValidPixels:
      return "no_valid_pixels";
    case RegionStatus::kNonFinitePrediction:
      return "non_finite_prediction";
  }
  return "?";
}

bool Protocol::is_valid(float gt, bool mask_set) const {
  if (!mask_set || !std::isfinite(gt)) return false;
  const double g = abs_gt ? std::fabs(static_cast<double>(gt)) : static_cast<double>(gt);
  if (gt_greater_than && !(g > *gt_greater_than)) return false;
  if (gt_less_than && !(g < *gt_less_than)) return false;
  return true;
}

std::string Protocol::valid_rule() const {
  std::string r = "valid >= 0.5";
  const std::string g = abs_gt ? "|gt|" : "gt";
  if (gt_greater_than) r += " && " + g + " > " + printf_string("%g", *gt_greater_than);
  if (gt_less_than) r += " && " + g + " < " + printf_string("%g", *gt_less_than);
  return r + " && isfinite(gt)";
}

nlohmann::json Protocol::to_json() const {
  nlohmann::json j;
  j["name"] = name;
  j["display_name"] = display_name;
  j["valid_rule"] = valid_rule();
  j["bad_threshold"] = bad_threshold;
  j["bad_label"] = bad_label;
  j["bad_averaging"] = averaging_name(bad_averaging);
  j["epe_averaging"] = averaging_name(epe_averaging);
  return j;
}

Protocol things_protocol() {
  Protocol p;
  p.name = "things";
  p.display_name = "FlyingThings";
  p.abs_gt = true;
  p.gt_less_than = 192.0;
  p.bad_threshold = 1.0;
  p.bad_averaging = Averaging::kPooled;
  p.bad_label = "Out" + python_threshold(p.bad_threshold);  // f"Out{bad_threshold}" = "Out1.0"
  p.print_fps = true;
  return p;
}

Protocol kitti_protocol(const std::string& split) {
  if (split != "2012" && split != "2015") {
    throw std::invalid_argument("kitti_protocol: split must be \"2012\" or \"2015\", got \"" +
                                split + "\"");
  }
  Protocol p;
  p.name = "kitti";
  p.display_name = "KITTI" + split;
  p.gt_greater_than = 0.0;
  p.bad_threshold = 3.0;
  p.bad_averaging = Averaging::kPooled;
  p.bad_label = "Out3";
  p.print_fps = true;
  return p;
}

Protocol middlebury_protocol(char res) {
  if (res != 'F' && res != 'H' && res != 'Q') {
    throw std::invalid_argument(std::string("middlebury_protocol: resolution must be F, H or Q, "
                                            "got '") +
                                res + "'");
  }
  Protocol p;
  p.name = "middlebury";
  p.display_name = std::string("Middlebury") + res;
  p.gt_less_than = 1000.0;
  p.bad_threshold = 2.0;
  p.bad_averaging = Averaging::kPerImageMean;
  p.bad_label = "Out2";
  return p;
}

Protocol eth3d_protocol() {
  Protocol p;
  p.name = "eth3d";
  p.display_name = "ETH3D";
  p.gt_less_than = 1024.0;
  p.bad_threshold = 1.0;
  p.bad_averaging = Averaging::kPerImageMean;
  p.bad_label = "Out1";
  p.line_style = LineStyle::kPrintfF;
  return p;
}

Protocol protocol_by_name(const std::string& name) {
  if (name == "things") return things_protocol();
  if (name == "kitti12" || name == "kitti2012") return kitti_protocol("2012");
  if (name == "kitti15" || name == "kitti2015" || name == "kitti") return kitti_protocol("2015");
  if (name == "eth3d") return eth3d_protocol();
  for (const char* prefix : {"middlebury_", "middlebury"}) {
    const std::string pre = prefix;
    if (name.size() == pre.size() + 1 && name.compare(0, pre.size(), pre) == 0) {
      const char r = name.back();
      if (r == 'F' || r == 'H' || r == 'Q') return middlebury_protocol(r);
    }
  }
  throw std::invalid_argument("unknown evaluation dataset \"" + name +
                              "\" (expected things, kitti12, kitti15, middlebury_F, "
                              "middlebury_H, middlebury_Q or eth3d)");
}

Protocol custom_protocol(const std::string& name, const CustomDatasetConfig& cfg) {
  Protocol p;
  p.name = "custom";
  p.display_name = name;
  if (cfg.sparse) {
    p.gt_greater_than = 0.0;  // KITTI: gt > 0
    p.bad_threshold = 3.0;
    if (cfg.max_disparity > 0) p.gt_less_than = cfg.max_disparity;
  } else {
    p.abs_gt = true;  // FlyingThings3D: |gt| < 192
    p.gt_less_than = cfg.max_disparity > 0 ? cfg.max_disparity : 192.0;
    p.bad_threshold = 1.0;
  }
  if (cfg.bad_threshold > 0) p.bad_threshold = cfg.bad_threshold;
  p.bad_averaging = Averaging::kPooled;
  char label[32];
  std::snprintf(label, sizeof label, "Out%g", p.bad_threshold);
  p.bad_label = label;
  p.print_fps = true;
  return p;
}

Protocol protocol_for_dataset(const std::string& name, const DataConfig& data,
                              const std::string& middlebury_res) {
  if (is_custom_dataset(name)) {
    const auto it = data.custom.find(custom_dataset_key(name));
    if (it == data.custom.end())
      throw std::invalid_argument("unknown dataset '" + name + "': declare it as data.custom." +
                                  custom_dataset_key(name));
    return custom_protocol(name, it->second);
  }
  return protocol_by_name(name == "middlebury" ? "middlebury_" + middlebury_res : name);
}

// ---- per image ---------------------------------------------------------------------------

ErrorSums& ErrorSums::operator+=(const ErrorSums& o) {
  count += o.count;
  sum_err += o.sum_err;
  sum_sq_err += o.sum_sq_err;
  for (std::size_t i = 0; i < bad_counts.size(); ++i) bad_counts[i] += o.bad_counts[i];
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
  for (std::size_t i = 0; i < v.bad.size(); ++i)
    v.bad[i] = static_cast<double>(s.bad_counts[i]) / n;
  v.d1 = static_cast<double>(s.d1_count) / n;
  v.bad_protocol = static_cast<double>(s.protocol_bad_count) / n;
  return v;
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
  std::vector<RegionResult> rres(regions.size());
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

std::string DatasetSummary::summary_line() const {
  auto fmt = [&](const std::optional<double>& v, double scale) -> std::string {
    if (!v) return "n/a";
    return protocol.line_style == LineStyle::kPrintfF ? printf_string("%f", *v * scale)
                                                      : format_python_float(*v * scale);
  };
  std::string line = "Validation " + protocol.display_name + ": EPE " + fmt(epe, 1.0) + ", " +
                     protocol.bad_label + " " + fmt(bad, 100.0);
  if (protocol.print_fps && mean_runtime_s && *mean_runtime_s > 0.0) {
    line += ", " + printf_string("%.2f", 1.0 / *mean_runtime_s) + "-FPS (" +
            printf_string("%.3f", *mean_runtime_s) + "s)";
  }
  if (all.images_skipped > 0) {
    const int nonfinite = all.images_skipped_nonfinite;
    const int empty = all.images_skipped - nonfinite;
    line += " (skipped " + std::to_string(all.images_skipped) + " of " + std::to_string(images) +
            " images:";
    if (empty > 0) line += " " + std::to_string(empty) + " without valid pixels";
    if (empty > 0 && nonfinite > 0) line += ",";
    if (nonfinite > 0) line += " " + std::to_string(nonfinite) + " with non-finite predictions";
    line += ")";
  }
  return line;
}

std::string DatasetSummary::detail_line() const {
  auto num = [](const std::optional<double>& v, double scale) -> std::string {
    return v ? format_python_float(round8(*v * scale)) : std::string("n/a");
  };
  auto part = [&](const RegionSummary& r) {
    return region_display_name(r.name) + "(" + num(r.share_mean, 100.0) + "%): EPE " +
           num(region_epe(r), 1.0) + " " + protocol.bad_label + " " + num(region_bad(r), 100.0);
  };
  std::string line = "Validation " + protocol.display_name + ": " + part(all) + ", \n";
  for (std::size_t i = 0; i < regions.size(); ++i) {
    if (i > 0) line += ", ";
    line += part(regions[i]);
  }
  return line;
}

namespace {

nlohmann::json region_summary_json(const DatasetSummary& s, const RegionSummary& r) {
  nlohmann::json j;
  j["images_used"] = r.images_used;
  j["images_skipped"] = r.images_skipped;
  j["images_skipped_nonfinite"] = r.images_skipped_nonfinite;
  j["pixels"] = r.pixels;
  j["share_mean_pct"] = opt_json(r.share_mean, 100.0);
  j["epe"] = opt_json(s.region_epe(r));
  j["bad_pct"] = opt_json(s.region_bad(r), 100.0);
  j["mean_per_image"] = r.mean ? to_json(*r.mean) : nlohmann::json(nullptr);
  j["pooled"] = r.pooled ? to_json(*r.pooled) : nlohmann::json(nullptr);
  j["pooled_sums"] = sums_json(r.pooled_sums);
  return j;
}

}  // namespace

nlohmann::json DatasetSummary::to_json() const {
  nlohmann::json j;
  j["dataset"] = protocol.display_name;
  j["protocol"] = protocol.to_json();
  j["images"] = images;
  j["images_skipped"] = all.images_skipped;
  j["epe"] = opt_json(epe);
  j["bad_pct"] = opt_json(bad, 100.0);
  j["summary_line"] = summary_line();
  j["units"] = "epe, rms, a50..a99 in px; bad*, d1 and *_pct in percent";
  nlohmann::json regs = nlohmann::json::object();
  regs["all"] = region_summary_json(*this, all);
  for (const RegionSummary& r : regions) regs[r.name] = region_summary_json(*this, r);
  j["regions"] = regs;
  nlohmann::json rt;
  rt["mean_s"] = opt_json(mean_runtime_s);
  rt["images_averaged"] = runtimes_averaged;
  rt["warmup_images"] = protocol.runtime_warmup_images;
  j["runtime"] = rt;
  return j;
}

nlohmann::json Accumulator::to_json(bool include_images) const {
  nlohmann::json j = summary().to_json();
  if (include_images) {
    nlohmann::json arr = nlohmann::json::array();
    for (std::size_t i = 0; i < images_.size(); ++i) {
      nlohmann::json im = eval::to_json(images_[i]);
      im["runtime_s"] = opt_json(runtimes_[i]);
      arr.push_back(std::move(im));
    }
    j["per_image"] = std::move(arr);
  }
  return j;
}

// ---- output ------------------------------------------------------------------------------

nlohmann::json to_json(const MetricValues& v) {
  nlohmann::json j;
  j["epe"] = v.epe;
  j["avgerr"] = v.epe;
  j["rms"] = v.rms;
  for (std::size_t i = 0; i < kBadThresholds.size(); ++i) {
    j["bad" + threshold_key(kBadThresholds[i])] = v.bad[i] * 100.0;
  }
  j["d1"] = v.d1 * 100.0;
  j["bad_protocol"] = v.bad_protocol * 100.0;
  for (std::size_t i = 0; i < kQuantilePercents.size(); ++i) {
    j["a" + std::to_string(kQuantilePercents[i])] =
        v.quantiles ? nlohmann::json((*v.quantiles)[i]) : nlohmann::json(nullptr);
  }
  return j;
}

nlohmann::json to_json(const RegionResult& r) {
  nlohmann::json j;
  j["status"] = status_name(r.status);
  j["pixels"] = r.pixels;
  j["nonfinite_predictions"] = r.nonfinite_predictions;
  j["values"] = r.values ? to_json(*r.values) : nlohmann::json(nullptr);
  j["sums"] = sums_json(r.sums);
  return j;
}

nlohmann::json to_json(const ImageMetrics& m) {
  nlohmann::json j;
  j["name"] = m.name;
  nlohmann::json regs = nlohmann::json::object();
  regs["all"] = to_json(m.all);
  for (const auto& [n, r] : m.regions) {
    nlohmann::json rj = to_json(r);
    rj["share_pct"] = opt_json(m.share(n), 100.0);
    regs[n] = std::move(rj);
  }
  j["regions"] = regs;
  return j;
}

std::string markdown_table(const std::vector<DatasetSummary>& summaries, bool with_regions) {
  std::string out = "| dataset | images | skipped | EPE";
  for (double t : kBadThresholds) out += " | Bad" + threshold_key(t);
  out += " | D1 | RMS";
  for (int q : kQuantilePercents) out += " | A" + std::to_string(q);
  out += " |\n|---|---:|---:|---:";
  for (std::size_t i = 0; i < kBadThresholds.size(); ++i) out += "|---:";
  out += "|---:|---:";
  for (std::size_t i = 0; i < kQuantilePercents.size(); ++i) out += "|---:";
  out += "|\n";
  auto row = [&](const DatasetSummary& s, const RegionSummary& r, const std::string& label) {
    const auto& rates = s.protocol.bad_averaging == Averaging::kPooled ? r.pooled : r.mean;
    const auto& px = r.mean;
    auto get = [](const std::optional<MetricValues>& v, auto f) -> std::optional<double> {
      if (!v) return std::nullopt;
      return f(*v);
    };
    std::string line = "| " + label + " | " + std::to_string(r.images_used) + " | " +
                       std::to_string(r.images_skipped) + " | " +
                       fmt_px(get(px, [](const MetricValues& v) { return v.epe; }));
    for (std::size_t i = 0; i < kBadThresholds.size(); ++i) {
      line += " | " + fmt_pct(get(rates, [i](const MetricValues& v) { return v.bad[i]; }));
    }
    line += " | " + fmt_pct(get(rates, [](const MetricValues& v) { return v.d1; }));
    line += " | " + fmt_px(get(px, [](const MetricValues& v) { return v.rms; }));
    for (std::size_t i = 0; i < kQuantilePercents.size(); ++i) {
      std::optional<double> q;
      if (px && px->quantiles) q = (*px->quantiles)[i];
      line += " | " + fmt_px(q);
    }
    return line + " |\n";
  };
  for (const DatasetSummary& s : summaries) {
    out += row(s, s.all, s.protocol.display_name);
    if (with_regions) {
      for (const RegionSummary& r : s.regions) {
        out += row(s, r, s.protocol.display_name + " (" + r.name + ")");
      }
    }
  }
  return out;
}

std::string format_python_float(double v) {
  if (std::isnan(v)) return "nan";
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  if (v == 0.0) return std::signbit(v) ? "-0.0" : "0.0";
  char buf[64];
  const auto res = std::to_chars(buf, buf + sizeof(buf), v, std::chars_format::scientific);
  std::string s(buf, res.ptr);  // shortest round-trip, e.g. "-4.56e-01"
  const bool neg = s[0] == '-';
  if (neg) s.erase(0, 1);
  const std::size_t e = s.find('e');
  const int exp = std::atoi(s.c_str() + e + 1);
  std::string digits;
  for (std::size_t i = 0; i < e; ++i) {
    if (s[i] != '.') digits += s[i];
  }
  while (digits.size() > 1 && digits.back() == '0') digits.pop_back();
  const int n = static_cast<int>(digits.size());
  std::string out;
  if (exp >= -4 && exp < 16) {
    if (exp >= 0) {
      if (n <= exp + 1) {
        out = digits + std::string(static_cast<std::size_t>(exp + 1 - n), '0') + ".0";
      } else {
        out = digits.substr(0, static_cast<std::size_t>(exp + 1)) + "." +
              digits.substr(static_cast<std::size_t>(exp + 1));
      }
    } else {
      out = "0." + std::string(static_cast<std::size_t>(-exp - 1), '0') + digits;
    }
  } else {
    out = digits.substr(0, 1);
    if (n > 1) out += "." + digits.substr(1);
    char eb[16];
    std::snprintf(eb, sizeof(eb), "e%c%02d", exp < 0 ? '-' : '+', std::abs(exp));
    out += eb;
  }
  return neg ? "-" + out : out;
}

// ---- Middlebury "in detail" --------------------------------------------------------------

MiddleburyRegions middlebury_regions(const cv::Mat& nocc_mask) {
  if (nocc_mask.empty() || nocc_mask.dims != 2) {
    throw std::invalid_argument("middlebury_regions: empty mask");
  }
  cv::Mat m = nocc_mask;
  if (m.channels() == 3 || m.channels() == 4) {
    if (m.depth() != CV_8U) throw std::invalid_argument("middlebury_regions: unsupported mask");
    cv::cvtColor(m, m, m.channels() == 3 ? cv::COLOR_BGR2GRAY : cv::COLOR_BGRA2GRAY);
  }
  if (m.channels() != 1 || (m.depth() != CV_8U && m.depth() != CV_32F)) {
    throw std::invalid_argument("middlebury_regions: expected a CV_8UC1 or CV_32FC1 mask");
  }
  MiddleburyRegions r;
  cv::compare(m, 128, r.occ, cv::CMP_EQ);
  cv::compare(m, 255, r.noc, cv::CMP_EQ);
  return r;
}

MiddleburyRegions read_middlebury_regions(const std::string& mask0nocc_png) {
  return middlebury_regions(io::read_disparity_png8(mask0nocc_png));
}

cv::Mat textureless_mask(const cv::Mat& image, char res, double base_threshold) {
  int s = 1;
  double threshold = base_threshold;
  if (res == 'H') {
    s = 2;
    threshold += 0.02;
  } else if (res == 'Q') {
    s = 4;
    threshold += 0.03;
  } else if (res != 'F') {
    throw std::invalid_argument(
        std::string("textureless_mask: resolution must be F, H or Q, got '") + res + "'");
  }
  if (image.empty() || image.dims != 2)
    throw std::invalid_argument("textureless_mask: empty image");
  const int nch = image.channels();
  if (nch != 1 && nch != 3) {
    throw std::invalid_argument("textureless_mask: expected a 1- or 3-channel image");
  }
  cv::Mat f;
  image.convertTo(f, CV_32F);
  std::vector<cv::Mat> ch;
  cv::split(f, ch);
  for (cv::Mat& c : ch) {
    if (s > 1) c = upsample_align_corners(c, s);
  }
  double maxv = -std::numeric_limits<double>::infinity();
  for (const cv::Mat& c : ch) {
    double mn = 0, mx = 0;
    cv::minMaxLoc(c, &mn, &mx);
    maxv = std::max(maxv, mx);
  }
  if (maxv > 1.0) {
    for (cv::Mat& c : ch) c *= static_cast<float>(1.0 / maxv);
  }

  const float c1 = 0.01f * 0.01f, c2 = 0.03f * 0.03f;
  const cv::Size win(33, 33);
  auto box = [&](const cv::Mat& z) {
    cv::Mat out;
    cv::boxFilter(z, out, CV_32F, win, cv::Point(-1, -1), true, cv::BORDER_REPLICATE);
    return out;
  };
  cv::Mat mask(image.rows, image.cols, CV_8UC1, cv::Scalar(255));
  for (const cv::Mat& x : ch) {
    const int H = x.rows, W = x.cols;
    const cv::Mat mu_x = box(x);
    const cv::Mat sigma_x = box(x.mul(x)) - mu_x.mul(mu_x);
    cv::Mat padded;
    cv::copyMakeBorder(x, padded, 1, 1, 1, 1, cv::BORDER_REPLICATE);
    // y(i,j) = x(i-1,j), x(i+1,j), x(i,j-1), x(i,j+1): the reference's y[..., 0:h-2, 1:w-1],
    // y[..., 2:h, 1:w-1], y[..., 1:h-1, 0:w-2], y[..., 1:h-1, 2:w] of the padded image.
    const cv::Rect shifts[4] = {cv::Rect(1, 0, W, H), cv::Rect(1, 2, W, H), cv::Rect(0, 1, W, H),
                                cv::Rect(2, 1, W, H)};
    for (const cv::Rect& roi : shifts) {
      const cv::Mat y = padded(roi).clone();
      const cv::Mat mu_y = box(y);
      const cv::Mat sigma_y = box(y.mul(y)) - mu_y.mul(mu_y);
      const cv::Mat sigma_xy = box(x.mul(y)) - mu_x.mul(mu_y);
      const cv::Mat num = (2.f * mu_x.mul(mu_y) + c1).mul(2.f * sigma_xy + c2);
      const cv::Mat den = (mu_x.mul(mu_x) + mu_y.mul(mu_y) + c1).mul(sigma_x + sigma_y + c2);
      const cv::Mat ssim = avg_pool(num / den, s);
      cv::Mat above;
      cv::compare(ssim, threshold, above, cv::CMP_GT);
      // The pooled map is floor(s*h/s) = h rows; guard anyway.
      mask &= above(cv::Rect(0, 0, image.cols, image.rows));
    }
  }
  return mask;
}

std::vector<NamedMask> middlebury_detail_regions(const cv::Mat& nocc_mask,
                                                 const cv::Mat& left_image, char res) {
  const MiddleburyRegions r = middlebury_regions(nocc_mask);
  return {{"occ", r.occ}, {"noc", r.noc}, {"textureless", textureless_mask(left_image, res)}};
}

}  // namespace defom::eval
