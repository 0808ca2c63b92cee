// Synthetic stereo scenes with exact ground truth in the Scene Flow layout (synth.h).
#include "synth/synth.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <iomanip>
#include <limits>
#include <mutex>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <ostream>
#include <random>
#include <sstream>
#include <stdexcept>
#include <thread>

#include "io/formats.h"
#include "synth/synth_internal.h"
#include "util/atomic_file.h"
#include "util/clock.h"

namespace defom::synth {

using namespace detail;

namespace {

namespace fs = std::filesystem;

// The seed of one random stream of one scene: (seed, part, index, stream) hashed.
std::uint64_t scene_seed(std::uint64_t seed, SynthPart part, int index, int stream) {
  std::uint64_t h = splitmix64(seed);
  h = splitmix64(h ^ (static_cast<std::uint64_t>(part) + 1) * 0x100000001B3ULL);
  h = splitmix64(h ^ static_cast<std::uint64_t>(static_cast<std::uint32_t>(index)));
  return splitmix64(h ^ static_cast<std::uint64_t>(stream) * 0xD6E8FEB86659FD93ULL);
}

Frame frame_of(const SynthOptions& opts) {
  Frame f;
  f.h = opts.height;
  f.w = opts.width;
  f.max_disp = opts.max_disp;
  f.wd = f.w + static_cast<int>(std::ceil(opts.max_disp)) + 2;
  return f;
}

std::string pad4(int v) {
  char buf[16];
  std::snprintf(buf, sizeof(buf), "%04d", v);
  return buf;
}

const char* part_name(SynthPart p) {
  switch (p) {
    case SynthPart::ThingsTrain:
      return "FlyingThings3D TRAIN";
    case SynthPart::Monkaa:
      return "Monkaa";
    case SynthPart::Driving:
      return "Driving";
    case SynthPart::ThingsTest:
      return "FlyingThings3D TEST";
  }
  return "?";
}

// The marker generate_synthetic writes and synthetic_output_difference reads.
fs::path marker_path(const std::string& out) { return fs::path(out) / "defom_synth.json"; }

nlohmann::json marker_json(const SynthOptions& opts, const SynthCounts& n, bool complete) {
  nlohmann::json j;
  j["generator"] = "defom_synth";
  j["complete"] = complete;
  j["seed"] = opts.seed;
  j["height"] = opts.height;
  j["width"] = opts.width;
  j["max_disp"] = opts.max_disp;
  // Only when set: a set made before the option existed is the same set as one made without it.
  if (opts.disp_shift > 0) j["disp_shift"] = opts.disp_shift;
  j["photometric"] = opts.photometric;
  j["final_pass"] = opts.final_pass;
  j["integer_disparity"] = opts.integer_disparity;
  j["layout"] = opts.layout;
  j["rig"] = opts.rig;
  j["min_objects"] = opts.min_objects;
  j["max_objects"] = opts.max_objects;
  j["frames_per_sequence"] = opts.frames_per_sequence;
  j["texture_dir"] = opts.texture_dir;
  // Recorded so that a tree made before the Aloe pair was held out can be told apart (quickstart.sh
  // regenerates a tree without it).
  j["held_out_textures"] =
      std::vector<std::string>(std::begin(kSynthHeldOutTextures), std::end(kSynthHeldOutTextures));
  j["pairs"] = {{"FlyingThings3D/TRAIN", n.things_train},
                {"Monkaa", n.monkaa},
                {"Driving", n.driving},
                {"FlyingThings3D/TEST", n.things_test}};
  return j;
}

int resolve_threads(int threads) {
  return threads > 0 ? threads
                     : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
}

}  // namespace

// ---- public ------------------------------------------------------------------------------------

std::string SynthPair::image(const std::string& pass, const std::string& view) const {
  return sub + "/frames_" + pass + "pass/" + seq + "/" + view + "/" + frame + ".png";
}

std::string SynthPair::disparity(const std::string& view) const {
  return sub + "/disparity/" + seq + "/" + view + "/" + frame + ".pfm";
}

SynthCounts synthetic_counts(const SynthOptions& o) {
  auto bad = [](const std::string& what) { throw std::invalid_argument("synth: " + what); };
  if (o.train < 0 || o.test < 0) bad("negative pair count");
  if (o.height < 16 || o.width < 16) bad("image size must be at least 16x16");
  if (!(o.max_disp >= 4.0f) || o.max_disp > static_cast<float>(o.width)) {
    bad("max_disp must lie in [4, width]");
  }
  if (!(o.disp_shift >= 0.0f) || o.disp_shift > o.max_disp - 4.0f) {
    bad("disp_shift must lie in [0, max_disp - 4]");
  }
  if (o.min_objects < 0 || o.max_objects < o.min_objects || o.max_objects > 1000) {
    bad("need 0 <= min_objects <= max_objects <= 1000");
  }
  if (o.frames_per_sequence < 1) bad("frames_per_sequence must be >= 1");
  SynthCounts n;
  n.things_test = o.test;
  n.monkaa = o.monkaa;
  n.driving = o.driving;
  if (n.monkaa < 0 || n.driving < 0) {
    if (o.train > 0 && o.train < 3) {
      bad("train must be 0 or at least 3 (Scene Flow training needs FlyingThings3D, Monkaa and "
          "Driving pairs)");
    }
    const int automatic = o.train == 0 ? 0 : std::max(1, o.train / 10);
    if (n.monkaa < 0) n.monkaa = automatic;
    if (n.driving < 0) n.driving = automatic;
  }
  n.things_train = o.train - n.monkaa - n.driving;
  if (n.things_train < 0 || (o.train > 0 && n.things_train == 0)) {
    bad("monkaa + driving must leave at least one FlyingThings3D TRAIN pair of the " +
        std::to_string(o.train) + " training pairs");
  }
  return n;
}

std::vector<SynthPair> synthetic_layout(const SynthOptions& opts) {
  const SynthCounts n = synthetic_counts(opts);
  const int fps = opts.frames_per_sequence;
  std::vector<SynthPair> out;
  out.reserve(static_cast<std::size_t>(n.things_train + n.monkaa + n.driving + n.things_test));
  auto things = [&](SynthPart part, int count, const char* split, int per_letter) {
    for (int i = 0; i < count; ++i) {
      SynthPair p;
      p.part = part;
      p.index = i;
      p.sub = "FlyingThings3D";
      const int seq = i / fps;
      const int letter = std::min(seq / per_letter, 2);
      p.seq = std::string(split) + "/" + std::string(1, static_cast<char>('A' + letter)) + "/" +
              pad4(seq - letter * per_letter);
      p.frame = pad4(6 + i % fps);
      out.push_back(std::move(p));
    }
  };
  things(SynthPart::ThingsTrain, n.things_train, "TRAIN", 750);
  for (int i = 0; i < n.monkaa; ++i) {
    SynthPair p;
    p.part = SynthPart::Monkaa;
    p.index = i;
    p.sub = "Monkaa";
    p.seq = "synth_" + pad4(i / fps);
    p.frame = pad4(i % fps);
    out.push_back(std::move(p));
  }
  static const char* const kDriving[8] = {
      "15mm_focallength/scene_backwards/fast", "15mm_focallength/scene_backwards/slow",
      "15mm_focallength/scene_forwards/fast",  "15mm_focallength/scene_forwards/slow",
      "35mm_focallength/scene_backwards/fast", "35mm_focallength/scene_backwards/slow",
      "35mm_focallength/scene_forwards/fast",  "35mm_focallength/scene_forwards/slow"};
  for (int i = 0; i < n.driving; ++i) {
    SynthPair p;
    p.part = SynthPart::Driving;
    p.index = i;
    p.sub = "Driving";
    const int block = i / fps;  // blocks of fps frames go to the 8 folders in turn
    p.seq = kDriving[block % 8];
    p.frame = pad4((block / 8) * fps + i % fps + 1);
    out.push_back(std::move(p));
  }
  things(SynthPart::ThingsTest, n.things_test, "TEST", 50);
  return out;
}

std::vector<cv::Mat> load_synthetic_textures(const std::string& dir, int threads) {
  std::error_code ec;
  if (dir.empty() || !fs::is_directory(dir, ec)) return {};
  std::vector<std::string> files;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    std::string ext = e.path().extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(),
                   [](unsigned char ch) { return static_cast<char>(std::tolower(ch)); });
    const std::string name = e.path().filename().string();
    const bool held_out =
        std::any_of(std::begin(kSynthHeldOutTextures), std::end(kSynthHeldOutTextures),
                    [&](const char* h) { return name == h; });
    if ((ext == ".jpg" || ext == ".jpeg" || ext == ".png") && !held_out && e.is_regular_file(ec)) {
      files.push_back(e.path().string());
    }
  }
  std::sort(files.begin(), files.end());
  std::vector<cv::Mat> loaded(files.size());  // empty = skipped
  auto load = [&](std::size_t i) {
    cv::Mat bgr = cv::imread(files[i], cv::IMREAD_COLOR);
    if (bgr.empty() || bgr.rows < 64 || bgr.cols < 64) return;
    const int longest = std::max(bgr.rows, bgr.cols);
    if (longest > 512) {
      const double s = 512.0 / longest;
      cv::resize(bgr, bgr,
                 cv::Size(std::max(1, static_cast<int>(std::lround(bgr.cols * s))),
                          std::max(1, static_cast<int>(std::lround(bgr.rows * s)))),
                 0, 0, cv::INTER_AREA);
    }
    cv::Mat gray;
    cv::cvtColor(bgr, gray, cv::COLOR_BGR2GRAY);
    cv::Scalar mean, stddev;
    cv::meanStdDev(gray, mean, stddev);
    if (stddev[0] < 8.0) return;  // almost uniform: useless as a texture
    cv::cvtColor(bgr, loaded[i], cv::COLOR_BGR2RGB);
  };
  const int n = std::max(1, std::min(resolve_threads(threads), static_cast<int>(files.size())));
  std::vector<std::thread> pool;
  for (int t = 0; t < n; ++t) {
    pool.emplace_back([&, t]() {
      for (std::size_t i = static_cast<std::size_t>(t); i < files.size();
           i += static_cast<std::size_t>(n)) {
        try {
          load(i);
        } catch (const std::exception&) {
          loaded[i].release();  // an undecodable file is skipped like a too small one
        }
      }
    });
  }
  for (std::thread& t : pool) t.join();
  std::vector<cv::Mat> photos;
  for (cv::Mat& m : loaded) {
    if (!m.empty()) photos.push_back(std::move(m));
  }
  return photos;
}

SynthScene render_synthetic_scene(const SynthOptions& opts, SynthPart part, int index,
                                  const std::vector<cv::Mat>& photos) {
  synthetic_counts(opts);  // validates the options
  const Frame f = frame_of(opts);
  Rng rng(scene_seed(opts.seed, part, index, 0));
  // The shift has its own stream, so that a shifted set keeps the unshifted set's layouts.
  double shift = 0;
  if (opts.disp_shift > 0) {
    Rng srng(scene_seed(opts.seed, part, index, 2));
    shift = srng.uniform(0.0, opts.disp_shift);
    if (opts.integer_disparity) shift = std::floor(shift);
  }
  Frame laid_out = f;
  laid_out.max_disp = f.max_disp - shift;
  std::vector<Layer> layers = make_layers(rng, opts, part, laid_out);
  for (Layer& l : layers) l.a += shift;  // d = a + b x + c y: the whole scene nearer by `shift`
  for (Layer& l : layers) l.tex = make_texture(rng, photos, l.y1 - l.y0 + 1, l.x1 - l.x0 + 2);
  SynthScene s;
  render(layers, f, s);
  if (opts.photometric) {
    Rng prng(scene_seed(opts.seed, part, index, 1));
    photometric_jitter(prng, s.left);
    photometric_jitter(prng, s.right);
  }
  return s;
}

std::string synthetic_output_difference(const SynthOptions& opts) {
  const nlohmann::json want = marker_json(opts, synthetic_counts(opts), true);
  const fs::path marker = marker_path(opts.out);
  std::error_code ec;
  if (!fs::is_regular_file(marker, ec)) return "no " + marker.string();
  nlohmann::json got;
  try {
    got = nlohmann::json::parse(io::read_file_bytes(marker.string(), std::size_t(1) << 20));
  } catch (const std::exception& e) {
    return marker.string() + " is unreadable (" + e.what() + ")";
  }
  if (!got.is_object()) return marker.string() + " is not a JSON object";
  if (!got.contains("complete") || got["complete"] != true)
    return marker.string() + ": an unfinished generation";
  for (const auto& [key, value] : want.items()) {
    if (!got.contains(key)) {
      return marker.string() + ": no " + key +
             " recorded (made without it or by an older defom_synth)";
    }
    if (got[key] != value) {
      return marker.string() + ": " + key + " " + got[key].dump() + ", asked " + value.dump();
    }
  }
  for (const auto& [key, value] : got.items()) {
    if (!want.contains(key))
      return marker.string() + ": " + key + " " + value.dump() + ", not asked";
  }
  return "";
}

namespace {

// The list layout's files: pair i's split and its index there (generation order).
struct ListLayout {
  std::size_t n_train = 0;
  std::string path(std::size_t i, const char* what, const char* ext) const {
    char k[16];
    std::snprintf(k, sizeof k, "%06zu", i < n_train ? i : i - n_train);
    return std::string(i < n_train ? "train/" : "test/") + what + "/" + k + ext;
  }
};

// Refuses to write into a folder that already holds a set unless --overwrite is given and the
// set is defom_synth's (its marker is there); then removes the earlier set.
void clear_earlier_output(const SynthOptions& opts, bool list) {
  const fs::path out(opts.out);
  const fs::path marker = marker_path(opts.out);
  const std::vector<std::string> subs =
      list ? std::vector<std::string>{"train", "test", "train.txt", "test.txt", "rig"}
           : std::vector<std::string>{"FlyingThings3D", "Monkaa", "Driving", "rig"};
  std::error_code ec;
  bool existing = false;
  for (const std::string& sub : subs) existing = existing || fs::exists(out / sub, ec);
  if (!existing) return;
  if (!opts.overwrite) {
    throw std::runtime_error("synth: " + opts.out + " already holds a " +
                             (list ? "list layout" : "Scene Flow tree") +
                             "; pass --overwrite to replace an earlier defom_synth output");
  }
  if (!fs::is_regular_file(marker, ec)) {
    throw std::runtime_error("synth: refusing to overwrite " + opts.out + ": no " +
                             marker.string() + " (not written by defom_synth)");
  }
  for (const std::string& sub : subs) {
    fs::remove_all(out / sub, ec);
    if (ec) throw std::runtime_error("synth: cannot remove " + (out / sub).string());
  }
}

void write_rgb(const std::string& path, const cv::Mat& image) {
  cv::Mat u8;
  image.convertTo(u8, CV_8U);
  io::write_image_rgb(path, u8);
}

// One rendered pair's files. The list layout has one pass: the final one (what defom_eval's
// things evaluates) unless it is off; the Scene Flow tree has both passes and both disparities.
void write_pair(const SynthOptions& opts, const SynthPair& p, std::size_t i, const ListLayout* list,
                SynthScene& s) {
  const std::string root = opts.out + "/";
  const auto to_final_pass = [&] {
    Rng frng(scene_seed(opts.seed, p.part, p.index, 2));
    final_pass(frng, s.left, s.right);
  };
  if (list) {
    if (opts.final_pass) to_final_pass();
    write_rgb(root + list->path(i, "left", ".png"), s.left);
    write_rgb(root + list->path(i, "right", ".png"), s.right);
    io::write_pfm(root + list->path(i, "disparity", ".pfm"), s.disp_left);
    return;
  }
  write_rgb(root + p.image("clean", "left"), s.left);
  write_rgb(root + p.image("clean", "right"), s.right);
  io::write_pfm(root + p.disparity("left"), s.disp_left);
  io::write_pfm(root + p.disparity("right"), s.disp_right);
  if (opts.final_pass) {
    to_final_pass();
    write_rgb(root + p.image("final", "left"), s.left);
    write_rgb(root + p.image("final", "right"), s.right);
  }
}

// Renders and writes every pair on `threads` threads (the first error stops them all and is
// rethrown naming the pair); returns the disparity range of all pairs.
std::pair<float, float> render_pairs(const SynthOptions& opts, const std::vector<SynthPair>& pairs,
                                     const std::vector<cv::Mat>& photos, const ListLayout* list,
                                     std::ostream* progress, double t0) {
  const int threads =
      std::max(1, std::min(resolve_threads(opts.threads), static_cast<int>(pairs.size())));
  std::atomic<std::size_t> next{0}, done{0};
  std::atomic<bool> failed{false};
  std::exception_ptr error;
  std::mutex mu;
  float dmin = std::numeric_limits<float>::infinity();
  float dmax = -std::numeric_limits<float>::infinity();
  const std::size_t step = std::max<std::size_t>(1, pairs.size() / 20);
  auto work = [&]() {
    float lmin = std::numeric_limits<float>::infinity();
    float lmax = -std::numeric_limits<float>::infinity();
    while (!failed.load()) {
      const std::size_t i = next.fetch_add(1);
      if (i >= pairs.size()) break;
      const SynthPair& p = pairs[i];
      try {
        SynthScene s = render_synthetic_scene(opts, p.part, p.index, photos);
        for (const cv::Mat* d : {&s.disp_left, &s.disp_right}) {
          double lo = 0, hi = 0;
          cv::minMaxLoc(*d, &lo, &hi);
          lmin = std::min(lmin, static_cast<float>(lo));
          lmax = std::max(lmax, static_cast<float>(hi));
        }
        write_pair(opts, p, i, list, s);
      } catch (const std::exception& e) {
        std::lock_guard<std::mutex> lock(mu);
        if (!error) {
          error = std::make_exception_ptr(std::runtime_error(
              "synth: " + std::string(part_name(p.part)) + " pair " + std::to_string(p.index) +
              " (" + p.image("clean", "left") + "): " + e.what()));
        }
        failed.store(true);
        break;
      }
      const std::size_t k = done.fetch_add(1) + 1;
      if (progress && (k % step == 0 || k == pairs.size())) {
        const double sec = util::monotonic_seconds() - t0;
        std::lock_guard<std::mutex> lock(mu);
        *progress << "synth: " << k << "/" << pairs.size() << " pairs (" << (100 * k / pairs.size())
                  << "%), " << std::fixed << std::setprecision(1) << sec << " s"
                  << std::defaultfloat << std::endl;
      }
    }
    std::lock_guard<std::mutex> lock(mu);
    dmin = std::min(dmin, lmin);
    dmax = std::max(dmax, lmax);
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < threads; ++t) pool.emplace_back(work);
  work();
  for (std::thread& t : pool) t.join();
  if (error) std::rethrow_exception(error);
  return {dmin, dmax};
}

}  // namespace

SynthReport generate_synthetic(const SynthOptions& opts, std::ostream* progress) {
  const double t0 = util::monotonic_seconds();
  if (opts.out.empty()) throw std::invalid_argument("synth: no output folder given");
  const SynthCounts counts = synthetic_counts(opts);
  const std::vector<SynthPair> pairs = synthetic_layout(opts);
  const fs::path out(opts.out);
  const fs::path marker = marker_path(opts.out);
  if (opts.layout != "sceneflow" && opts.layout != "list")
    throw std::invalid_argument("synth: unknown layout '" + opts.layout +
                                "' (expected sceneflow or list)");
  const bool list = opts.layout == "list";
  clear_earlier_output(opts, list);
  util::write_file_atomic(marker.string(), marker_json(opts, counts, false).dump(2) + "\n");

  const std::vector<cv::Mat> photos = load_synthetic_textures(opts.texture_dir, opts.threads);
  if (progress) {
    *progress << "synth: " << pairs.size() << " pairs of " << opts.height << "x" << opts.width
              << " (" << counts.things_train << " FlyingThings3D TRAIN, " << counts.monkaa
              << " Monkaa, " << counts.driving << " Driving, " << counts.things_test
              << " FlyingThings3D TEST), "
              << (photos.empty() ? std::string("procedural textures only")
                                 : std::to_string(photos.size()) + " photographs as textures")
              << " -> " << opts.out << std::endl;
  }
  ListLayout layout;
  layout.n_train = static_cast<std::size_t>(counts.things_train + counts.monkaa + counts.driving);
  const auto [dmin, dmax] =
      render_pairs(opts, pairs, photos, list ? &layout : nullptr, progress, t0);
  if (list) {
    // The lists last: an interrupted generation leaves none.
    std::string train, test;
    for (std::size_t i = 0; i < pairs.size(); ++i) {
      (i < layout.n_train ? train : test) += layout.path(i, "left", ".png") + " " +
                                             layout.path(i, "right", ".png") + " " +
                                             layout.path(i, "disparity", ".pfm") + "\n";
    }
    util::write_file_atomic((out / "train.txt").string(), train);
    util::write_file_atomic((out / "test.txt").string(), test);
  }

  const std::size_t rig_files = opts.rig ? write_synthetic_rig(opts, progress) : 0;

  util::write_file_atomic(marker.string(), marker_json(opts, counts, true).dump(2) + "\n");
  SynthReport r;
  r.out = opts.out;
  r.things_train = counts.things_train;
  r.monkaa = counts.monkaa;
  r.driving = counts.driving;
  r.things_test = counts.things_test;
  r.textures = static_cast<int>(photos.size());
  r.files = pairs.size() * (list ? 3 : opts.final_pass ? 6 : 4) + rig_files;
  r.min_disp = pairs.empty() ? 0.0f : dmin;
  r.max_disp = pairs.empty() ? 0.0f : dmax;
  r.seconds = util::monotonic_seconds() - t0;
  return r;
}

}  // namespace defom::synth
