// defom_eval end to end on tiny fake dataset trees (the exact layouts the readers expect):
// evaluation of every benchmark set with a deterministic-filled RAFT-Stereo baseline, checked
// against metrics computed here from the written PFMs; submission files read back.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <memory>
#include <opencv2/imgcodecs.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "data/datasets_test_util.h"
#include "eval/submission.h"
#include "infer/predictor_test_util.h"
#include "io/formats.h"
#include "run/eval.h"

namespace fs = std::filesystem;
using defom::Config;
using defom::ModelConfig;
using defom::data::testing::TempTree;
using namespace defom::eval;
using namespace defom::run;
namespace infer = defom::infer;

namespace {

constexpr float kInf = std::numeric_limits<float>::infinity();

// A textured 8-bit BGR image (the right view is the same texture moved by `shift`).
cv::Mat textured(int h, int w, int seed, int shift) {
  cv::Mat m(h, w, CV_8UC3);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const int xs = x + shift;
      m.at<cv::Vec3b>(y, x) = cv::Vec3b(
          static_cast<uchar>((xs * xs * 7 + y * 13 + seed * 31 + (xs * y) % 17 * 5) % 256),
          static_cast<uchar>((xs * 11 + y * y * 3 + seed * 7 + (xs + y) % 13 * 9) % 256),
          static_cast<uchar>((xs * 5 + y * 17 + seed + (xs * 3 + y * 5) % 23 * 4) % 256));
    }
  return m;
}

// Offsets from the prediction, at least 0.2 px away from every threshold (1, 2, 3 px).
float offset_at(int y, int x, int seed) {
  static const float kOff[] = {-5.5f, -3.4f, -2.6f, -1.6f, -0.8f, -0.3f,
                               0.2f,  0.7f,  1.4f,  2.4f,  3.3f,  4.6f};
  return kOff[(y * 7 + x * 3 + seed) % 12];
}

ModelConfig baseline_model() {
  ModelConfig c;
  c.use_defom_context = false;
  c.use_defom_feature = false;
  c.depth_init = false;
  c.scale_update = false;
  return c;
}

// What the reference protocol says, written out independently of metrics.cpp.
struct Rule {
  enum Kind { kThings, kKitti, kMiddlebury, kEth3d } kind;
  bool valid(float gt) const {
    if (!std::isfinite(gt)) return false;
    switch (kind) {
      case kThings:
        return std::fabs(gt) < 192.0f;
      case kKitti:
        return gt > 0.0f;
      case kMiddlebury:
        return gt < 1000.0f;
      case kEth3d:
        return gt < 1024.0f;
    }
    return false;
  }
  double threshold() const { return kind == kKitti ? 3.0 : kind == kMiddlebury ? 2.0 : 1.0; }
  bool pooled() const { return kind == kThings || kind == kKitti; }
};

struct Item {
  std::string left_rel, right_rel;
  std::string stem;  // the evaluation's "<index>_<stem>" (index added when checking)
  cv::Mat gt;        // as the files decode it (KITTI quantised)
  // The sample's calibration file, where the tree has one (fx 0: none).
  double fx = 0, baseline_m = 0, doffs = 0;
};

// Tiny trees for every evaluation set, with ground truth = prediction + offsets.
class EvalTrees : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    tree_ = std::make_unique<TempTree>();
    infer::PredictorOptions po;
    po.fill_deterministic = true;
    predictor_ = std::make_unique<infer::Predictor>(
        defom::testing::predictor_config(baseline_model(), 2, 0), po);
    build();
  }
  static void TearDownTestSuite() {
    predictor_.reset();
    tree_.reset();
  }

  static cv::Mat predict_files(const std::string& left_rel, const std::string& right_rel) {
    return predictor_->predict(defom::io::read_image_rgb(tree_->path(left_rel)),
                               defom::io::read_image_rgb(tree_->path(right_rel)));
  }

  // Writes a pair and returns the prediction for it.
  static cv::Mat pair(const std::string& left_rel, const std::string& right_rel, int h, int w,
                      int seed) {
    EXPECT_TRUE(cv::imwrite(tree_->prepare(left_rel), textured(h, w, seed, 0)));
    EXPECT_TRUE(cv::imwrite(tree_->prepare(right_rel), textured(h, w, seed, 3)));
    return predict_files(left_rel, right_rel);
  }

  static cv::Mat gt_from(const cv::Mat& pred, int seed) {
    cv::Mat gt(pred.size(), CV_32FC1);
    for (int y = 0; y < gt.rows; ++y)
      for (int x = 0; x < gt.cols; ++x)
        gt.at<float>(y, x) = pred.at<float>(y, x) + offset_at(y, x, seed);
    return gt;
  }

  static void build() {
    int seed = 0;
    // FlyingThings3D TEST finalpass: 3 frames (< 400, so the validation subset keeps all).
    for (const char* rel : {"A/0000/left/0006", "A/0000/left/0007", "B/0001/left/0008"}) {
      const std::string r = rel;
      const std::string seq = r.substr(0, r.find("/left/"));
      const std::string frame = r.substr(r.rfind('/') + 1);
      const std::string base = "SceneFlow/FlyingThings3D/frames_finalpass/TEST/" + seq;
      Item it{base + "/left/" + frame + ".png", base + "/right/" + frame + ".png", frame, {}};
      const cv::Mat pred = pair(it.left_rel, it.right_rel, seed == 1 ? 61 : 64, 94, seed);
      it.gt = gt_from(pred, seed);
      // Invalid by |gt| >= 192 (both signs) and one non-finite value.
      it.gt.at<float>(1, 1) = 250.0f;
      it.gt.at<float>(2, 2) = -200.0f;
      it.gt.at<float>(3, 3) = kInf;
      tree_->pfm("SceneFlow/FlyingThings3D/disparity/TEST/" + seq + "/left/" + frame + ".pfm",
                 it.gt);
      items_["things"].push_back(it);
      ++seed;
    }
    // Something in TRAIN must not be evaluated.
    tree_->image("SceneFlow/FlyingThings3D/frames_finalpass/TRAIN/A/0000/left/0006.png");

    // KITTI 2015 / 2012 training (16-bit PNG / 256, 0 invalid) and testing.
    struct KittiSpec {
      const char* key;
      const char* root;
      const char* l;
      const char* r;
      const char* gt;
      int n;
    };
    for (const KittiSpec& k :
         {KittiSpec{"kitti15", "KITTI15", "image_2", "image_3", "disp_occ_0", 2},
          KittiSpec{"kitti12", "KITTI12", "colored_0", "colored_1", "disp_occ", 1}}) {
      for (int i = 0; i < k.n; ++i) {
        const std::string frame = "00000" + std::to_string(i) + "_10";
        const std::string base = std::string(k.root) + "/training/";
        Item it{base + k.l + "/" + frame + ".png", base + k.r + "/" + frame + ".png", frame, {}};
        const cv::Mat pred = pair(it.left_rel, it.right_rel, 64, i == 0 ? 94 : 96, seed);
        cv::Mat gt = gt_from(pred, seed);
        cv::Mat u16(gt.size(), CV_16UC1);
        for (int y = 0; y < gt.rows; ++y)
          for (int x = 0; x < gt.cols; ++x) {
            float g = gt.at<float>(y, x);
            if ((x + y) % 11 == 0 || g <= 0.0f) g = 0.0f;  // sparse: 0 = no ground truth
            const long q = std::lround(static_cast<double>(g) * 256.0);
            u16.at<std::uint16_t>(y, x) = static_cast<std::uint16_t>(std::min(q, 65535L));
            gt.at<float>(y, x) = static_cast<float>(u16.at<std::uint16_t>(y, x) / 256.0);
          }
        tree_->raw16(base + k.gt + "/" + frame + ".png", u16);
        it.gt = gt;
        if (i == 0 && std::string(k.key) == "kitti15") {
          // data_scene_flow_calib's file for frame 0 (frame 1 has none): 0.5 m baseline.
          tree_->text(base + "calib_cam_to_cam/000000.txt",
                      "S_rect_02: 9.400000e+01 6.400000e+01\n"
                      "P_rect_02: 70 0 47 0 0 70 32 0 0 0 1 0\n"
                      "P_rect_03: 70 0 47 -35 0 70 32 0 0 0 1 0\n");
          it.fx = 70, it.baseline_m = 0.5;
        }
        items_[k.key].push_back(it);
        ++seed;
        // The _11 frame of the pair is not listed.
        tree_->image(base + k.l + "/" + "00000" + std::to_string(i) + "_11.png");
        // Testing split (submission).
        const std::string tb = std::string(k.root) + "/testing/";
        pair(tb + k.l + "/" + frame + ".png", tb + k.r + "/" + frame + ".png", 64, 96, seed + 50);
      }
    }

    // MiddEval3 half resolution: two official scenes and one extra scene not in the list.
    for (const char* scene : {"Adiron", "Extra", "Jadeplant"}) {
      const std::string dir = std::string("Middlebury/MiddEval3/trainingH/") + scene;
      Item it{dir + "/im0.png", dir + "/im1.png", scene, {}};
      const cv::Mat pred = pair(it.left_rel, it.right_rel, 64, 94, seed);
      it.gt = gt_from(pred, seed);
      cv::Mat mask(it.gt.size(), CV_8UC1);
      for (int y = 0; y < mask.rows; ++y)
        for (int x = 0; x < mask.cols; ++x) {
          mask.at<uchar>(y, x) = (x % 5 == 0) ? 128 : 255;
          // Unknown (inf), and where the offset made the disparity non-positive (the sparse PFM
          // reader drops those; real MiddEval3 ground truth is positive).
          if ((x * 3 + y) % 17 == 0 || it.gt.at<float>(y, x) <= 0.0f) {
            it.gt.at<float>(y, x) = kInf;  // no ground truth
            mask.at<uchar>(y, x) = 0;
          }
        }
      it.gt.at<float>(4, 4) = 1500.0f;  // finite but >= 1000: invalid
      tree_->pfm(dir + "/disp0GT.pfm", it.gt);
      tree_->png8(dir + "/mask0nocc.png", mask);
      if (std::string(scene) == "Adiron") {  // the other scenes have no calib.txt
        tree_->text(dir + "/calib.txt",
                    "cam0=[80 0 47; 0 80 32; 0 0 1]\ncam1=[80 0 49.5; 0 80 32; 0 0 1]\n"
                    "doffs=2.5\nbaseline=150\nwidth=94\nheight=64\nndisp=32\n");
        it.fx = 80, it.baseline_m = 0.15, it.doffs = 2.5;
      }
      if (std::string(scene) != "Extra") items_["middlebury_H"].push_back(it);
      ++seed;
    }
    tree_->text("Middlebury/MiddEval3/official_train.txt", "Adiron\n\nJadeplant\n");
    pair("Middlebury/MiddEval3/testH/Australia/im0.png",
         "Middlebury/MiddEval3/testH/Australia/im1.png", 61, 94, 90);

    // ETH3D two-view training (+ GT folder) and testing.
    for (const char* scene : {"delivery_area_1l", "electro_1l"}) {
      Item it{std::string("ETH3D/two_view_training/") + scene + "/im0.png",
              std::string("ETH3D/two_view_training/") + scene + "/im1.png",
              scene,
              {}};
      const cv::Mat pred = pair(it.left_rel, it.right_rel, 64, 96, seed);
      it.gt = gt_from(pred, seed);
      for (int y = 0; y < it.gt.rows; ++y)
        for (int x = 0; x < it.gt.cols; ++x)
          if ((y == 5 && x % 7 == 0) || it.gt.at<float>(y, x) <= 0.0f) it.gt.at<float>(y, x) = kInf;
      it.gt.at<float>(6, 6) = 2000.0f;  // finite but >= 1024: invalid
      tree_->pfm(std::string("ETH3D/two_view_training_gt/") + scene + "/disp0GT.pfm", it.gt);
      if (std::string(scene) == "electro_1l") {
        tree_->text(std::string("ETH3D/two_view_training/") + scene + "/calib.txt",
                    "cam0=[60 0 48; 0 60 32; 0 0 1]\ncam1=[60 0 48; 0 60 32; 0 0 1]\ndoffs=0\n"
                    "baseline=60\nwidth=96\nheight=64\nndisp=64\n");
        it.fx = 60, it.baseline_m = 0.06;
      }
      items_["eth3d"].push_back(it);
      ++seed;
    }
    pair("ETH3D/two_view_testing/lakeside_1l/im0.png", "ETH3D/two_view_testing/lakeside_1l/im1.png",
         64, 94, 91);
  }

  // eval.datasets: the sets evaluated (eval.middlebury_res is the default H).
  static Config config(const std::vector<std::string>& datasets = {}) {
    Config cfg;
    cfg.model = baseline_model();
    cfg.data.datasets_root = tree_->root();
    cfg.eval.datasets = datasets;
    return cfg;
  }

  static std::unique_ptr<TempTree> tree_;
  static std::unique_ptr<infer::Predictor> predictor_;
  static std::map<std::string, std::vector<Item>> items_;
};

std::unique_ptr<TempTree> EvalTrees::tree_;
std::unique_ptr<infer::Predictor> EvalTrees::predictor_;
std::map<std::string, std::vector<Item>> EvalTrees::items_;

std::string slurp(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

}  // namespace

TEST_F(EvalTrees, EveryDatasetMatchesIndependentMetrics) {
  const std::string save = tree_->path("out/eval");
  EvalRunOptions ro;
  ro.json_out = tree_->path("out/eval.json");
  ro.evaluate.save_dir = save;
  std::ostringstream log;
  ro.evaluate.log = &log;
  const auto doc = run_evaluation(
      *predictor_, config({"things", "kitti12", "kitti15", "middlebury", "eth3d"}), ro, log);

  // The JSON file holds the returned document.
  EXPECT_EQ(nlohmann::json::parse(slurp(ro.json_out)), doc);
  // Per-image lines name the protocol's threshold as written (KITTI Bad3, ETH3D Bad1).
  EXPECT_NE(log.str().find(", Bad3 "), std::string::npos) << log.str();
  EXPECT_NE(log.str().find(", Bad1 "), std::string::npos) << log.str();
  EXPECT_EQ(log.str().find(", Bad3.0000"), std::string::npos) << log.str();
  EXPECT_EQ(doc["model"]["trainable_parameters"].get<int64_t>(),
            predictor_->model()->count_parameters(true));

  const std::map<std::string, Rule> rules = {{"things", {Rule::kThings}},
                                             {"kitti12", {Rule::kKitti}},
                                             {"kitti15", {Rule::kKitti}},
                                             {"middlebury_H", {Rule::kMiddlebury}},
                                             {"eth3d", {Rule::kEth3d}}};
  for (const auto& [key, rule] : rules) {
    SCOPED_TRACE(key);
    ASSERT_TRUE(doc["datasets"].contains(key)) << doc["datasets"].dump();
    const auto& ds = doc["datasets"][key];
    const auto& items = items_.at(key);
    ASSERT_EQ(ds["images"].get<int>(), static_cast<int>(items.size()));
    EXPECT_EQ(ds["errors"].get<int>(), 0);
    double epe_sum = 0.0, bad_rate_sum = 0.0;
    std::int64_t bad_pixels = 0, valid_pixels = 0;
    for (size_t i = 0; i < items.size(); ++i) {
      const Item& it = items[i];
      const std::string stem = save + "/" + key + "/" + std::to_string(i) + "_" + it.stem;
      ASSERT_TRUE(fs::exists(stem + "_disp.pfm")) << stem;
      EXPECT_TRUE(fs::exists(stem + "_disp.png"));
      EXPECT_TRUE(fs::exists(stem + "_error.png"));
      const cv::Mat pred = defom::io::read_pfm(stem + "_disp.pfm");
      ASSERT_EQ(pred.size(), it.gt.size());
      // The saved prediction is the model's output for this pair.
      const cv::Mat again = predict_files(it.left_rel, it.right_rel);
      EXPECT_LE(cv::norm(pred, again, cv::NORM_INF), 1e-4);
      // With the sample's calibration file, the prediction as metric depth too.
      ASSERT_EQ(fs::exists(stem + "_depth.pfm"), it.fx > 0) << stem;
      if (it.fx > 0) {
        EXPECT_TRUE(fs::exists(stem + "_depth.png"));
        const cv::Mat z = defom::io::read_pfm(stem + "_depth.pfm");
        ASSERT_EQ(z.size(), pred.size());
        int finite = 0;
        for (int y = 0; y < z.rows; ++y)
          for (int x = 0; x < z.cols; ++x) {
            const double d = pred.at<float>(y, x) + it.doffs;
            const float got = z.at<float>(y, x);
            if (d <= 0) {
              EXPECT_TRUE(std::isinf(got)) << x << "," << y;
              continue;
            }
            const double want = it.fx * it.baseline_m / d;
            EXPECT_NEAR(got, want, 1e-6 * want) << x << "," << y;
            ++finite;
          }
        EXPECT_GT(finite, z.total() / 2);
      }
      double sum = 0.0;
      std::int64_t n = 0, bad = 0;
      for (int y = 0; y < pred.rows; ++y)
        for (int x = 0; x < pred.cols; ++x) {
          const float g = it.gt.at<float>(y, x);
          if (!rule.valid(g)) continue;
          const float e = std::fabs(pred.at<float>(y, x) - g);
          sum += e;
          ++n;
          if (e > rule.threshold()) ++bad;
        }
      ASSERT_GT(n, 0);
      const double epe = sum / n, rate = static_cast<double>(bad) / n;
      const auto& im = ds["per_image"][i];
      EXPECT_NEAR(im["regions"]["all"]["values"]["epe"].get<double>(), epe, 1e-9 * (1 + epe));
      EXPECT_EQ(im["regions"]["all"]["pixels"].get<std::int64_t>(), n);
      // The offsets make the error rate non-trivial.
      EXPECT_GT(rate, 0.05);
      EXPECT_LT(rate, 0.95);
      epe_sum += epe;
      bad_rate_sum += rate;
      bad_pixels += bad;
      valid_pixels += n;
    }
    const double want_epe = epe_sum / items.size();
    const double want_bad = rule.pooled() ? static_cast<double>(bad_pixels) / valid_pixels
                                          : bad_rate_sum / items.size();
    EXPECT_NEAR(ds["epe"].get<double>(), want_epe, 1e-9 * (1 + want_epe));
    EXPECT_NEAR(ds["bad_pct"].get<double>(), 100.0 * want_bad, 1e-7);
    EXPECT_NE(log.str().find(ds["summary_line"].get<std::string>()), std::string::npos);
  }
  // One table row per dataset.
  const std::string table = doc["table"].get<std::string>();
  for (const char* d : {"FlyingThings", "KITTI2012", "KITTI2015", "MiddleburyH", "ETH3D"})
    EXPECT_NE(table.find("| " + std::string(d) + " |"), std::string::npos) << table;
}

TEST_F(EvalTrees, MiddleburyInDetailRegions) {
  EvalRunOptions ro;
  ro.evaluate.indetail = true;
  std::ostringstream log;
  const auto doc = run_evaluation(*predictor_, config({"middlebury"}), ro, log);
  const auto& regions = doc["datasets"]["middlebury_H"]["regions"];
  ASSERT_TRUE(regions.contains("occ"));
  ASSERT_TRUE(regions.contains("noc"));
  ASSERT_TRUE(regions.contains("textureless"));
  // The reference's order: All, Occ, NOcc, NonTexture.
  const std::string s = log.str();
  const auto all = s.find("All("), occ = s.find("Occ("), nocc = s.find("NOcc("),
             tex = s.find("NonTexture(");
  ASSERT_NE(all, std::string::npos) << s;
  ASSERT_NE(occ, std::string::npos) << s;
  ASSERT_NE(nocc, std::string::npos);
  ASSERT_NE(tex, std::string::npos);
  EXPECT_LT(all, occ);
  EXPECT_LT(occ, nocc);
  EXPECT_LT(nocc, tex);
  // Occluded pixels are the mask's 128s (every 5th column) among the valid ones.
  const auto& items = items_.at("middlebury_H");
  std::int64_t occ_pixels = 0;
  for (const Item& it : items)
    for (int y = 0; y < it.gt.rows; ++y)
      for (int x = 0; x < it.gt.cols; x += 5)
        if (std::isfinite(it.gt.at<float>(y, x)) && it.gt.at<float>(y, x) < 1000.0f &&
            (x * 3 + y) % 17 != 0)
          ++occ_pixels;
  EXPECT_EQ(regions["occ"]["pixels"].get<std::int64_t>(), occ_pixels);
}

TEST_F(EvalTrees, SubmissionsReadBack) {
  SubmitRunOptions so;
  so.out_dir = tree_->path("out/submit");
  so.method = "MyNet";
  so.middlebury_training = true;
  so.json_out = tree_->path("out/submit.json");
  std::ostringstream log;
  const auto doc = run_submission(*predictor_, config({"kitti15", "middlebury", "eth3d"}), so, log);
  EXPECT_EQ(nlohmann::json::parse(slurp(so.json_out)), doc);

  // KITTI 2015: the testing split only, 16-bit PNGs of round(256 d).
  const std::string out = so.out_dir;
  for (int i = 0; i < 2; ++i) {
    const std::string frame = "00000" + std::to_string(i) + "_10";
    const std::string png = out + "/disp_0/" + frame + ".png";
    ASSERT_TRUE(fs::exists(png)) << png;
    const cv::Mat raw = cv::imread(png, cv::IMREAD_UNCHANGED);
    EXPECT_EQ(raw.type(), CV_16UC1);
    EXPECT_EQ(raw.size(), cv::Size(96, 64));
    const cv::Mat pred = predict_files("KITTI15/testing/image_2/" + frame + ".png",
                                       "KITTI15/testing/image_3/" + frame + ".png");
    const cv::Mat back = read_kitti_submission(out, frame);
    double max_diff = 0.0;
    for (int y = 0; y < pred.rows; ++y)
      for (int x = 0; x < pred.cols; ++x) {
        const double p = pred.at<float>(y, x);
        const double want = p <= 0.0 ? 0.0 : std::min(std::round(p * 256.0), 65535.0) / 256.0;
        max_diff = std::max(max_diff, std::fabs(back.at<float>(y, x) - want));
      }
    EXPECT_LE(max_diff, 1.0 / 256.0 + 1e-6);
  }
  EXPECT_EQ(doc["datasets"]["kitti15"]["images"].get<int>(), 2);

  // Middlebury: testH and (official) trainingH scenes, PFM + time file without newline.
  const cv::Mat pred = predict_files("Middlebury/MiddEval3/testH/Australia/im0.png",
                                     "Middlebury/MiddEval3/testH/Australia/im1.png");
  const auto entry = read_middlebury_submission(out, "test", 'H', "Australia", "MyNet");
  EXPECT_EQ(entry.disparity.size(), cv::Size(94, 61));
  EXPECT_LE(cv::norm(entry.disparity, pred, cv::NORM_INF), 1e-4);
  EXPECT_GT(entry.runtime_s, 0.0);
  const std::string time_txt = slurp(out + "/testH/Australia/timeMyNet.txt");
  EXPECT_FALSE(time_txt.empty());
  EXPECT_EQ(time_txt.find('\n'), std::string::npos);
  EXPECT_NEAR(std::stod(time_txt),
              doc["datasets"]["middlebury_testH"]["per_image"][0]["runtime_s"].get<double>(), 1e-3);
  EXPECT_TRUE(fs::exists(out + "/trainingH/Adiron/disp0MyNet.pfm"));
  EXPECT_TRUE(fs::exists(out + "/trainingH/Jadeplant/timeMyNet.txt"));
  EXPECT_FALSE(fs::exists(out + "/trainingH/Extra")) << "not an official training scene";

  // ETH3D: low_res_two_view/<scene>.pfm and "runtime <s>".
  const auto eth = read_eth3d_submission(out, "lakeside_1l");
  EXPECT_EQ(eth.disparity.size(), cv::Size(94, 64));
  EXPECT_GT(eth.runtime_s, 0.0);
  EXPECT_EQ(slurp(out + "/low_res_two_view/lakeside_1l.txt").rfind("runtime ", 0), 0u);
  EXPECT_NE(log.str().find("lakeside_1l"), std::string::npos) << "progress lines";

  // Nothing of the training splits of KITTI/ETH3D went into the submission.
  int files = 0;
  for (const auto& e : fs::recursive_directory_iterator(out))
    if (e.is_regular_file()) ++files;
  EXPECT_EQ(files, 2 + 2 + 2 * 2 + 2);

  // KITTI 2012 elsewhere; both KITTI sets into one folder are refused.
  SubmitRunOptions k12 = so;
  k12.out_dir = tree_->path("out/submit12");
  k12.json_out.clear();
  run_submission(*predictor_, config({"kitti12"}), k12, log);
  EXPECT_TRUE(fs::exists(k12.out_dir + "/disp_0/000000_10.png"));
  EXPECT_THROW(run_submission(*predictor_, config({"kitti12", "kitti15"}), k12, log),
               std::invalid_argument);
  EXPECT_THROW(run_submission(*predictor_, config({"things"}), k12, log), std::invalid_argument);
}

TEST_F(EvalTrees, TimesASyntheticForward) {
  EvalRunOptions ro;
  ro.timing.enabled = true;
  ro.timing.h = 40;  // the CLI uses 540x960; small here to stay fast
  ro.timing.w = 70;
  std::ostringstream log;
  const auto doc = run_evaluation(*predictor_, config(), ro, log);
  ASSERT_TRUE(doc.contains("time_960x540_s"));
  EXPECT_GT(doc["time_960x540_s"].get<double>(), 0.0);
  EXPECT_EQ(doc["time_input"]["width"].get<int>(), 70);
}
