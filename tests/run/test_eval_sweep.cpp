// The ablation sweep: tiny variant configs evaluated on a tiny KITTI tree, the Table-3 columns
// and the trainable-parameter counts of the paper.
#include <gtest/gtest.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <opencv2/imgcodecs.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "data/datasets_test_util.h"
#include "io/config.h"
#include "models/fill.h"
#include "models/weights.h"
#include "run/eval_sweep.h"

namespace fs = std::filesystem;
using defom::data::testing::TempTree;
using namespace defom::eval;
using namespace defom::run;

namespace {

const char* kBaseline = R"(# RAFT-Stereo baseline
model:
  use_defom_context: false
  use_defom_feature: false
  depth_init: false
  scale_update: false
train:
  scale_iters: 0
eval:
  valid_iters: 2
  scale_iters: 0
  datasets: [kitti15, eth3d]
)";

const char* kCfe = R"(# +CFE
model:
  use_defom_context: false
  use_defom_feature: true
  depth_init: false
  scale_update: false
train:
  scale_iters: 0
eval:
  valid_iters: 2
  scale_iters: 0
  datasets: [kitti15, eth3d]
)";

void kitti_tree(const TempTree& t) {
  for (int i = 0; i < 2; ++i) {
    const std::string f = "00000" + std::to_string(i) + "_10.png";
    cv::Mat l(64, 96, CV_8UC3), r(64, 96, CV_8UC3);
    cv::Mat gt(64, 96, CV_16UC1);
    for (int y = 0; y < 64; ++y)
      for (int x = 0; x < 96; ++x) {
        l.at<cv::Vec3b>(y, x) =
            cv::Vec3b((x * 13 + y * 7 + i * 50) % 256, (x * x + y) % 256, (y * y * 5 + x) % 256);
        r.at<cv::Vec3b>(y, x) = cv::Vec3b(((x + 2) * 13 + y * 7 + i * 50) % 256,
                                          ((x + 2) * (x + 2) + y) % 256, (y * y * 5 + x + 2) % 256);
        gt.at<std::uint16_t>(y, x) =
            (x + y) % 3 == 0 ? 0 : static_cast<std::uint16_t>(64 * (x % 9));
      }
    ASSERT_TRUE(cv::imwrite(t.prepare("KITTI15/training/image_2/" + f), l));
    ASSERT_TRUE(cv::imwrite(t.prepare("KITTI15/training/image_3/" + f), r));
    t.raw16("KITTI15/training/disp_occ_0/" + f, gt);
    if (i == 0) {
      ASSERT_TRUE(cv::imwrite(t.prepare("ETH3D/two_view_training/s/im0.png"), l));
      ASSERT_TRUE(cv::imwrite(t.prepare("ETH3D/two_view_training/s/im1.png"), r));
      cv::Mat d(64, 96, CV_32FC1);
      for (int y = 0; y < 64; ++y)
        for (int x = 0; x < 96; ++x) d.at<float>(y, x) = 1.0f + 0.05f * x;
      t.pfm("ETH3D/two_view_training_gt/s/disp0GT.pfm", d);
    }
  }
}

std::vector<std::string> cells(const std::string& line) {
  std::vector<std::string> out;
  std::stringstream ss(line);
  std::string c;
  std::getline(ss, c, '|');  // before the first '|'
  while (std::getline(ss, c, '|')) {
    const auto b = c.find_first_not_of(' '), e = c.find_last_not_of(' ');
    out.push_back(b == std::string::npos ? "" : c.substr(b, e - b + 1));
  }
  return out;
}

std::vector<std::string> lines(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream ss(s);
  std::string l;
  while (std::getline(ss, l))
    if (!l.empty()) out.push_back(l);
  return out;
}

}  // namespace

TEST(Sweep, TwoVariantsTableColumnsAndParameterCounts) {
  TempTree t;
  kitti_tree(t);
  t.text("variants/baseline.yaml", kBaseline);
  t.text("variants/cfe.yaml", kCfe);
  t.text("variants/README.md", "not a config");

  EvalSweepOptions o;
  o.config_dir = t.path("variants");
  o.overrides = {"data.datasets_root=" + t.root()};
  o.fill_deterministic = true;
  o.timing.enabled = true;
  o.timing.h = 40;  // the CLI times 540x960; small here to stay fast
  o.timing.w = 64;
  o.json_out = t.path("out/sweep.json");
  o.table_out = t.path("out/table.md");
  std::ostringstream log;
  o.evaluate.log = &log;
  const auto doc = run_eval_sweep(o, log);
  EXPECT_EQ(doc["failed"].get<int>(), 0) << log.str();
  ASSERT_EQ(doc["variants"].size(), 2u);

  const auto& base = doc["variants"][0];
  const auto& cfe = doc["variants"][1];
  EXPECT_EQ(base["variant"], "baseline");
  EXPECT_EQ(cfe["variant"], "cfe");
  // Paper Table 3: baseline 11.11M, +CFE 13.89M trainable parameters.
  EXPECT_NEAR(base["model"]["trainable_parameters"].get<double>() / 1e6, 11.11, 0.005);
  EXPECT_NEAR(cfe["model"]["trainable_parameters"].get<double>() / 1e6, 13.89, 0.005);
  EXPECT_EQ(base["model"]["iters"].get<int>(), 2);
  EXPECT_EQ(base["datasets"]["kitti15"]["images"].get<int>(), 2);
  EXPECT_GT(base["time_960x540_s"].get<double>(), 0.0);

  const std::string table = doc["table"].get<std::string>();
  const auto ls = lines(table);
  ASSERT_EQ(ls.size(), 4u) << table;  // header, rule, two rows
  const std::vector<std::string> header = {"variant",
                                           "CCE",
                                           "CFE",
                                           "DI",
                                           "SU",
                                           "trainable params (M)",
                                           "time 960x540 (s)",
                                           "KITTI2015 Bad3 (%)",  // in evaluation order
                                           "ETH3D Bad1 (%)"};
  EXPECT_EQ(cells(ls[0]), header) << table;
  const auto row0 = cells(ls[2]), row1 = cells(ls[3]);
  ASSERT_EQ(row0.size(), header.size());
  ASSERT_EQ(row1.size(), header.size());
  EXPECT_EQ(row0[0], "baseline");
  EXPECT_EQ(row0[1], "");
  EXPECT_EQ(row0[2], "");
  EXPECT_EQ(row0[5], "11.11");
  EXPECT_EQ(row1[0], "cfe");
  EXPECT_EQ(row1[2], "✓");
  EXPECT_EQ(row1[3], "");
  EXPECT_EQ(row1[5], "13.89");
  EXPECT_NE(row0[6], "-");
  std::ostringstream bad;
  bad << std::fixed << std::setprecision(2) << base["datasets"]["kitti15"]["bad_pct"].get<double>();
  EXPECT_EQ(row0[7], bad.str());
  std::ostringstream eth;
  eth << std::fixed << std::setprecision(2) << cfe["datasets"]["eth3d"]["bad_pct"].get<double>();
  EXPECT_EQ(row1[8], eth.str());

  // The outputs on disk, and the table rebuilt from the JSON.
  std::ifstream tin(o.table_out);
  std::stringstream tb;
  tb << tin.rdbuf();
  EXPECT_EQ(tb.str(), table);
  std::ostringstream log2;
  EXPECT_EQ(write_sweep_table({o.json_out}, "", log2), table);
}

TEST(Sweep, CheckpointsPerVariantAndMissingOnes) {
  TempTree t;
  kitti_tree(t);
  t.text("variants/baseline.yaml", kBaseline);
  t.text("variants/missing.yaml", kBaseline);
  // <ckpt-dir>/baseline.pth: the filled baseline, so numbers must equal the filled run.
  defom::Config cfg = defom::load_config({t.path("variants/baseline.yaml")});
  defom::models::DEFOMStereo model(cfg.model);
  defom::models::fill_deterministic(*model);
  fs::create_directories(t.path("ckpts"));
  defom::models::save_checkpoint(model, t.path("ckpts/baseline.pth"));

  EvalSweepOptions o;
  o.config_dir = t.path("variants");
  o.overrides = {"data.datasets_root=" + t.root()};
  o.ckpt_dir = t.path("ckpts");
  std::ostringstream log;
  const auto doc = run_eval_sweep(o, log);
  EXPECT_EQ(doc["failed"].get<int>(), 1);
  ASSERT_EQ(doc["variants"].size(), 2u);
  EXPECT_EQ(doc["variants"][0]["checkpoint"], t.path("ckpts/baseline.pth"));
  EXPECT_NE(doc["variants"][1]["error"].get<std::string>().find("missing.pth"), std::string::npos);
  const auto ls = lines(doc["table"].get<std::string>());
  ASSERT_EQ(ls.size(), 4u);
  const auto missing_row = cells(ls[3]);
  EXPECT_EQ(missing_row[0], "missing");
  EXPECT_EQ(missing_row[1], "");  // the switches come from the config
  EXPECT_EQ(missing_row[5], "n/a");
  EXPECT_EQ(missing_row.back(), "n/a");

  EvalSweepOptions f = o;
  f.ckpt_dir.clear();
  f.fill_deterministic = true;
  fs::remove(t.path("variants/missing.yaml"));
  const auto filled = run_eval_sweep(f, log);
  EXPECT_DOUBLE_EQ(filled["variants"][0]["datasets"]["kitti15"]["epe"].get<double>(),
                   doc["variants"][0]["datasets"]["kitti15"]["epe"].get<double>());

  // Neither or both weight sources: refused.
  EvalSweepOptions none = o;
  none.ckpt_dir.clear();
  EXPECT_THROW(run_eval_sweep(none, log), std::invalid_argument);
  EvalSweepOptions both = o;
  both.fill_deterministic = true;
  EXPECT_THROW(run_eval_sweep(both, log), std::invalid_argument);
}

TEST(Sweep, RepositoryAblationConfigsLoad) {
  const auto files = list_variant_configs(std::string(DEFOM_SOURCE_DIR) + "/configs/ablation");
  ASSERT_EQ(files.size(), 7u);
  EXPECT_EQ(fs::path(files.front()).stem(), "baseline");
  for (const auto& f : files) {
    SCOPED_TRACE(f);
    const auto cfg = defom::load_config({f});
    if (!cfg.model.scale_update) {
      EXPECT_EQ(cfg.eval.scale_iters, 0);
    }
  }
  EXPECT_THROW(list_variant_configs(std::string(DEFOM_SOURCE_DIR) + "/no/such/dir"),
               std::invalid_argument);
}
