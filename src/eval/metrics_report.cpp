// Metrics report formatting: the reference-style summary lines, JSON and the markdown table.
#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "eval/metrics.h"
#include "eval/metrics_internal.h"
#include "io/formats.h"

namespace defom::eval {

using detail::printf_string;

namespace {

// "0.5" -> "0.5", 1.0 -> "1", as used in JSON keys and table headers.
std::string threshold_key(double t) { return printf_string("%g", t); }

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
  for (std::size_t i = 0; i < s.bad_thresholds.size() && i < s.bad_counts.size(); ++i) {
    bad["bad" + threshold_key(s.bad_thresholds[i])] = s.bad_counts[i];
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

}  // namespace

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
  for (std::size_t i = 0; i < v.bad_thresholds.size() && i < v.bad.size(); ++i) {
    j["bad" + threshold_key(v.bad_thresholds[i])] = v.bad[i] * 100.0;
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
  // A Bad-N column for every threshold any set reports, increasing; "-" where a set has none.
  std::vector<double> thresholds;
  for (const DatasetSummary& s : summaries)
    for (double t : s.protocol.bad_thresholds)
      if (std::find(thresholds.begin(), thresholds.end(), t) == thresholds.end())
        thresholds.push_back(t);
  std::sort(thresholds.begin(), thresholds.end());
  std::string out = "| dataset | images | skipped | EPE";
  for (double t : thresholds) out += " | Bad" + threshold_key(t);
  out += " | D1 | RMS";
  for (int q : kQuantilePercents) out += " | A" + std::to_string(q);
  out += " |\n|---|---:|---:|---:";
  for (std::size_t i = 0; i < thresholds.size(); ++i) out += "|---:";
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
    for (double t : thresholds) {
      const auto& own = s.protocol.bad_thresholds;
      if (std::find(own.begin(), own.end(), t) == own.end()) {
        line += " | -";
        continue;
      }
      line += " | " + fmt_pct(get(rates, [t](const MetricValues& v) { return v.bad_at(t); }));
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

}  // namespace defom::eval
