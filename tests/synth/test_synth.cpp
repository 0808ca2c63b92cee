// The synthetic Scene Flow generator (synth/synth.h): layout read by the Scene Flow readers,
// exact ground truth (left-right consistency and image correspondence), disparity range,
// determinism, photometric/final-pass differences, overwrite protection, option checks.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <set>
#include <sstream>

#include "data/datasets.h"
#include "data/datasets_test_util.h"
#include "io/formats.h"
#include "synth/synth.h"

namespace defom::synth {
namespace {

namespace fs = std::filesystem;
using data::testing::TempTree;
using namespace data;  // the set is read back with the data readers

SynthOptions tiny(const std::string& out) {
  SynthOptions o;
  o.out = out;
  o.train = 6;
  o.test = 3;
  o.height = 64;
  o.width = 128;
  o.max_disp = 24;
  o.seed = 7;
  return o;
}

std::string slurp(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

// Every regular file below root, relative, sorted.
std::vector<std::string> tree_files(const std::string& root) {
  std::vector<std::string> out;
  for (const auto& e : fs::recursive_directory_iterator(root)) {
    if (e.is_regular_file()) out.push_back(fs::relative(e.path(), root).string());
  }
  std::sort(out.begin(), out.end());
  return out;
}

float lerp_row(const cv::Mat& m, int y, double x, int ch) {
  const int i = static_cast<int>(std::floor(x));
  const double f = x - i;
  const int nch = m.channels();
  const float* p = m.ptr<float>(y);
  return static_cast<float>(p[i * nch + ch] * (1.0 - f) + p[(i + 1) * nch + ch] * f);
}

TEST(Synth, LayoutNamesFollowSceneFlow) {
  SynthOptions o = tiny("/x");
  o.train = 40;
  o.test = 12;
  const auto pairs = synthetic_layout(o);
  ASSERT_EQ(pairs.size(), 52u);
  const SynthCounts n = synthetic_counts(o);
  EXPECT_EQ(n.things_train, 32);
  EXPECT_EQ(n.monkaa, 4);
  EXPECT_EQ(n.driving, 4);
  EXPECT_EQ(n.things_test, 12);
  EXPECT_EQ(pairs[0].image("clean", "left"),
            "FlyingThings3D/frames_cleanpass/TRAIN/A/0000/left/0006.png");
  EXPECT_EQ(pairs[13].image("final", "right"),
            "FlyingThings3D/frames_finalpass/TRAIN/A/0001/right/0009.png");
  EXPECT_EQ(pairs[13].disparity("left"), "FlyingThings3D/disparity/TRAIN/A/0001/left/0009.pfm");
  EXPECT_EQ(pairs[32].part, SynthPart::Monkaa);
  EXPECT_EQ(pairs[32].image("clean", "left"), "Monkaa/frames_cleanpass/synth_0000/left/0000.png");
  EXPECT_EQ(pairs[36].part, SynthPart::Driving);
  EXPECT_EQ(pairs[36].disparity("right"),
            "Driving/disparity/15mm_focallength/scene_backwards/fast/right/0001.pfm");
  EXPECT_EQ(pairs[40].part, SynthPart::ThingsTest);
  EXPECT_EQ(pairs[51].image("clean", "left"),
            "FlyingThings3D/frames_cleanpass/TEST/A/0001/left/0007.png");
  // Every path is unique.
  std::set<std::string> unique;
  for (const auto& p : pairs) unique.insert(p.image("clean", "left"));
  EXPECT_EQ(unique.size(), pairs.size());
  // Driving: blocks of frames_per_sequence frames go to the 8 folders in turn.
  o.train = 200;
  o.driving = 90;
  o.monkaa = 10;
  const auto many = synthetic_layout(o);
  std::set<std::string> driving;
  for (const auto& p : many) {
    if (p.part == SynthPart::Driving) driving.insert(p.image("clean", "left"));
  }
  EXPECT_EQ(driving.size(), 90u);
  EXPECT_TRUE(driving.count(
      "Driving/frames_cleanpass/15mm_focallength/scene_backwards/fast/left/0011.png"));
}

TEST(Synth, InvalidOptionsAreRejected) {
  SynthOptions o = tiny("/x");
  o.train = 2;
  EXPECT_THROW(synthetic_counts(o), std::invalid_argument);
  o = tiny("/x");
  o.max_disp = 1;
  EXPECT_THROW(synthetic_counts(o), std::invalid_argument);
  o = tiny("/x");
  o.monkaa = 3;
  o.driving = 3;
  EXPECT_THROW(synthetic_counts(o), std::invalid_argument);
  o = tiny("/x");
  o.height = 8;
  EXPECT_THROW(synthetic_counts(o), std::invalid_argument);
  o = tiny("/x");
  o.min_objects = 5;
  o.max_objects = 4;
  EXPECT_THROW(synthetic_counts(o), std::invalid_argument);
  o = tiny("");
  EXPECT_THROW(generate_synthetic(o), std::invalid_argument);
  o = tiny("/x");
  o.train = 0;  // TEST only is fine
  EXPECT_EQ(synthetic_counts(o).things_train, 0);
}

TEST(Synth, TreeIsListedByTheSceneFlowReaders) {
  TempTree t;
  const SynthOptions o = tiny(t.path("Synthetic"));
  std::ostringstream progress;
  const SynthReport r = generate_synthetic(o, &progress);
  EXPECT_EQ(r.things_train, 4);
  EXPECT_EQ(r.monkaa, 1);
  EXPECT_EQ(r.driving, 1);
  EXPECT_EQ(r.things_test, 3);
  EXPECT_EQ(r.files, 9u * 6u);
  EXPECT_NE(progress.str().find("9/9 pairs"), std::string::npos) << progress.str();
  for (const SynthPair& p : synthetic_layout(o)) {
    for (const char* pass : {"clean", "final"}) {
      for (const char* view : {"left", "right"}) {
        EXPECT_TRUE(io::file_exists(o.out + "/" + p.image(pass, view))) << p.image(pass, view);
      }
    }
    for (const char* view : {"left", "right"}) {
      EXPECT_TRUE(io::file_exists(o.out + "/" + p.disparity(view))) << p.disparity(view);
    }
  }
  EXPECT_EQ(tree_files(o.out).size(), 9u * 6u + 1u);  // + defom_synth.json
  EXPECT_NE(slurp(o.out + "/defom_synth.json").find("\"complete\": true"), std::string::npos);
  EXPECT_NE(slurp(o.out + "/defom_synth.json").find("\"held_out_textures\""), std::string::npos);

  // Training: FlyingThings3D TRAIN + Monkaa + Driving, clean then final.
  const auto train = make_sceneflow(o.out);
  ASSERT_EQ(train->size(), 12u);
  for (std::size_t i = 0; i < train->size(); ++i) {
    EXPECT_FALSE(train->sample(i).disp_right.empty());
    EXPECT_EQ(train->sample(i).encoding, DispEncoding::Pfm);
  }
  EXPECT_EQ(make_sceneflow(o.out, "clean")->size(), 6u);
  // TEST split and the "things" evaluation (validation subset = every image when n <= 400).
  EXPECT_EQ(make_sceneflow(o.out, "", Split::Test)->size(), 6u);
  EXPECT_EQ(make_things_test(o.out)->size(), 3u);
  EXPECT_EQ(make_things_test(o.out, "clean", false)->size(), 3u);
  DataConfig data;
  data.roots["sceneflow"] = o.out;
  EXPECT_EQ(make_eval_dataset("things", data)->size(), 3u);
  EXPECT_EQ(make_training_mix({"sceneflow"}, {2}, data)->size(), 24u);

  // Decoding through the reader: sizes, dense valid ground truth of both views.
  const StereoSample s = train->load(5);
  EXPECT_EQ(s.left.size(), cv::Size(128, 64));
  EXPECT_EQ(s.right.size(), cv::Size(128, 64));
  ASSERT_EQ(s.disp.size(), cv::Size(128, 64));
  ASSERT_EQ(s.disp_right.size(), cv::Size(128, 64));
  EXPECT_EQ(cv::countNonZero(s.valid), 64 * 128);
}

TEST(Synth, ThingsSubsetKeeps400OfMoreTestImages) {
  TempTree t;
  SynthOptions o = tiny(t.path("S"));
  o.train = 0;
  o.test = 401;
  o.height = 16;
  o.width = 32;
  o.max_disp = 8;
  o.min_objects = 0;
  o.max_objects = 2;
  generate_synthetic(o);
  EXPECT_EQ(make_things_test(o.out)->size(), 400u);
  EXPECT_EQ(make_things_test(o.out, "final", false)->size(), 401u);
}

// Checks the exactness of one rendered scene: for every right pixel xr with disparity dR whose
// correspondent x = xr + dR is visible in the left view (the left pixels floor(x) and floor(x) + 1
// show the layer the right pixel shows), the left disparity interpolated at x is dR and the right
// image at xr is the left image interpolated at x: within `tol` for the given images (float
// renders: rounding only; 8-bit files: 1 grey level). Returns the number of pixels checked.
long check_right_to_left(const SynthScene& s, const cv::Mat& l, const cv::Mat& r, const cv::Mat& dl,
                         const cv::Mat& dr, double tol, const std::string& what) {
  long checked = 0, bad_disp = 0, bad_image = 0;
  double worst = 0;
  for (int y = 0; y < r.rows; ++y) {
    for (int xr = 0; xr < r.cols; ++xr) {
      const float d = dr.at<float>(y, xr);
      const double x = xr + static_cast<double>(d);
      const int i = static_cast<int>(std::floor(x));
      if (i + 1 > r.cols - 1) continue;  // correspondent outside the left image
      const int id = s.layer_right.at<int>(y, xr);
      if (s.layer_left.at<int>(y, i) != id || s.layer_left.at<int>(y, i + 1) != id) continue;
      ++checked;
      // A linear plane interpolated linearly: exact up to float rounding.
      if (std::abs(lerp_row(dl, y, x, 0) - d) > 1e-4) ++bad_disp;
      for (int k = 0; k < 3; ++k) {
        const double e = std::abs(r.at<cv::Vec3f>(y, xr)[k] - lerp_row(l, y, x, k));
        worst = std::max(worst, e);
        if (e > tol) ++bad_image;
      }
    }
  }
  EXPECT_EQ(bad_disp, 0) << what;
  EXPECT_EQ(bad_image, 0) << what << ": worst " << worst;
  return checked;
}

// The files hold the in-memory render (8-bit rounded images, bit-exact disparities), and both are
// exact in the sense of check_right_to_left, for every part (slanted planes included).
TEST(Synth, GroundTruthIsExactRightToLeft) {
  TempTree t;
  SynthOptions o = tiny(t.path("S"));
  o.photometric = false;
  o.train = 9;
  o.monkaa = 2;
  o.driving = 3;
  o.final_pass = false;
  generate_synthetic(o);
  const auto photos = load_synthetic_textures(o.texture_dir);
  for (const SynthPair& p : synthetic_layout(o)) {
    const std::string what = p.image("clean", "left");
    const SynthScene s = render_synthetic_scene(o, p.part, p.index, photos);
    const cv::Mat l = io::read_image_rgb(o.out + "/" + p.image("clean", "left"));
    const cv::Mat r = io::read_image_rgb(o.out + "/" + p.image("clean", "right"));
    const cv::Mat dl = io::read_pfm(o.out + "/" + p.disparity("left"));
    const cv::Mat dr = io::read_pfm(o.out + "/" + p.disparity("right"));
    cv::Mat rounded;
    s.left.convertTo(rounded, CV_8U);
    rounded.convertTo(rounded, CV_32F);
    EXPECT_EQ(cv::norm(rounded, l, cv::NORM_INF), 0.0) << what;
    s.right.convertTo(rounded, CV_8U);
    rounded.convertTo(rounded, CV_32F);
    EXPECT_EQ(cv::norm(rounded, r, cv::NORM_INF), 0.0) << what;
    EXPECT_EQ(std::memcmp(s.disp_left.data, dl.data, dl.total() * sizeof(float)), 0) << what;
    EXPECT_EQ(std::memcmp(s.disp_right.data, dr.data, dr.total() * sizeof(float)), 0) << what;
    EXPECT_GT(check_right_to_left(s, s.left, s.right, s.disp_left, s.disp_right, 1e-2, what),
              l.total() / 2)
        << what;
    EXPECT_GT(check_right_to_left(s, l, r, dl, dr, 1.0 + 1e-3, what + " (files)"), l.total() / 2)
        << what;
  }
}

// The same over many more scenes, in memory.
TEST(Synth, GroundTruthIsExactOverManyScenes) {
  SynthOptions o = tiny("/unused");
  o.photometric = false;
  o.seed = 1234;
  const auto photos = load_synthetic_textures(o.texture_dir);
  for (const SynthPart part : {SynthPart::ThingsTrain, SynthPart::Monkaa, SynthPart::Driving}) {
    long checked = 0;
    for (int i = 0; i < 25; ++i) {
      const SynthScene s = render_synthetic_scene(o, part, i, photos);
      checked += check_right_to_left(
          s, s.left, s.right, s.disp_left, s.disp_right, 1e-2,
          "part " + std::to_string(static_cast<int>(part)) + " scene " + std::to_string(i));
    }
    EXPECT_GT(checked, 25L * o.height * o.width / 2);
  }
}

// With integer disparities every left pixel x maps onto the right pixel x - d: where that pixel
// shows the same surface (right disparity == d), the images agree exactly.
TEST(Synth, GroundTruthIsExactLeftToRightWithIntegerDisparities) {
  TempTree t;
  SynthOptions o = tiny(t.path("S"));
  o.photometric = false;
  o.integer_disparity = true;
  o.final_pass = false;
  generate_synthetic(o);
  for (const SynthPair& p : synthetic_layout(o)) {
    const cv::Mat l = io::read_image_rgb(o.out + "/" + p.image("clean", "left"));
    const cv::Mat r = io::read_image_rgb(o.out + "/" + p.image("clean", "right"));
    const cv::Mat dl = io::read_pfm(o.out + "/" + p.disparity("left"));
    const cv::Mat dr = io::read_pfm(o.out + "/" + p.disparity("right"));
    long checked = 0, bad = 0, occluded = 0;
    for (int y = 0; y < l.rows; ++y) {
      for (int x = 0; x < l.cols; ++x) {
        const float d = dl.at<float>(y, x);
        ASSERT_EQ(d, std::round(d));
        const int xr = static_cast<int>(std::lround(x - d));
        if (xr < 0) continue;
        if (std::abs(dr.at<float>(y, xr) - d) > 1e-3) {
          ++occluded;
          EXPECT_GT(dr.at<float>(y, xr), d);  // only a nearer surface can hide it
          continue;
        }
        ++checked;
        if (l.at<cv::Vec3f>(y, x) != r.at<cv::Vec3f>(y, xr)) ++bad;
      }
    }
    EXPECT_GT(checked, l.rows * l.cols / 2) << p.image("clean", "left");
    EXPECT_EQ(bad, 0) << p.image("clean", "left");
  }
}

TEST(Synth, DisparitiesArePositiveAndBelowMaxDisp) {
  TempTree t;
  SynthOptions o = tiny(t.path("S"));
  o.final_pass = false;
  o.train = 12;
  const SynthReport rep = generate_synthetic(o);
  EXPECT_GT(rep.min_disp, 0.0f);
  EXPECT_LT(rep.max_disp, o.max_disp);
  float lo = 1e9f, hi = -1e9f;
  for (const SynthPair& p : synthetic_layout(o)) {
    for (const char* view : {"left", "right"}) {
      const cv::Mat d = io::read_pfm(o.out + "/" + p.disparity(view));
      for (int y = 0; y < d.rows; ++y) {
        for (int x = 0; x < d.cols; ++x) {
          const float v = d.at<float>(y, x);
          ASSERT_TRUE(std::isfinite(v)) << p.disparity(view);
          lo = std::min(lo, v);
          hi = std::max(hi, v);
        }
      }
    }
  }
  EXPECT_GT(lo, 0.0f);
  EXPECT_LT(hi, o.max_disp);
  EXPECT_FLOAT_EQ(lo, rep.min_disp);
  EXPECT_FLOAT_EQ(hi, rep.max_disp);
  EXPECT_GT(hi - lo, 0.3f * o.max_disp);  // a real range, not one plane
}

// --disp-shift: each scene nearer by its own shift (no far background), every disparity still in
// (0, max_disp), the ground truth as exact as without it.
TEST(Synth, ShiftedScenesAreNearerAndStayBelowMaxDisp) {
  SynthOptions o = tiny("/unused");
  o.photometric = false;
  const auto photos = load_synthetic_textures(o.texture_dir);
  SynthOptions shifted = o;
  shifted.disp_shift = 16;
  // Unshifted, a scene's nearest-to-zero disparity is its background's: below 0.2 max_disp.
  const float far = 0.2f * o.max_disp;
  int near_scenes = 0, scenes = 0;
  for (const SynthPart part : {SynthPart::ThingsTrain, SynthPart::Monkaa, SynthPart::Driving}) {
    for (int i = 0; i < 12; ++i, ++scenes) {
      const std::string what =
          "part " + std::to_string(static_cast<int>(part)) + " scene " + std::to_string(i);
      double lo0, hi0, lo, hi;
      const SynthScene s0 = render_synthetic_scene(o, part, i, photos);
      cv::minMaxLoc(s0.disp_left, &lo0, &hi0);
      EXPECT_LT(lo0, far) << what;
      const SynthScene s = render_synthetic_scene(shifted, part, i, photos);
      for (const cv::Mat* d : {&s.disp_left, &s.disp_right}) {
        cv::minMaxLoc(*d, &lo, &hi);
        EXPECT_GT(lo, 0.0) << what;
        EXPECT_LT(hi, o.max_disp) << what;
      }
      cv::minMaxLoc(s.disp_left, &lo, &hi);
      if (lo > far) ++near_scenes;
      EXPECT_GT(check_right_to_left(s, s.left, s.right, s.disp_left, s.disp_right, 1e-2, what),
                s.left.total() / 2)
          << what;
    }
  }
  // A shift is uniform in [0, 16): above `far` (4.8) in ~70 % of the scenes, less what the
  // background adds; measured: 28 of 36.
  EXPECT_GE(near_scenes, scenes / 2) << near_scenes << " of " << scenes;
  shifted.disp_shift = o.max_disp - 3;
  EXPECT_THROW(synthetic_counts(shifted), std::invalid_argument);
  shifted.disp_shift = -1;
  EXPECT_THROW(synthetic_counts(shifted), std::invalid_argument);
}

// defom_synth --check (quickstart.sh asks it whether to make its set again).
TEST(Synth, AnOutputIsCurrentOnlyForTheOptionsThatMadeIt) {
  TempTree t;
  SynthOptions o = tiny(t.path("S"));
  o.train = 3;
  o.test = 1;
  o.final_pass = false;
  EXPECT_NE(synthetic_output_difference(o).find("no "), std::string::npos);
  generate_synthetic(o);
  EXPECT_EQ(synthetic_output_difference(o), "");
  o.threads = 1;  // not an option of the output
  EXPECT_EQ(synthetic_output_difference(o), "");
  const auto differs_in = [&](SynthOptions other, const std::string& key) {
    const std::string why = synthetic_output_difference(other);
    EXPECT_NE(why.find(key), std::string::npos) << "'" << why << "' should name " << key;
  };
  SynthOptions other = o;
  other.max_disp = 20;
  differs_in(other, "max_disp 24.0, asked 20.0");
  other = o;
  other.disp_shift = 4;
  differs_in(other, "disp_shift");  // not recorded when 0: asked, not found
  other = o;
  other.seed = 8;
  differs_in(other, "seed");
  other = o;
  other.train = 4;
  differs_in(other, "pairs");
  // A marker of an older defom_synth (no held-out list), an unfinished one, a corrupt one.
  const std::string marker = o.out + "/defom_synth.json";
  const std::string written = slurp(marker);
  nlohmann::json j = nlohmann::json::parse(written);
  j.erase("held_out_textures");
  std::ofstream(marker) << j.dump(2);
  differs_in(o, "no held_out_textures");
  j = nlohmann::json::parse(written);
  j["complete"] = false;
  std::ofstream(marker) << j.dump(2);
  differs_in(o, "unfinished");
  std::ofstream(marker) << written.substr(0, written.size() / 2);
  differs_in(o, "unreadable");
  std::ofstream(marker) << written;
  EXPECT_EQ(synthetic_output_difference(o), "");
  // Found, not asked: a shifted set is not the unshifted one.
  other = o;
  other.disp_shift = 4;
  other.overwrite = true;
  generate_synthetic(other);
  EXPECT_EQ(synthetic_output_difference(other), "");
  differs_in(o, "disp_shift 4.0, not asked");
}

TEST(Synth, SameSeedSameBytesWhateverTheThreadsDifferentSeedDiffers) {
  TempTree t;
  SynthOptions a = tiny(t.path("a"));
  a.threads = 1;
  SynthOptions b = tiny(t.path("b"));
  b.threads = 2;
  SynthOptions c = tiny(t.path("c"));
  c.seed = 8;
  generate_synthetic(a);
  generate_synthetic(b);
  generate_synthetic(c);
  const auto files = tree_files(a.out);
  ASSERT_EQ(files, tree_files(b.out));
  ASSERT_EQ(files, tree_files(c.out));
  std::size_t differing = 0;
  for (const std::string& f : files) {
    const std::string bytes = slurp(a.out + "/" + f);
    EXPECT_EQ(bytes, slurp(b.out + "/" + f)) << f;
    if (f != "defom_synth.json" && bytes != slurp(c.out + "/" + f)) ++differing;
  }
  EXPECT_EQ(differing, files.size() - 1);  // every image and disparity map changes
  // The in-memory renderer is what the files hold.
  const auto photos = load_synthetic_textures(a.texture_dir);
  const SynthScene s = render_synthetic_scene(a, SynthPart::ThingsTrain, 1, photos);
  const SynthPair p = synthetic_layout(a)[1];
  EXPECT_EQ(cv::norm(s.disp_left, io::read_pfm(a.out + "/" + p.disparity("left")), cv::NORM_INF),
            0.0);
}

TEST(Synth, PhotometricDifferencesAndFinalPassAreMild) {
  TempTree t;
  SynthOptions o = tiny(t.path("S"));
  generate_synthetic(o);  // photometric on, final pass on
  for (const SynthPair& p : synthetic_layout(o)) {
    const cv::Mat l = io::read_image_rgb(o.out + "/" + p.image("clean", "left"));
    const cv::Mat r = io::read_image_rgb(o.out + "/" + p.image("clean", "right"));
    const cv::Mat lf = io::read_image_rgb(o.out + "/" + p.image("final", "left"));
    const cv::Mat dl = io::read_pfm(o.out + "/" + p.disparity("left"));
    const cv::Mat dr = io::read_pfm(o.out + "/" + p.disparity("right"));
    double sum = 0;
    long n = 0;
    for (int y = 0; y < r.rows; ++y) {
      for (int xr = 0; xr < r.cols; ++xr) {
        const float d = dr.at<float>(y, xr);
        const double x = xr + static_cast<double>(d);
        if (x > r.cols - 1.001 || std::abs(lerp_row(dl, y, x, 0) - d) > 1e-3) continue;
        for (int k = 0; k < 3; ++k)
          sum += std::abs(r.at<cv::Vec3f>(y, xr)[k] - lerp_row(l, y, x, k));
        n += 3;
      }
    }
    ASSERT_GT(n, 0);
    const double mad = sum / n;
    EXPECT_GT(mad, 0.3) << p.image("clean", "left");  // the views do differ photometrically
    EXPECT_LT(mad, 30.0) << p.image("clean", "left");
    // The final pass is the clean one, blurred and noisier: much closer to it than to the
    // clean image of the right view (itself the same scene, shifted).
    const double final_diff = cv::norm(l, lf, cv::NORM_L1) / (3.0 * l.total());
    const double other_diff = cv::norm(r, lf, cv::NORM_L1) / (3.0 * l.total());
    EXPECT_GT(final_diff, 0.3) << p.image("final", "left");
    EXPECT_LT(final_diff, 0.75 * other_diff) << p.image("final", "left");
    EXPECT_LT(final_diff, 40.0) << p.image("final", "left");
  }
}

TEST(Synth, ProceduralTexturesWithoutPhotos) {
  TempTree t;
  SynthOptions o = tiny(t.path("S"));
  o.texture_dir = t.path("no_such_folder");
  o.train = 3;
  o.test = 0;
  const SynthReport r = generate_synthetic(o);
  EXPECT_EQ(r.textures, 0);
  const cv::Mat l = io::read_image_rgb(o.out + "/" + synthetic_layout(o)[0].image("clean", "left"));
  cv::Scalar mean, stddev;
  cv::meanStdDev(l, mean, stddev);
  EXPECT_GT(stddev[0], 5.0);  // textured, not flat
}

// The Aloe pair is the quickstart's real-image test: never a texture, whatever else the folder has.
TEST(Synth, TheAloeEvaluationPairIsNotATexture) {
  TempTree t;
  const std::string dir = t.path("photos");
  fs::create_directories(dir);
  cv::Mat noise(96, 96, CV_8UC3);
  cv::randu(noise, cv::Scalar::all(0), cv::Scalar::all(255));
  for (const char* name : {"aloeL.jpg", "aloeR.jpg", "aloeGT.png", "aloe_other.png", "z.png"})
    ASSERT_TRUE(cv::imwrite(dir + "/" + name, noise)) << name;
  EXPECT_EQ(load_synthetic_textures(dir).size(), 2u);  // aloe_other.png and z.png
}

TEST(Synth, OverwriteOnlyAnEarlierSyntheticTree) {
  TempTree t;
  SynthOptions o = tiny(t.path("S"));
  o.final_pass = false;
  generate_synthetic(o);
  EXPECT_THROW(generate_synthetic(o), std::runtime_error);
  o.overwrite = true;
  o.train = 3;
  o.test = 1;
  generate_synthetic(o);
  EXPECT_EQ(tree_files(o.out).size(), 4u * 4u + 1u);  // no files left from the larger run
  EXPECT_EQ(make_sceneflow(o.out, "clean")->size(), 3u);
  // A tree defom_synth did not write is never deleted.
  t.mkdir("real/FlyingThings3D/frames_cleanpass");
  SynthOptions foreign = tiny(t.path("real"));
  foreign.overwrite = true;
  EXPECT_THROW(generate_synthetic(foreign), std::runtime_error);
  EXPECT_TRUE(t.exists("real/FlyingThings3D/frames_cleanpass"));
}

}  // namespace
}  // namespace defom::synth
