// Evaluation sharded over ranks (EvaluateOptions::shard): each rank's results, exchanged through
// the all-reduce, give every rank exactly the numbers of one process evaluating everything, with
// regions, skipped images and unreadable samples. Also the custom protocols' defaults.
#include <gtest/gtest.h>

#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "data/datasets.h"
#include "eval/evaluate.h"
#include "infer/predictor_test_util.h"
#include "io/formats.h"
#include "test_util.h"

using namespace defom;

namespace {

ModelConfig baseline_model() {
  ModelConfig c;
  c.use_defom_context = c.use_defom_feature = c.depth_init = c.scale_update = false;
  return c;
}

// Thrown by a reducer that only records what it was given.
struct Recorded {};

// A custom set of 4 samples at 32x64: masks (a "noc" region), one image without valid pixels
// (skipped), one unreadable disparity file.
CustomDatasetConfig write_set(const defom::testing::TempDir& t) {
  std::string list;
  for (int k = 0; k < 4; ++k) {
    cv::Mat left(32, 64, CV_8UC3), right(32, 64, CV_8UC3);
    cv::RNG rng(10 + k);
    rng.fill(left, cv::RNG::UNIFORM, 0, 255);
    rng.fill(right, cv::RNG::UNIFORM, 0, 255);
    const std::string s = std::to_string(k);
    EXPECT_TRUE(cv::imwrite(t.file("l" + s + ".png"), left));
    EXPECT_TRUE(cv::imwrite(t.file("r" + s + ".png"), right));
    cv::Mat d(32, 64, CV_32FC1);
    rng.fill(d, cv::RNG::UNIFORM, 0.5, 20.0);
    if (k == 2) d.setTo(std::numeric_limits<float>::infinity());  // no valid pixel
    io::write_pfm(t.file("d" + s + ".pfm"), d);
    cv::Mat mask(32, 64, CV_8UC1, cv::Scalar(255));
    mask(cv::Rect(0, 0, 8 + 8 * k, 32)).setTo(0);
    EXPECT_TRUE(cv::imwrite(t.file("m" + s + ".png"), mask));
    list += "l" + s + ".png r" + s + ".png d" + s + ".pfm m" + s + ".png\n";
  }
  std::ofstream(t.file("d3.pfm")) << "Pf\n64 32\n-1.0\ntruncated";  // unreadable
  std::ofstream(t.file("list.txt")) << list;
  CustomDatasetConfig c;
  c.list = t.file("list.txt");
  c.mask_use = "noc";
  return c;
}

nlohmann::json without_runtimes(nlohmann::json j) {
  j.erase("runtime");
  j.erase("summary_line");  // its FPS part
  for (auto& im : j["per_image"]) im.erase("runtime_s");
  return j;
}

// One process evaluating everything against three ranks exchanging records.
void expect_ranks_equal_single_process(const CustomDatasetConfig& c) {
  auto ds = data::make_custom_dataset("custom:s", c);
  const eval::Protocol protocol = eval::custom_protocol("custom:s", c);
  infer::PredictorOptions po;
  po.fill_deterministic = true;
  infer::Predictor predictor(defom::testing::predictor_config(baseline_model(), 2, 0), po);
  eval::EvaluateOptions opts;
  opts.on_error = OnError::skip;
  const auto single = eval::evaluate_dataset(predictor, *ds, protocol, opts);
  ASSERT_EQ(single.errors, 1);
  ASSERT_EQ(single.accumulator.images().size(), 3u);
  const auto want = without_runtimes(single.accumulator.to_json(true));
  ASSERT_EQ(want["images_skipped"], 1) << want.dump(1);
  ASSERT_TRUE(want["regions"].contains("noc")) << want.dump(1);
  ASSERT_EQ(want["regions"]["all"]["pooled_sums"]["bad_counts"].size(),
            c.bad_thresholds.empty() ? 5u : c.bad_thresholds.size());

  // Three ranks, run one after the other: first each rank's own records, then each rank again
  // with a reducer that adds the others' records (what the all-reduce does).
  const int world = 3;
  std::vector<std::vector<double>> own(world);
  for (int r = 0; r < world; ++r) {
    eval::EvaluateOptions o = opts;
    o.shard.rank = r;
    o.shard.count = world;
    o.shard.all_reduce_sum = [&, r](std::vector<double>& v) {
      own[r] = v;
      throw Recorded{};
    };
    EXPECT_THROW(eval::evaluate_dataset(predictor, *ds, protocol, o), Recorded);
  }
  for (int r = 0; r < world; ++r) {
    SCOPED_TRACE("rank " + std::to_string(r));
    int progress = 0;
    eval::EvaluateOptions o = opts;
    o.shard.rank = r;
    o.shard.count = world;
    o.shard.progress = [&] { ++progress; };
    o.shard.all_reduce_sum = [&](std::vector<double>& v) {
      EXPECT_EQ(v.size(), own[r].size());  // (the values differ in the runtimes only)
      for (int q = 0; q < world; ++q)
        if (q != r)
          for (size_t i = 0; i < v.size(); ++i) v[i] += own[q][i];
    };
    const auto got = eval::evaluate_dataset(predictor, *ds, protocol, o);
    EXPECT_EQ(progress, r == 0 ? 2 : 1);  // samples r, r + 3
    EXPECT_EQ(got.errors, 1);
    EXPECT_EQ(without_runtimes(got.accumulator.to_json(true)), want);
    // The summary line up to its FPS part.
    const auto untimed = [](const std::string& l) { return l.substr(0, l.rfind(", ")); };
    EXPECT_EQ(untimed(got.accumulator.summary().summary_line()),
              untimed(single.accumulator.summary().summary_line()));
  }
}

}  // namespace

TEST(EvalSharded, EveryRankGetsTheSingleProcessNumbers) {
  defom::testing::TempDir t("eval_shard");
  expect_ranks_equal_single_process(write_set(t));
}

// The records carry as many Bad-N counts as the protocol reports.
TEST(EvalSharded, OwnBadThresholdsCrossTheRanks) {
  defom::testing::TempDir t("eval_shard");
  CustomDatasetConfig c = write_set(t);
  c.bad_thresholds = {1, 2.5, 7, 12, 15, 20, 25, 30};
  expect_ranks_equal_single_process(c);
}

TEST(EvalSharded, CustomProtocolDefaultsFollowTheSparseFlag) {
  CustomDatasetConfig c;
  c.sparse = true;
  eval::Protocol p = eval::custom_protocol("custom:k", c);
  EXPECT_EQ(p.bad_threshold, 3.0);  // KITTI
  EXPECT_EQ(p.valid_rule(), eval::kitti_protocol().valid_rule());
  EXPECT_EQ(p.bad_label, "Out3");
  c.sparse = false;
  p = eval::custom_protocol("custom:k", c);
  EXPECT_EQ(p.bad_threshold, 1.0);  // Scene Flow
  EXPECT_EQ(p.valid_rule(), eval::things_protocol().valid_rule());
  c.bad_threshold = 2.5;
  c.max_disparity = 300;
  p = eval::custom_protocol("custom:k", c);
  EXPECT_EQ(p.bad_threshold, 2.5);
  EXPECT_EQ(p.bad_label, "Out2.5");
  EXPECT_TRUE(p.is_valid(299.0f));
  EXPECT_FALSE(p.is_valid(300.0f));
  DataConfig d;
  d.custom["k"] = c;
  EXPECT_EQ(eval::protocol_for_dataset("custom:k", d).display_name, "custom:k");
  EXPECT_EQ(eval::protocol_for_dataset("middlebury", d, MiddleburyRes::Q).display_name,
            "MiddleburyQ");
  EXPECT_THROW(eval::protocol_for_dataset("custom:x", d), std::invalid_argument);
}
