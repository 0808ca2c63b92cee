#include "run/infer.h"

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <iomanip>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <sstream>
#include <stdexcept>

#include "geometry/calib.h"
#include "geometry/confidence.h"
#include "geometry/depth.h"
#include "geometry/rectify.h"
#include "io/formats.h"
#include "util/atomic_file.h"
#include "util/clock.h"
#include "viz/visualize.h"

namespace defom::run {

namespace fs = std::filesystem;

namespace {

bool is_image(const fs::path& p) {
  auto ext = p.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), ::tolower);
  return ext == ".png" || ext == ".jpg" || ext == ".jpeg" || ext == ".ppm" || ext == ".bmp" ||
         ext == ".tif" || ext == ".tiff";
}

std::vector<std::string> expand_one(const std::string& spec) {
  std::vector<std::string> files;
  if (fs::is_directory(spec)) {
    for (const auto& e : fs::directory_iterator(spec)) {
      if (e.is_regular_file() && is_image(e.path())) files.push_back(e.path().string());
    }
  } else if (spec.find_first_of("*?[") != std::string::npos) {
    std::vector<cv::String> found;
    cv::glob(spec, found, false);
    for (const auto& f : found) files.push_back(f);
  } else {
    if (!fs::exists(spec)) throw std::invalid_argument(spec + ": no such file");
    files.push_back(spec);
  }
  std::sort(files.begin(), files.end());
  if (files.empty()) throw std::invalid_argument(spec + ": no images found");
  return files;
}

}  // namespace

std::vector<StereoPair> expand_pairs(const std::string& left, const std::string& right) {
  auto l = expand_one(left), r = expand_one(right);
  if (l.size() != r.size()) {
    throw std::invalid_argument("found " + std::to_string(l.size()) + " left image(s) in '" + left +
                                "' but " + std::to_string(r.size()) + " right image(s) in '" +
                                right + "'");
  }
  std::vector<StereoPair> pairs;
  for (size_t i = 0; i < l.size(); ++i) pairs.push_back({l[i], r[i]});
  return pairs;
}

namespace {

// `path` as given for one pair; for several, the file name prefixed by the frame's stem.
std::string frame_path(const std::string& path, const std::string& stem, bool several) {
  if (!several) return path;
  const fs::path p(path);
  return (p.parent_path() / (stem + "_" + p.filename().string())).string();
}

std::string with_suffix(const std::string& path, const std::string& suffix,
                        const std::string& ext) {
  fs::path p(path);
  const std::string stem = p.stem().string();
  return (p.parent_path() / (stem + suffix + ext)).string();
}

std::string lower_ext(const std::string& path) {
  auto e = fs::path(path).extension().string();
  std::transform(e.begin(), e.end(), e.begin(), ::tolower);
  return e;
}

void check_options(const InferOptions& o) {
  const CameraConfig& c = o.camera;
  const bool geometry = !o.depth.empty() || !o.cloud.empty() || !o.cloud_preview.empty() ||
                        o.raw_frame || !o.save_rectified.empty();
  if (geometry && c.calib.empty())
    throw std::invalid_argument(
        "--depth, --cloud, --cloud-preview, --raw-frame and --save-rectified need --calib (the "
        "focal length and baseline)");
  for (const auto& d : o.depth) {
    const auto e = lower_ext(d);
    if (e != ".pfm" && e != ".png")
      throw std::invalid_argument("--depth " + d + ": expected a .pfm or .png file name");
  }
  if (!o.cloud.empty() && lower_ext(o.cloud) != ".ply")
    throw std::invalid_argument("--cloud " + o.cloud + ": expected a .ply file name");
  if (!o.cloud_preview.empty() && lower_ext(o.cloud_preview) != ".png")
    throw std::invalid_argument("--cloud-preview " + o.cloud_preview + ": expected a .png");
  if (c.min_confidence > 0 && !c.confidence)
    throw std::invalid_argument("--min-confidence needs --confidence");
  if (c.max_depth > 0 && c.max_depth <= c.min_depth)
    throw std::invalid_argument("--max-depth must be larger than --min-depth");
  if (!(c.lr_tau >= 0)) throw std::invalid_argument("--lr-tau must be >= 0");
}

std::string format_duration(double s) {
  const long t = static_cast<long>(std::lround(s));
  std::ostringstream o;
  if (t >= 3600) o << t / 3600 << "h";
  if (t >= 60) o << (t / 60) % 60 << "m";
  o << t % 60 << "s";
  return o.str();
}

void write_rectified_json(const std::string& path, const geom::RectifiedIntrinsics& in,
                          const std::string& source, bool passthrough) {
  nlohmann::json j;
  j["fx"] = in.fx, j["fy"] = in.fy, j["cx0"] = in.cx0, j["cx1"] = in.cx1, j["cy"] = in.cy;
  j["doffs"] = in.doffs();
  j["baseline"] = in.baseline_m;
  j["baseline_units"] = "m";
  j["calibration_units"] = in.units;
  j["width"] = in.size.width, j["height"] = in.size.height;
  j["calibration"] = source;
  j["passthrough"] = passthrough;
  j["depth"] = "Z = fx * baseline / (d + doffs), metres";
  util::write_file_atomic(path, j.dump(2) + "\n");
}

}  // namespace

std::vector<InferResult> run_inference(const infer::Predictor& predictor,
                                       const std::vector<StereoPair>& pairs,
                                       const InferOptions& opts, std::ostream& log) {
  check_options(opts);
  const bool several = pairs.size() > 1;
  const bool single_file = !several && fs::path(opts.out).extension() == ".pfm";
  std::optional<geom::StereoCalibration> calib;
  std::unique_ptr<geom::Rectifier> rectifier;  // built once, on the first frame's size
  if (!opts.camera.calib.empty()) {
    calib = geom::load_calibration(opts.camera.calib);
    log << "calibration: " << geom::to_string(calib->format) << " (" << calib->source << "), "
        << (calib->is_rectified ? "already rectified"
                                : std::string(geom::to_string(calib->model)) +
                                      " model, rectified "
                                      "with OpenCV")
        << "\n";
  }
  std::vector<InferResult> results;
  const double t_start = util::monotonic_seconds();
  for (size_t i = 0; i < pairs.size(); ++i) {
    const auto& p = pairs[i];
    const std::string stem = fs::path(p.left).stem().string();
    auto left = io::read_image_rgb(p.left);
    auto right = io::read_image_rgb(p.right);
    if (left.size() != right.size()) {
      throw std::invalid_argument(p.left + " and " + p.right + ": the images differ in size (" +
                                  std::to_string(left.cols) + "x" + std::to_string(left.rows) +
                                  " vs " + std::to_string(right.cols) + "x" +
                                  std::to_string(right.rows) + ")");
    }
    InferResult r;
    geom::RectifiedIntrinsics intr;
    if (calib) {
      if (!rectifier) {
        rectifier =
            std::make_unique<geom::Rectifier>(*calib, left.size(), opts.camera.rectify_alpha);
        const auto& in = rectifier->intrinsics();
        log << "rectified rig: fx " << in.fx << " px, cx0 " << in.cx0 << ", cx1 " << in.cx1
            << " (doffs " << in.doffs() << "), cy " << in.cy << ", baseline " << in.baseline_m
            << " m\n";
        if (in.baseline_m > 5)
          log << "warning: a baseline of " << in.baseline_m << " m: is the calibration's T in "
              << "millimetres or board squares? (OpenCV files: add `units: mm`)\n";
        if (!opts.save_rectified.empty()) {
          const std::string j = (fs::path(opts.save_rectified) / "rectified.json").string();
          write_rectified_json(j, in, calib->source, rectifier->passthrough());
          r.extra.push_back(j);
        }
      }
      cv::Mat lr, rr;
      rectifier->rectify(left, right, lr, rr);
      left = lr, right = rr;
      intr = rectifier->intrinsics();
      if (!opts.save_rectified.empty()) {
        for (const auto& [img, tag] :
             {std::pair{&left, "_left_rect.png"}, {&right, "_right_rect.png"}}) {
          const std::string path = (fs::path(opts.save_rectified) / (stem + tag)).string();
          io::write_image_rgb(path, *img);
          r.extra.push_back(path);
        }
      }
    }
    if (opts.scale != 1.0) {
      const int interp = opts.scale < 1.0 ? cv::INTER_AREA : cv::INTER_LINEAR;
      cv::resize(left, left, cv::Size(), opts.scale, opts.scale, interp);
      cv::resize(right, right, cv::Size(), opts.scale, opts.scale, interp);
      intr = intr.scaled(opts.scale);
      intr.size = left.size();
    }
    const double t0 = util::monotonic_seconds();
    auto disp = predictor.predict(left, right, p.left);
    const double t1 = util::monotonic_seconds();
    std::optional<geom::LRConsistency> lr;
    if (opts.camera.confidence) {
      cv::Mat lm, rm;
      geom::mirror_swap(left, right, lm, rm);
      const cv::Mat dr = geom::right_disparity_from_mirrored(predictor.predict(lm, rm, p.right));
      lr = geom::lr_consistency(disp, dr, opts.camera.lr_tau);
      r.lr_seconds = util::monotonic_seconds() - t1;
    }
    r.seconds = util::monotonic_seconds() - t0;
    if (single_file) {
      r.pfm = opts.out;
    } else {
      r.pfm = (fs::path(opts.out) / (stem + "_disp.pfm")).string();
    }
    io::write_pfm(r.pfm, disp);
    if (opts.write_png) {
      r.png = fs::path(r.pfm).replace_extension(".png").string();
      const float max_disp = opts.max_disp > 0 ? opts.max_disp : viz::auto_max_disparity(disp);
      viz::write_disparity_png_color(r.png, disp, max_disp);
    }
    if (lr) {
      const std::string c = with_suffix(r.pfm, "_conf", ".pfm");
      io::write_pfm(c, lr->confidence);
      cv::Mat c8;
      lr->confidence.convertTo(c8, CV_8U, 255.0);
      io::write_png(with_suffix(r.pfm, "_conf", ".png"), c8);
      io::write_png(with_suffix(r.pfm, "_occ", ".png"), lr->occlusion);
      r.extra.insert(r.extra.end(),
                     {c, with_suffix(r.pfm, "_conf", ".png"), with_suffix(r.pfm, "_occ", ".png")});
    }
    if (calib) {
      const cv::Mat depth = geom::depth_from_disparity(disp, intr);
      cv::Mat raw_depth;
      if (opts.raw_frame) {
        cv::Mat full = depth;
        if (full.size() != rectifier->image_size())
          cv::resize(depth, full, rectifier->image_size(), 0, 0, cv::INTER_NEAREST);
        raw_depth = rectifier->depth_to_raw_left(full);
      }
      for (const auto& d : opts.depth) {
        const std::string path = frame_path(d, stem, several);
        const bool pfm = lower_ext(path) == ".pfm";
        auto write = [&](const std::string& out, const cv::Mat& z) {
          if (pfm) {
            io::write_pfm(out, z);
          } else {
            geom::write_depth_png16(out, z);
          }
          r.extra.push_back(out);
        };
        write(path, depth);
        // One colour picture per name (z.pfm and z.png share z_color.png).
        const std::string color = with_suffix(path, "_color", ".png");
        if (std::find(r.extra.begin(), r.extra.end(), color) == r.extra.end()) {
          viz::write_depth_png_color(color, depth, opts.camera.min_depth, opts.camera.max_depth);
          r.extra.push_back(color);
        }
        if (opts.raw_frame) write(with_suffix(path, "_raw", lower_ext(path)), raw_depth);
      }
      if (!opts.cloud.empty() || !opts.cloud_preview.empty()) {
        geom::CloudFilter f;
        f.min_depth = opts.camera.min_depth, f.max_depth = opts.camera.max_depth;
        f.min_confidence = opts.camera.min_confidence;
        const auto cloud =
            geom::make_point_cloud(depth, intr, left, lr ? lr->confidence : cv::Mat(), f);
        if (!opts.cloud.empty()) {
          const std::string path = frame_path(opts.cloud, stem, several);
          geom::write_ply(path, cloud);
          r.extra.push_back(path + " (" + std::to_string(cloud.xyz.size()) + " points)");
        }
        if (!opts.cloud_preview.empty()) {
          const std::string path = frame_path(opts.cloud_preview, stem, several);
          io::write_png(path, geom::render_top_down(cloud));
          r.extra.push_back(path);
        }
      }
    }
    double mn, mx;
    cv::minMaxLoc(disp, &mn, &mx);
    const double elapsed = util::monotonic_seconds() - t_start;
    const double eta =
        elapsed / static_cast<double>(i + 1) * static_cast<double>(pairs.size() - i - 1);
    log << "[" << (i + 1) << "/" << pairs.size() << "] " << p.left << " (" << left.cols << "x"
        << left.rows << ") " << std::fixed << std::setprecision(2) << r.seconds << " s";
    if (lr) log << " (left-right check " << r.lr_seconds << " s of it)";
    log << ", disparity " << mn << ".." << mx << " -> " << r.pfm
        << (r.png.empty() ? "" : " + " + r.png);
    for (const auto& e : r.extra) log << " + " << e;
    if (several) log << "  ETA " << format_duration(eta);
    log << "\n" << std::flush;
    log.unsetf(std::ios::fixed);
    results.push_back(r);
  }
  return results;
}

}  // namespace defom::run
