// Sweeps that train (train/experiments.h): a 2x2 grid of tiny runs on synthetic data gives the
// numbers of the same runs made one by one; a split sweep (two processes) the same table; an
// interrupted sweep resumes to the same weights and numbers and skips what finished.
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <nlohmann/json.hpp>
#include <sstream>

#include "infer/predictor.h"
#include "io/checkpoint.h"
#include "run/eval.h"
#include "run/sweep.h"
#include "synth_util.h"
#include "test_util.h"
#include "train/trainer.h"

using namespace defom;
namespace fs = std::filesystem;

namespace {

void write_text(const std::string& path, const std::string& text) {
  fs::create_directories(fs::path(path).parent_path());
  std::ofstream(path) << text;
}

// The synthetic Scene Flow tree, made once for every test of this file.
const std::string& synthetic_root() {
  static defom::testing::TempDir dir("sweep_data");
  static const std::string root = [] {
    const auto o = defom::testing::small_synth(dir.file("Synthetic"), 4, 2);
    synth::generate_synthetic(o);
    return o.out;
  }();
  return root;
}

// A tiny baseline run (NCHW: channels-last weight gradients are not reproducible run to run):
// a 5.4M-parameter baseline (one GRU of 32 channels), batch 2, 1 step, crop 32x64, 1 iteration;
// evaluated on the 2 TEST pairs with 2 iterations.
std::string base_yaml() {
  return "model: {use_defom_context: false, use_defom_feature: false, depth_init: false,\n"
         "        scale_update: false, hidden_dims: [32, 32, 32], n_gru_layers: 1}\n"
         "train: {batch_size: 2, num_steps: 1, image_size: [32, 64], train_iters: 1,\n"
         "        scale_iters: 0, num_workers: 0, log_freq: 1, val_freq: 1000}\n"
         "eval: {valid_iters: 2, scale_iters: 0, datasets: [things]}\n"
         "data: {roots: {sceneflow: " +
         synthetic_root() + "}}\n";
}

run::TrainingSweepOptions grid_sweep(const std::string& base, const std::string& out) {
  run::TrainingSweepOptions o;
  o.base_configs = {base};
  o.grid = {run::parse_grid_axis("train.lr=1e-4,4e-4"),
            run::parse_grid_axis("model.corr_levels=1,2")};
  o.out = out;
  return o;
}

// The same run made by hand: the config, the Trainer, the evaluation.
nlohmann::json train_and_evaluate(const std::string& base,
                                  const std::vector<ConfigOverride>& overrides,
                                  const std::string& dir) {
  Config cfg = load_config({base}, overrides);
  cfg.train.name = "by_hand";
  cfg.train.checkpoint_dir = dir + "/checkpoints";
  cfg.train.log_dir = dir + "/runs";
  std::ostringstream log;
  train::TrainerOptions topts;
  topts.log = &log;
  {
    train::Trainer trainer(cfg, topts);
    EXPECT_EQ(trainer.run(), cfg.train.num_steps);
  }
  infer::PredictorOptions popts;
  popts.ckpt = dir + "/checkpoints/by_hand/by_hand.pth";
  Config eval_cfg = cfg;
  eval_cfg.eval.scale_iters = 0;
  eval_cfg.eval.datasets = {"things"};
  infer::Predictor predictor(eval_cfg, popts);
  run::EvalRunOptions ropts;
  return run::run_evaluation(predictor, eval_cfg, ropts, log);
}

void expect_same_numbers(const nlohmann::json& a, const nlohmann::json& b,
                         const std::string& what) {
  const auto& da = a.at("datasets").at("things");
  const auto& db = b.at("datasets").at("things");
  EXPECT_GT(da.at("epe").get<double>(), 0.0) << what;
  for (const char* key : {"epe", "bad_pct", "regions", "images"})
    EXPECT_EQ(da.at(key), db.at(key)) << what << ": " << key;
  ASSERT_EQ(da.at("per_image").size(), db.at("per_image").size()) << what;
  for (size_t i = 0; i < da.at("per_image").size(); ++i)
    EXPECT_EQ(da["per_image"][i]["regions"], db["per_image"][i]["regions"]) << what << " " << i;
}

}  // namespace

TEST(TrainingSweep, GridParsing) {
  auto a = run::parse_grid_axis("train.image_size=[64,96],[96, 128]");
  EXPECT_EQ(a.key, "train.image_size");
  EXPECT_EQ(a.values, (std::vector<std::string>{"[64,96]", "[96, 128]"}));
  for (const char* bad :
       {"train.lr", "=1,2", "train.lr=1e-4,,2e-4", "train.lr=", "a=[1,2", "train.lr=1e-4,1e-4"}) {
    EXPECT_THROW(run::parse_grid_axis(bad), std::invalid_argument) << bad;
  }
}

TEST(TrainingSweep, RefusesUnknownSharedAndOwnedKeys) {
  defom::testing::TempDir tmp("sweep_keys");
  const std::string base = tmp.file("base.yaml");
  write_text(base, base_yaml());
  auto o = grid_sweep(base, tmp.file("out"));
  o.grid.push_back(run::parse_grid_axis("train.no_such_key=1,2"));
  try {
    run::list_variants(o);
    ADD_FAILURE() << "no error";
  } catch (const std::exception& e) {
    EXPECT_NE(std::string(e.what()).find("no_such_key"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("variant base+lr=1e-4+corr_levels=1"), std::string::npos)
        << e.what();
  }
  o = grid_sweep(base, tmp.file("out"));
  o.overrides = {"train.lr=1e-3"};
  EXPECT_THROW(run::list_variants(o), std::invalid_argument);
  o.overrides = {"train.checkpoint_dir=/tmp/x"};
  EXPECT_THROW(run::list_variants(o), std::invalid_argument);
  o.overrides = {};
  o.rank = 2;
  o.world = 2;
  EXPECT_THROW(run::list_variants(o), std::invalid_argument);
}

TEST(TrainingSweep, GridRowsEqualTheSameRunsMadeSeparately) {
  defom::testing::TempDir tmp("sweep_grid");
  const std::string base = tmp.file("base.yaml");
  write_text(base, base_yaml());
  const auto variants = run::list_variants(grid_sweep(base, tmp.file("out")));
  ASSERT_EQ(variants.size(), 4u);
  EXPECT_EQ(variants[0].name, "base+lr=1e-4+corr_levels=1");
  EXPECT_EQ(variants[3].name, "base+lr=4e-4+corr_levels=2");
  EXPECT_EQ(variants[1].config.model.corr_levels, 2);
  EXPECT_DOUBLE_EQ(variants[2].config.train.lr, 4e-4);
  // Split over two processes (run one after the other here): each takes every second variant.
  std::ostringstream log0, log1;
  auto o = grid_sweep(base, tmp.file("out"));
  o.world = 2;
  o.rank = 0;
  const auto half = run::run_training_sweep(o, log0);
  EXPECT_EQ(half["variants"].size(), 2u) << log0.str();
  EXPECT_EQ(half["pending"].size(), 2u);
  o.rank = 1;
  const auto doc = run::run_training_sweep(o, log1);
  ASSERT_EQ(doc["variants"].size(), 4u) << log1.str();
  EXPECT_TRUE(doc["pending"].empty());
  EXPECT_EQ(doc["failed"], 0);
  const std::string table = doc["table"];
  EXPECT_EQ(defom::testing::slurp(tmp.file("out/sweep.md")), table);
  // One header, one separator, four rows, the grid's columns and the training time.
  EXPECT_EQ(std::count(table.begin(), table.end(), '\n'), 6) << table;
  EXPECT_NE(table.find("| train.lr | model.corr_levels |"), std::string::npos) << table;
  EXPECT_NE(table.find("training (s)"), std::string::npos) << table;
  for (size_t k = 0; k < 4; ++k) {
    const auto& row = doc["variants"][k];
    EXPECT_EQ(row["variant"], variants[k].name);
    EXPECT_EQ(row["grid"]["train.lr"], variants[k].grid[0].second);
    EXPECT_EQ(row["train"]["steps"], 1);
    const auto sep = tmp.file("separately" + std::to_string(k));
    const auto alone = train_and_evaluate(base,
                                          {"train.lr=" + variants[k].grid[0].second,
                                           "model.corr_levels=" + variants[k].grid[1].second},
                                          sep);
    expect_same_numbers(row, alone, variants[k].name);
    // The table shows the row's EPE.
    std::ostringstream epe;
    epe << std::fixed << std::setprecision(3) << row["datasets"]["things"]["epe"].get<double>();
    EXPECT_NE(table.find(epe.str()), std::string::npos) << table;
  }
  // Four different experiments: the numbers differ between variants.
  EXPECT_NE(doc["variants"][0]["datasets"]["things"]["epe"],
            doc["variants"][3]["datasets"]["things"]["epe"]);
}

TEST(TrainingSweep, InterruptedSweepResumesAndFinishedVariantsAreSkipped) {
  defom::testing::TempDir tmp("sweep_resume");
  write_text(tmp.file("base.yaml"), base_yaml());
  // A folder of two variants over the base (3 steps each: resume points every step).
  write_text(tmp.file("variants/a_corr1.yaml"),
             "include: ../base.yaml\nmodel: {corr_levels: 1}\ntrain: {num_steps: 3}\n");
  write_text(tmp.file("variants/b_corr2.yaml"),
             "include: ../base.yaml\nmodel: {corr_levels: 2}\ntrain: {num_steps: 3}\n");
  run::TrainingSweepOptions o;
  o.config_dir = tmp.file("variants");
  // Uninterrupted, for reference.
  o.out = tmp.file("whole");
  std::ostringstream log;
  const auto whole = run::run_training_sweep(o, log);
  ASSERT_EQ(whole["variants"].size(), 2u) << log.str();
  // Killed after step 2 of the first variant, then the same command again.
  o.out = tmp.file("resumed");
  o.stop_after = 1;
  std::ostringstream log1;
  const auto first = run::run_training_sweep(o, log1);
  EXPECT_TRUE(first["interrupted"].get<bool>());
  EXPECT_EQ(first["variants"].size(), 0u);
  EXPECT_EQ(first["pending"].size(), 2u);
  EXPECT_TRUE(fs::exists(tmp.file("resumed/checkpoints/a_corr1/latest.pth")));
  EXPECT_FALSE(fs::exists(tmp.file("resumed/checkpoints/a_corr1/a_corr1.pth")));
  o.stop_after = -1;
  std::ostringstream log2;
  const auto second = run::run_training_sweep(o, log2);
  EXPECT_NE(log2.str().find("variant a_corr1: resuming"), std::string::npos) << log2.str();
  EXPECT_NE(log2.str().find("resumed " + tmp.file("resumed/checkpoints/a_corr1/latest.pth") +
                            " at step 1"),
            std::string::npos)
      << log2.str();
  ASSERT_EQ(second["variants"].size(), 2u) << log2.str();
  for (size_t k = 0; k < 2; ++k) {
    const auto& name = whole["variants"][k]["variant"].get<std::string>();
    expect_same_numbers(second["variants"][k], whole["variants"][k], name);
    // Bit-identical weights (exact resume).
    const auto a = io::load_state_dict(tmp.file("whole/checkpoints/" + name + "/" + name + ".pth"));
    const auto b =
        io::load_state_dict(tmp.file("resumed/checkpoints/" + name + "/" + name + ".pth"));
    ASSERT_EQ(a.size(), b.size());
    for (size_t i = 0; i < a.size(); ++i) {
      EXPECT_EQ(a[i].first, b[i].first);
      EXPECT_TRUE(torch::equal(a[i].second, b[i].second)) << name << " " << a[i].first;
    }
  }
  EXPECT_EQ(second["variants"][0]["train"]["sessions"], 2);
  // Run again: nothing is trained or evaluated.
  const auto final_a = tmp.file("resumed/checkpoints/a_corr1/a_corr1.pth");
  const auto mtime = fs::last_write_time(final_a);
  std::ostringstream log3;
  const auto third = run::run_training_sweep(o, log3);
  EXPECT_NE(log3.str().find("variant a_corr1: done, skipped"), std::string::npos) << log3.str();
  EXPECT_NE(log3.str().find("variant b_corr2: done, skipped"), std::string::npos) << log3.str();
  EXPECT_EQ(log3.str().find("training on"), std::string::npos) << log3.str();
  EXPECT_EQ(fs::last_write_time(final_a), mtime);
  EXPECT_EQ(third["table"], second["table"]);
  // Another budget into the same folder is refused, naming what changed; nothing is touched.
  o.overrides = {"train.num_steps=5"};
  try {
    std::ostringstream log4;
    run::run_training_sweep(o, log4);
    ADD_FAILURE() << "no error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("another configuration"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("num_steps: 3"), std::string::npos) << e.what();
  }
  EXPECT_EQ(fs::last_write_time(final_a), mtime);
}
