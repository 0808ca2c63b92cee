// defom_eval as a process on the tiny synthetic set that defom_synth writes (tests/apps/
// apps_test_util.h: the RAFT-Stereo baseline with the FILL.md weights, two iterations):
// - a `things` evaluation whose JSON numbers equal the metrics computed here from the PFMs it
//   saved (--save-dir) and the ground truth, and whose saved prediction is the one defom_infer
//   writes for the same pair;
// - the same files as a custom list dataset beside `things` in one run: the same numbers;
// - --sweep over a folder of two variants (a table row each; the variant with the config above
//   scores what the single evaluation scored), its checkpoint folder refusal, --sweep-table;
// - refusals: unknown dataset, missing root, conflicting options, bad values, missing weights.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "apps/apps_test_util.h"
#include "io/formats.h"

using namespace defom::testing;
using Args = std::vector<std::string>;

namespace {

// The evaluation of the shared set with the tiny config and the deterministic weights.
Args tiny_eval() { return {"--config", shared_set().config, "--fill-deterministic"}; }

nlohmann::json read_json(const std::string& path) {
  const std::string text = slurp(path);
  if (text.empty()) return nlohmann::json();
  return nlohmann::json::parse(text);
}

// The things protocol computed here: per-image EPE over the valid pixels (|gt| < 192, finite)
// and the pooled share of pixels more than 1 px off.
struct Metrics {
  double epe = 0;
  long bad1 = 0, pixels = 0;
};
Metrics things_metrics(const std::string& pred_pfm, const std::string& gt_pfm) {
  const cv::Mat p = defom::io::read_pfm(pred_pfm), g = defom::io::read_pfm(gt_pfm);
  Metrics m;
  EXPECT_EQ(p.size(), g.size()) << pred_pfm;
  if (p.size() != g.size()) return m;
  double sum = 0;
  for (int i = 0; i < int(p.total()); ++i) {
    const float gt = g.at<float>(i);
    if (!std::isfinite(gt) || std::fabs(gt) >= 192) continue;
    const double e = std::fabs(double(p.at<float>(i)) - gt);
    sum += e;
    m.bad1 += e > 1.0;
    ++m.pixels;
  }
  m.epe = m.pixels ? sum / m.pixels : 0;
  return m;
}

}  // namespace

TEST(CliEval, ThingsNumbersAreThoseOfTheSavedPredictions) {
  REQUIRE_SHARED_SET();
  TempDir tmp("cli_eval");
  const std::string json = tmp.file("eval.json"), save = tmp.file("save");
  // defom_eval, and beside it defom_infer on the first pair with the same model.
  const std::string infer_pfm = tmp.file("infer/d.pfm");
  const auto runs = run_binaries(
      {{"defom_eval",
        tiny_eval() + Args{"--dataset", "things", "--json", json, "--save-dir", save}},
       {"defom_infer", tiny_eval() + Args{"--left", shared_test_file("left", 0), "--right",
                                          shared_test_file("right", 0), "--out", infer_pfm}}});
  const ProcResult& r = runs[0];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(r.out, "== FlyingThings: 2 images")) << r.describe();
  EXPECT_TRUE(Contains(r.out, "FlyingThings 2/2 " + shared_test_file("left", 1) + ": EPE "))
      << r.describe();
  EXPECT_TRUE(Contains(r.out, "| dataset | images | skipped | EPE")) << r.describe();
  EXPECT_TRUE(Contains(r.out, "wrote " + json)) << r.describe();

  const auto doc = read_json(json);
  ASSERT_TRUE(doc.contains("datasets")) << doc.dump(1);
  EXPECT_EQ(doc["model"]["iters"], 2);
  EXPECT_EQ(doc["model"]["scale_iters"], 0);
  EXPECT_EQ(doc["model"]["depth_init"], false);
  EXPECT_EQ(doc["dataset_order"], nlohmann::json::array({"things"}));
  const auto& things = doc["datasets"]["things"];
  ASSERT_EQ(things["per_image"].size(), 2u) << things.dump(1);
  EXPECT_EQ(things["images"], 2);
  double epe_sum = 0;
  long bad = 0, pixels = 0;
  for (int k = 0; k < 2; ++k) {
    const std::string stem = save + "/things/" + std::to_string(k) + "_000" + (k ? "7" : "6");
    for (const char* f : {"_disp.pfm", "_disp.png", "_error.png"})
      EXPECT_TRUE(exists(stem + f)) << stem + f;
    const Metrics m = things_metrics(stem + "_disp.pfm", shared_test_file("disparity", k));
    ASSERT_EQ(m.pixels, 64 * 96);
    const auto& v = things["per_image"][k]["regions"]["all"]["values"];
    EXPECT_NEAR(v["epe"].get<double>(), m.epe, 1e-5 * m.epe) << k;
    EXPECT_NEAR(v["bad1"].get<double>(), 100.0 * m.bad1 / m.pixels, 1e-9) << k;
    epe_sum += m.epe;
    bad += m.bad1;
    pixels += m.pixels;
  }
  // Scene Flow's protocol: EPE averaged over the images, Bad 1 pooled over the pixels.
  EXPECT_NEAR(things["epe"].get<double>(), epe_sum / 2, 1e-5 * epe_sum);
  EXPECT_NEAR(things["bad_pct"].get<double>(), 100.0 * bad / pixels, 1e-9);
  EXPECT_GT(things["epe"].get<double>(), 0.0);

  // defom_infer wrote the same disparity for the first pair, bit for bit.
  ASSERT_EQ(runs[1].exit_code, 0) << runs[1].describe();
  EXPECT_TRUE(defom::testing::SameBytes(infer_pfm, save + "/things/0_0006_disp.pfm"));
}

TEST(CliEval, IterationsLimitAndACustomListDatasetBesideThings) {
  REQUIRE_SHARED_SET();
  TempDir tmp("cli_eval_custom");
  // The two TEST pairs as a custom dataset (list file, absolute paths): a dense set, evaluated
  // with the Scene Flow protocol as `things` is.
  const std::string list = tmp.write(
      "tiny.txt", shared_test_file("left", 0) + " " + shared_test_file("right", 0) + " " +
                      shared_test_file("disparity", 0) + "\n" + shared_test_file("left", 1) + " " +
                      shared_test_file("right", 1) + " " + shared_test_file("disparity", 1) + "\n");
  const std::string json = tmp.file("eval.json"), limited = tmp.file("limited.json");
  const auto runs =
      run_binaries({{"defom_eval", tiny_eval() + Args{"--dataset", "things,custom:mine", "--set",
                                                      "data.custom.mine.list=" + list, "--set",
                                                      "data.custom.mine.disparity=pfm", "--iters",
                                                      "1", "--json", json}},
                    {"defom_eval", tiny_eval() + Args{"--dataset", "things", "--limit", "1",
                                                      "--json", limited}}});
  ASSERT_EQ(runs[0].exit_code, 0) << runs[0].describe();
  auto doc = read_json(json);
  ASSERT_TRUE(doc.contains("datasets")) << doc.dump(1);
  EXPECT_EQ(doc["model"]["iters"], 1);  // --iters over the config's 2
  EXPECT_EQ(doc["dataset_order"], nlohmann::json::array({"things", "custom:mine"}));
  const auto& t = doc["datasets"]["things"];
  const auto& c = doc["datasets"]["custom:mine"];
  EXPECT_EQ(c["images"], 2);
  EXPECT_EQ(c["epe"], t["epe"]);
  EXPECT_EQ(c["bad_pct"], t["bad_pct"]);
  for (int k = 0; k < 2; ++k)
    EXPECT_EQ(c["per_image"][k]["regions"]["all"]["values"],
              t["per_image"][k]["regions"]["all"]["values"])
        << k;

  // --limit 1: the first image only, said in the log.
  const ProcResult& r = runs[1];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(r.out, "== FlyingThings: 2 images (evaluating the first 1)"))
      << r.describe();
  doc = read_json(limited);
  EXPECT_EQ(doc["datasets"]["things"]["per_image"].size(), 1u);
}

TEST(CliEval, SweepScoresEveryVariantOfAFolder) {
  REQUIRE_SHARED_SET();
  TempDir tmp("cli_eval_sweep");
  // Two variants: the tiny config itself, and the same with one iteration.
  const std::string variants = tmp.file("variants");
  tmp.write("variants/a_two.yaml", defom::testing::tiny_model_yaml());
  tmp.write("variants/b_one.yaml", "include: a_two.yaml\neval:\n  valid_iters: 1\n");
  const std::string json = tmp.file("sweep.json"), table = tmp.file("table.md");
  const Args data = {"--set", "data.roots.sceneflow=" + shared_set().root, "--dataset", "things"};
  const std::string single = tmp.file("single.json"), failed_json = tmp.file("failed.json");
  const auto runs = run_binaries({
      {"defom_eval", Args{"--sweep", variants, "--fill-deterministic"} + data +
                         Args{"--json", json, "--table", table}},
      // The single evaluation of a_two's configuration.
      {"defom_eval", tiny_eval() + Args{"--dataset", "things", "--json", single}},
      // A checkpoint folder without the variants' <variant>.pth.
      {"defom_eval", Args{"--sweep", variants, "--ckpt-dir", tmp.file("none")} + data +
                         Args{"--json", failed_json}},
  });
  ProcResult r = runs[0];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(r.out, "=== variant 1/2: a_two")) << r.describe();
  EXPECT_TRUE(Contains(r.out, "=== variant 2/2: b_one")) << r.describe();
  EXPECT_TRUE(Contains(r.out, "=== ablation (2 variants)\n| variant | CCE | CFE | DI | SU |"))
      << r.describe();
  const auto doc = read_json(json);
  ASSERT_TRUE(doc.contains("variants")) << doc.dump(1);
  EXPECT_EQ(doc["failed"], 0);
  ASSERT_EQ(doc["variants"].size(), 2u);
  EXPECT_EQ(doc["variants"][0]["variant"], "a_two");
  EXPECT_EQ(doc["variants"][0]["model"]["iters"], 2);
  EXPECT_EQ(doc["variants"][1]["model"]["iters"], 1);
  const double epe_a = doc["variants"][0]["datasets"]["things"]["epe"].get<double>();
  const double epe_b = doc["variants"][1]["datasets"]["things"]["epe"].get<double>();
  EXPECT_NE(epe_a, epe_b);  // the variants' own iterations were used
  // The table file: one row per variant, the baseline's switches all off, the EPE column.
  const std::string md = slurp(table);
  EXPECT_EQ(md, doc["table"].get<std::string>());
  EXPECT_TRUE(Contains(md, "FlyingThings EPE |")) << md;
  EXPECT_TRUE(Contains(md, "| a_two |   |   |   |   | 11.11 | - |")) << md;
  char epe_cell[64];
  std::snprintf(epe_cell, sizeof epe_cell, " | %.3f |\n", epe_b);
  EXPECT_TRUE(Contains(md, std::string("| b_one |")) && Contains(md, epe_cell)) << md;

  // Variant a_two is the single evaluation's configuration: the same EPE.
  ASSERT_EQ(runs[1].exit_code, 0) << runs[1].describe();
  EXPECT_EQ(read_json(single)["datasets"]["things"]["epe"].get<double>(), epe_a);

  // --sweep-table rebuilds the table from the JSON of the sweep.
  r = run_binary("defom_eval", {"--sweep-table", json});
  EXPECT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(r.out, md)) << r.describe();

  // Without the variants' checkpoints each variant fails, named in its row and the log, and the
  // exit code says so.
  r = runs[2];
  EXPECT_EQ(r.exit_code, 1) << r.describe();
  EXPECT_TRUE(Contains(r.out, "error: variant a_two: checkpoint not found: " + tmp.file("none") +
                                  "/a_two.pth (expected <ckpt-dir>/<variant>.pth)"))
      << r.describe();
  EXPECT_TRUE(Contains(r.out, "=== ablation (2 variants, 2 failed)")) << r.describe();
  EXPECT_EQ(read_json(failed_json)["failed"], 2);
}

TEST(CliEval, RefusalsNameTheProblem) {
  REQUIRE_SHARED_SET();
  TempDir tmp("cli_eval_bad");
  tmp.write("variants/a.yaml", defom::testing::tiny_model_yaml());
  const std::string folder = tmp.file("variants");
  const std::string json = tmp.write("doc.json", "{\"model\": {}}\n");
  // The tiny model without dataset roots: --root decides where `things` is looked for.
  const std::string no_roots = tmp.write("no_roots.yaml", defom::testing::tiny_model_yaml());
  const std::string e = "defom_eval";
  expect_refusals({
      // The dataset: unknown, or its root missing.
      {e, tiny_eval() + Args{"--dataset", "flyingthings"},
       "eval.datasets = [flyingthings] (set at --dataset (eval.datasets=[\"flyingthings\"])): "
       "unknown dataset 'flyingthings' (did you mean 'things'?)"},
      {e,
       Args{"--config", no_roots, "--fill-deterministic", "--dataset", "things", "--root",
            tmp.file("nowhere")},
       "dataset root not found: " + tmp.file("nowhere") + "/SceneFlow"},
      // Options that exclude each other.
      {e, Args{"--sweep", folder, "--config", shared_set().config, "--fill-deterministic"},
       "defom_eval: error: --sweep takes the variant configs from its folder and the checkpoints "
       "from --ckpt-dir: do not combine it with --config or --ckpt"},
      {e, Args{"--sweep", folder, "--sweep-table", json}, "--sweep excludes --sweep-table"},
      {e, tiny_eval() + Args{"--submit", "--dav2-affine"}, "--submit excludes --dav2-affine"},
      {e, Args{"--sweep", folder}, "sweep: give either --ckpt-dir DIR or --fill-deterministic"},
      {e, Args{"--sweep", tmp.file("no_folder"), "--fill-deterministic"},
       "sweep: config folder not found: " + tmp.file("no_folder")},
      // Weights: none, a missing file.
      {e, Args{"--config", shared_set().config, "--dataset", "things"}, "no weights: pass --ckpt"},
      {e, Args{"--config", shared_set().config, "--dataset", "things", "--ckpt", tmp.file("w.pth")},
       tmp.file("w.pth")},
      // Values and flags.
      {e, tiny_eval() + Args{"--res", "eighth"},
       "--res: override 'eval.middlebury_res=eighth': 'eval.middlebury_res' must be F, H or Q"},
      {e, tiny_eval() + Args{"--on-error", "ignore"},
       "--on-error: override 'eval.on_error=ignore': 'eval.on_error' must be stop or skip"},
      // Flags of an earlier version name their replacement.
      {e, tiny_eval() + Args{"--valid-iters", "4"},
       "--valid-iters: was renamed --iters (eval.valid_iters)"},
      {e, tiny_eval() + Args{"--frobnicate"}, "--frobnicate"},
      {e, Args{"--sweep-table", tmp.file("none.json")}, "--sweep-table: cannot read "},
  });
}

// --sweep with --print-config prints each variant's resolved configuration (its own file with
// --set applied) under its name, and evaluates nothing.
TEST(CliEval, SweepPrintConfigShowsEachVariantAndRunsNothing) {
  TempDir tmp("cli_eval_sweep_print");
  const std::string variants = tmp.file("variants");
  tmp.write("variants/a_two.yaml", defom::testing::tiny_model_yaml());
  tmp.write("variants/b_one.yaml", "include: a_two.yaml\neval:\n  valid_iters: 1\n");
  const std::string json = tmp.file("sweep.json");
  const ProcResult r = run_binary(
      "defom_eval", {"--sweep", variants, "--fill-deterministic", "--set", "eval.scale_iters=0",
                     "--set", "data.datasets_root=/nowhere", "--json", json, "--print-config"});
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  const size_t a = r.out.find("# variant a_two\n"), b = r.out.find("# variant b_one\n");
  ASSERT_NE(a, std::string::npos) << r.describe();
  ASSERT_NE(b, std::string::npos) << r.describe();
  ASSERT_LT(a, b) << r.describe();
  EXPECT_TRUE(Contains(r.out.substr(a, b - a), "valid_iters: 2")) << r.describe();
  EXPECT_TRUE(Contains(r.out.substr(b), "valid_iters: 1")) << r.describe();
  EXPECT_TRUE(Contains(r.out.substr(b), "datasets_root: /nowhere")) << r.describe();
  EXPECT_FALSE(exists(json)) << "--print-config evaluated the sweep";
}

TEST(CliEval, PrintConfigAndHelp) {
  REQUIRE_SHARED_SET();
  const auto runs = defom::testing::run_binaries(
      {{"defom_eval",
        {"--config", shared_set().config, "--set", "eval.valid_iters=5", "--print-config"}},
       {"defom_eval", {"--help"}},
       // Every flag that decides the evaluation writes a key: --print-config shows them.
       {"defom_eval",
        {"--config", shared_set().config, "--dataset", "kitti15", "--dataset", "custom:x", "--set",
         "data.custom.x.list=x.txt", "--res", "quarter", "--root", "/data/sets", "--on-error",
         "skip", "--iters", "6", "--scale-iters", "0", "--print-config"}}});
  ProcResult r = runs[0];
  EXPECT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(r.out, "valid_iters: 5")) << r.describe();
  EXPECT_TRUE(Contains(r.out, "sceneflow: " + shared_set().root)) << r.describe();
  r = runs[1];
  EXPECT_EQ(r.exit_code, 0) << r.describe();
  for (const char* flag : {"--dataset", "--sweep", "--sweep-table", "--submit", "--save-dir"})
    EXPECT_TRUE(Contains(r.out, flag)) << flag;
  EXPECT_FALSE(Contains(r.out, "--valid-iters")) << "a renamed flag is not offered";
  r = runs[2];
  EXPECT_EQ(r.exit_code, 0) << r.describe();
  for (const char* line :
       {"  valid_iters: 6\n", "  scale_iters: 0\n", "  datasets: [kitti15, \"custom:x\"]\n",
        "  middlebury_res: Q\n", "  on_error: skip\n", "  datasets_root: /data/sets\n"})
    EXPECT_TRUE(Contains(r.out, line)) << line << r.describe();
}
