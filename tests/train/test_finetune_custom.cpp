// A user dataset end to end: defom_synth's list layout (data.custom) fine-tuned on for a few
// steps with validation on its test list, then evaluated: every number equals the one of the
// same images read through the Scene Flow reader (defom_synth's Scene Flow layout, same scenes).
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "data/datasets.h"
#include "synth/synth.h"
#include "run/eval.h"
#include "io/formats.h"
#include "synth_util.h"
#include "test_util.h"
#include "train/train_test_util.h"
#include "train/trainer.h"

using namespace defom;
namespace fs = std::filesystem;

namespace {

synth::SynthOptions synth_options(const std::string& out, const std::string& layout) {
  return defom::testing::small_synth(out, 4, 3, 24, layout);
}

Config finetune_config(const std::string& dir, const std::string& list_root) {
  Config c = defom::testing::tiny_train_config(dir, "custom_ft");
  c.train.num_steps = 2;
  c.train.val_freq = 2;
  c.eval.valid_iters = 3;
  c.train.train_datasets = {"custom:synth"};
  c.train.train_folds = {2};
  c.train.val_dataset = "custom:synth_test";
  c.data.custom["synth"].list = list_root + "/train.txt";
  c.data.custom["synth_test"].list = list_root + "/test.txt";
  validate(c);
  return c;
}

}  // namespace

TEST(FinetuneCustom, SynthListLayoutTrainsAndScoresAsTheSceneFlowReader) {
  defom::testing::TempDir tmp("ft_custom");
  const std::string sf = tmp.file("sceneflow"), lst = tmp.file("list");
  synth::generate_synthetic(synth_options(sf, "sceneflow"));
  synth::generate_synthetic(synth_options(lst, "list"));
  // The same bytes under both layouts (final pass, left-view disparity).
  EXPECT_EQ(
      defom::testing::slurp(lst + "/test/left/000001.png"),
      defom::testing::slurp(sf + "/FlyingThings3D/frames_finalpass/TEST/A/0000/left/0007.png"));
  EXPECT_EQ(defom::testing::slurp(lst + "/train/disparity/000000.pfm"),
            defom::testing::slurp(sf + "/FlyingThings3D/disparity/TRAIN/A/0000/left/0006.pfm"));

  Config cfg = finetune_config(tmp.str(), lst);
  cfg.data.roots["sceneflow"] = sf;
  std::ostringstream log;
  train::TrainerOptions topts;
  topts.log = &log;
  topts.validation = data::make_eval_dataset(cfg.train.val_dataset, cfg.data);
  topts.validation_protocol = eval::protocol_for_dataset(cfg.train.val_dataset, cfg.data);
  {
    train::Trainer trainer(cfg, topts);
    ASSERT_EQ(trainer.run(), 2);
  }
  EXPECT_NE(log.str().find("training on custom:synth: 8 samples"), std::string::npos) << log.str();
  const std::string ckpt = tmp.file("checkpoints/custom_ft/custom_ft.pth");
  ASSERT_TRUE(fs::exists(ckpt));

  // Evaluate the fine-tuned weights on both readers in one run; --save-dir output per set.
  infer::PredictorOptions popts;
  popts.ckpt = ckpt;
  Config eval_cfg = cfg;
  eval_cfg.eval.datasets = {"things", "custom:synth_test"};
  infer::Predictor predictor(eval_cfg, popts);
  run::EvalRunOptions ropts;
  ropts.evaluate.save_dir = tmp.file("eval");
  std::ostringstream elog;
  const auto doc = run::run_evaluation(predictor, eval_cfg, ropts, elog);
  const auto& things = doc["datasets"]["things"];
  const auto& custom = doc["datasets"]["custom:synth_test"];
  ASSERT_EQ(custom["images"], 3);
  EXPECT_EQ(custom["protocol"]["valid_rule"], things["protocol"]["valid_rule"]);
  // Every accuracy number, exactly: summaries and per-image values (the names, display names and
  // runtimes differ).
  for (const char* key : {"epe", "bad_pct", "regions", "images_skipped"})
    EXPECT_EQ(custom[key], things[key]) << key;
  ASSERT_EQ(custom["per_image"].size(), 3u);
  for (size_t i = 0; i < 3; ++i) {
    EXPECT_EQ(custom["per_image"][i]["regions"], things["per_image"][i]["regions"]) << i;
  }
  EXPECT_GT(custom["epe"].get<double>(), 0.0);
  // The validation during training scored the same weights on the same set with the same
  // iterations.
  std::ifstream jl(tmp.file("runs/custom_ft/train.jsonl"));
  bool validated = false;
  for (std::string line; std::getline(jl, line);) {
    const auto rec = nlohmann::json::parse(line);
    if (!rec.contains("validation")) continue;
    validated = true;
    EXPECT_EQ(rec["step"], 2);
    // The in-training model and the one loaded from its checkpoint differ in float rounding
    // (measured: EPE 8.142145008 vs 8.142144954, 7e-9 relative).
    const double epe = custom["epe"];
    EXPECT_NEAR(rec["validation"]["epe"].get<double>(), epe, 1e-6 * epe);
    EXPECT_NEAR(rec["validation"]["bad_pct"].get<double>(), custom["bad_pct"].get<double>(), 0.02);
  }
  EXPECT_TRUE(validated);
  // --save-dir: one folder per dataset (custom:<name> -> custom_<name>), three files per image.
  for (const char* f : {"0_000000_disp.pfm", "0_000000_disp.png", "2_000002_error.png"})
    EXPECT_TRUE(fs::exists(tmp.file(std::string("eval/custom_synth_test/") + f))) << f;
  EXPECT_EQ(io::read_pfm(tmp.file("eval/custom_synth_test/1_000001_disp.pfm")).size(),
            cv::Size(128, 64));
}
