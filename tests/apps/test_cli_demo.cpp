// defom_demo as a process: the quickstart's before/after table for two checkpoints of the tiny
// baseline (written by a one-step defom_train run) on the shared synthetic TEST split and the
// opencv-doc Aloe pair at a tenth of its resolution, beside OpenCV's StereoSGBM. Checked: the
// table's rows and columns, results.json against the table, the synthetic numbers against
// defom_eval with the same checkpoint, the Aloe numbers against defom_infer's prediction of the
// same resized pair scored here, the PNGs, and the refusals.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "apps/apps_test_util.h"
#include "apps/docs_test_util.h"
#include "io/formats.h"

using namespace defom::testing;
using Args = std::vector<std::string>;

namespace {

const std::string kAloe = "/usr/share/doc/opencv-doc/examples/data/aloe";

#define REQUIRE_CHECKPOINTS()                                                            \
  do {                                                                                   \
    if (!exists(kAloe + "L.jpg")) GTEST_SKIP() << kAloe << "L.jpg missing (opencv-doc)"; \
    ASSERT_TRUE(shared_checkpoints().error.empty()) << shared_checkpoints().error;       \
  } while (0)

std::string fmt(double v, int digits) {
  char b[64];
  std::snprintf(b, sizeof b, "%.*f", digits, v);
  return b;
}

// "| name | e | b1 | b2 | b3 |" cells of a metrics JSON (epe 3 digits, rates 2).
std::string cells(const nlohmann::json& v) {
  return " " + fmt(v["epe"].get<double>(), 3) + " | " + fmt(v["bad1"].get<double>(), 2) + " | " +
         fmt(v["bad2"].get<double>(), 2) + " | " + fmt(v["bad3"].get<double>(), 2) + " |";
}

}  // namespace

TEST(CliDemo, TableRowsForTwoCheckpointsAndSgbm) {
  REQUIRE_CHECKPOINTS();
  TempDir tmp("cli_demo");
  const auto& ck = shared_checkpoints();
  const std::string out = tmp.file("demo");
  const std::string json = tmp.file("eval.json"), pfm = tmp.file("aloe.pfm");
  const auto runs = run_binaries({
      {"defom_demo",
       {"--config", shared_set().config, "--ckpt", ck.initial, "--ckpt", ck.final_weights, "--name",
        "untrained", "--name", "trained", "--scale", "0.1", "--out", out}},
      // defom_eval on the synthetic split and defom_infer on the resized Aloe pair, with the
      // trained checkpoint.
      {"defom_eval",
       {"--config", shared_set().config, "--ckpt", ck.final_weights, "--dataset", "things",
        "--json", json}},
      {"defom_infer",
       {"--config", shared_set().config, "--ckpt", ck.final_weights, "--left", kAloe + "L.jpg",
        "--right", kAloe + "R.jpg", "--scale", "0.1", "--out", pfm, "--no-png"}},
  });
  const ProcResult& r = runs[0];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(r.out,
                       "| method | synthetic EPE | Bad1 % | Bad2 % | Bad3 % | aloeL (x0.10) "
                       "EPE | Bad1 % | Bad2 % | Bad3 % |\n|---|"))
      << r.describe();
  EXPECT_TRUE(Contains(r.out, "PNGs and results.json in " + out + "/")) << r.describe();
  for (const char* f : {"aloeL_untrained_disp.png", "aloeL_untrained_error.png",
                        "aloeL_trained_disp.png", "aloeL_trained_error.png", "aloeL_sgbm_disp.png",
                        "aloeL_gt_disp.png", "aloeL_left.png", "results.json"})
    EXPECT_TRUE(exists(out + "/" + f)) << f;
  // The real pair at x0.1: 1282x1110 -> 128x111.
  EXPECT_EQ(defom::io::read_image_rgb(out + "/aloeL_left.png").size(), cv::Size(128, 111));

  // results.json holds the table and every number in it: one row per checkpoint (synthetic and
  // Aloe), SGBM's on Aloe only.
  const auto doc = nlohmann::json::parse(slurp(out + "/results.json"));
  const std::string table = doc["table"].get<std::string>();
  EXPECT_TRUE(Contains(r.out, table)) << r.describe();
  for (const char* name : {"untrained", "trained"}) {
    ASSERT_TRUE(doc.contains(name)) << doc.dump(1);
    const auto& syn = doc[name]["synthetic"];
    const auto& real = doc[name]["aloeL"]["regions"]["all"]["values"];
    const std::string row = std::string("| ") + name + " | " + fmt(syn["epe"].get<double>(), 3) +
                            " | " + fmt(syn["regions"]["all"]["pooled"]["bad1"].get<double>(), 2) +
                            " | " + fmt(syn["regions"]["all"]["pooled"]["bad2"].get<double>(), 2) +
                            " | " + fmt(syn["regions"]["all"]["pooled"]["bad3"].get<double>(), 2) +
                            " |" + cells(real) + "\n";
    EXPECT_TRUE(Contains(table, row)) << row;
  }
  const auto& sgbm = doc["sgbm"]["aloeL"]["regions"]["all"]["values"];
  EXPECT_TRUE(Contains(table, "| OpenCV StereoSGBM | n/a | n/a | n/a | n/a |" + cells(sgbm) + "\n"))
      << table;
  EXPECT_GT(sgbm["epe"].get<double>(), 0.0);

  // The README's quickstart table is this table as scripts/quickstart.sh makes it (defom_demo
  // with --name untrained and trained, Aloe at its default x0.25): the same header, the same rows,
  // and each cell as the demo writes it (n/a where it writes n/a, else as many decimals).
  const auto readme = table_starting_with(slurp(std::string(DEFOM_SOURCE_DIR) + "/README.md"),
                                          "| method | synthetic EPE |");
  const auto demo = table_starting_with(table, "| method | synthetic EPE |");
  ASSERT_EQ(readme.size(), demo.size()) << "README.md's quickstart table:\n"
                                        << ::testing::PrintToString(readme) << "\ndemo:\n"
                                        << table;
  auto decimals = [](const std::string& cell) {
    const size_t dot = cell.find('.');
    return cell == "n/a"              ? -1
           : dot == std::string::npos ? 0
                                      : static_cast<int>(cell.size() - dot - 1);
  };
  for (size_t i = 0; i < demo.size(); ++i) {
    auto want = table_cells(demo[i]), got = table_cells(readme[i]);
    ASSERT_EQ(got.size(), want.size()) << readme[i] << "\n" << demo[i];
    for (size_t k = 0; k < want.size(); ++k) {
      if (i == 0) {
        EXPECT_EQ(got[k], k == 5 ? std::string("aloeL (x0.25) EPE") : want[k]) << readme[i];
      } else if (i == 1 || k == 0) {
        EXPECT_EQ(got[k], want[k]) << readme[i];
      } else {
        EXPECT_EQ(decimals(got[k]), decimals(want[k])) << readme[i] << "\n" << demo[i];
      }
    }
  }
  // scripts/quickstart.sh names the rows as the README does.
  const std::string quickstart = slurp(std::string(DEFOM_SOURCE_DIR) + "/scripts/quickstart.sh");
  EXPECT_TRUE(Contains(quickstart, "--name untrained")) << "scripts/quickstart.sh";
  EXPECT_TRUE(Contains(quickstart, "--name trained")) << "scripts/quickstart.sh";
  // One training step moved the weights: the two rows differ.
  EXPECT_NE(doc["untrained"]["aloeL"]["regions"]["all"]["values"]["epe"],
            doc["trained"]["aloeL"]["regions"]["all"]["values"]["epe"]);

  // The synthetic column is defom_eval's number for the same checkpoint and config.
  ASSERT_EQ(runs[1].exit_code, 0) << runs[1].describe();
  const auto ed = nlohmann::json::parse(slurp(json));
  EXPECT_NEAR(ed["datasets"]["things"]["epe"].get<double>(),
              doc["trained"]["synthetic"]["epe"].get<double>(), 1e-6);

  // The Aloe column: defom_infer's prediction of the pair resized the same way, scored here
  // against the ground truth resized by nearest neighbour and scaled (valid: gt > 0).
  ASSERT_EQ(runs[2].exit_code, 0) << runs[2].describe();
  const cv::Mat pred = defom::io::read_pfm(pfm);
  const cv::Mat gt8 = defom::io::read_disparity_png8(kAloe + "GT.png");
  ASSERT_EQ(pred.size(), cv::Size(128, 111));
  cv::Mat gt;
  cv::resize(gt8, gt, pred.size(), 0, 0, cv::INTER_NEAREST);
  gt *= 0.1;
  double sum = 0, sum2 = 0;
  long n = 0, bad2 = 0;
  for (int i = 0; i < int(gt.total()); ++i) {
    const float g = gt.at<float>(i);
    if (!(g > 0) || !std::isfinite(g)) continue;
    const double err = std::fabs(double(pred.at<float>(i)) - g);
    sum += err;
    sum2 += err * err;
    bad2 += err > 2.0;
    ++n;
  }
  ASSERT_GT(n, 0);
  const auto& real = doc["trained"]["aloeL"]["regions"]["all"]["values"];
  EXPECT_NEAR(real["epe"].get<double>(), sum / n, 1e-4 * sum / n);
  EXPECT_NEAR(real["rms"].get<double>(), std::sqrt(sum2 / n), 1e-4 * std::sqrt(sum2 / n));
  // (Bad 2 is near 100 % for a model trained one step; the EPE and RMS tell more.)
  EXPECT_NEAR(real["bad2"].get<double>(), 100.0 * bad2 / n, 1e-6);
}

TEST(CliDemo, WithoutTheSyntheticSplit) {
  REQUIRE_CHECKPOINTS();
  TempDir tmp("cli_demo_nosyn");
  // No dataset root needed with --no-synthetic; the file name names the row.
  const ProcResult r =
      run_binary("defom_demo", {"--set",          "model.use_defom_context=false",
                                "--set",          "model.use_defom_feature=false",
                                "--set",          "model.depth_init=false",
                                "--set",          "model.scale_update=false",
                                "--set",          "train.scale_iters=0",
                                "--set",          "eval.valid_iters=1",
                                "--set",          "eval.scale_iters=0",
                                "--set",          "data.roots.sceneflow=" + tmp.file("none"),
                                "--ckpt",         shared_checkpoints().initial,
                                "--scale",        "0.1",
                                "--no-synthetic", "--out",
                                tmp.file("o")});
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(r.out, "| initial | n/a | n/a | n/a | n/a | ")) << r.describe();
  EXPECT_TRUE(Contains(r.out, "| OpenCV StereoSGBM | n/a | n/a | n/a | n/a | ")) << r.describe();
  EXPECT_TRUE(exists(tmp.file("o/aloeL_initial_disp.png")));
}

TEST(CliDemo, RefusalsNameTheProblem) {
  REQUIRE_CHECKPOINTS();
  TempDir tmp("cli_demo_bad");
  const auto& ck = shared_checkpoints();
  const Args cfg = {"--config", shared_set().config, "--scale", "0.1", "--out", tmp.file("o")};
  const std::string d = "defom_demo";
  expect_refusals({
      {d, cfg, "--ckpt is required"},
      {d, cfg + Args{"--ckpt", tmp.file("none.pth")}, tmp.file("none.pth")},
      {d, cfg + Args{"--ckpt", ck.initial, "--left", tmp.file("l.jpg")}, tmp.file("l.jpg")},
      {d, cfg + Args{"--ckpt", ck.initial, "--set", "data.roots.sceneflow=" + tmp.file("nowhere")},
       "dataset root not found: " + tmp.file("nowhere")},
      {d, cfg + Args{"--ckpt", ck.initial, "--gt", kAloe + "L.jpg"},
       "defom_demo: error: " + kAloe + "L.jpg: expected a gray disparity map"},
      {d, cfg + Args{"--ckpt", ck.initial, "--bogus"}, "--bogus"},
  });
}
