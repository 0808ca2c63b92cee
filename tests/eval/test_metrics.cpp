#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <limits>
#include <opencv2/core.hpp>
#include <random>
#include <string>
#include <vector>

#include "eval/metrics.h"
#include "eval_test_util.h"
#include "io/formats.h"
#include "test_util.h"

namespace fs = std::filesystem;
using defom::testing::TempDir;
using namespace defom::eval;

namespace {

using defom::testing::kInf;
using defom::testing::kNaN;
using defom::testing::row;

// gt + err, both 1-row maps (values exactly representable).
ImageMetrics eval_errors(const std::vector<float>& errs, const Protocol& p, float gt = 10.f,
                         const std::string& name = "") {
  std::vector<float> g(errs.size(), gt), pr(errs.size());
  for (std::size_t i = 0; i < errs.size(); ++i) pr[i] = gt + errs[i];
  return evaluate_image(row(pr), row(g), {}, p, {}, name);
}

}  // namespace

// ---- per-image metrics on a 3x4 map -------------------------------------------------------

TEST(Metrics, EveryMetricOnA3x4Map) {
  // Errors (row-major) and their sorted order: 0 .25 .5 .75 1 1.5 2 2.5 3 4 5 10.
  const float errs[12] = {0, 0.5f, 1, 1.5f, 2, 3, 4, 5, 0.25f, 0.75f, 2.5f, 10};
  cv::Mat gt(3, 4, CV_32FC1, cv::Scalar(10.f)), pred(3, 4, CV_32FC1);
  for (int i = 0; i < 12; ++i) pred.at<float>(i / 4, i % 4) = 10.f + errs[i];
  const ImageMetrics m = evaluate_image(pred, gt, {}, eth3d_protocol());
  ASSERT_TRUE(m.ok());
  EXPECT_EQ(m.all.pixels, 12);
  EXPECT_EQ(m.all.sums.count, 12);
  ASSERT_TRUE(m.all.values.has_value());
  const MetricValues& v = *m.all.values;
  EXPECT_DOUBLE_EQ(v.epe, 30.5 / 12);
  EXPECT_DOUBLE_EQ(v.rms, std::sqrt(164.375 / 12));
  // e > t strictly: 0.5, 1, 2, 3 and 4 are themselves errors and must not count.
  EXPECT_DOUBLE_EQ(v.bad[0], 9.0 / 12);        // > 0.5
  EXPECT_DOUBLE_EQ(v.bad[1], 7.0 / 12);        // > 1
  EXPECT_DOUBLE_EQ(v.bad[2], 5.0 / 12);        // > 2
  EXPECT_DOUBLE_EQ(v.bad[3], 3.0 / 12);        // > 3
  EXPECT_DOUBLE_EQ(v.bad[4], 2.0 / 12);        // > 4
  EXPECT_DOUBLE_EQ(v.d1, 3.0 / 12);            // > 3 and > 0.5 (5 % of 10)
  EXPECT_DOUBLE_EQ(v.bad_protocol, 7.0 / 12);  // ETH3D: > 1
  EXPECT_EQ(m.all.sums.bad_counts[2], 5);
  EXPECT_DOUBLE_EQ(m.all.sums.sum_err, 30.5);
  EXPECT_DOUBLE_EQ(m.all.sums.sum_sq_err, 164.375);
  // Nearest rank, n = 12: A50 -> index ceil(6)-1 = 5, A90 -> ceil(10.8)-1 = 10,
  // A95 -> ceil(11.4)-1 = 11, A99 -> ceil(11.88)-1 = 11.
  ASSERT_TRUE(v.quantiles.has_value());
  EXPECT_DOUBLE_EQ((*v.quantiles)[0], 1.5);
  EXPECT_DOUBLE_EQ((*v.quantiles)[1], 5.0);
  EXPECT_DOUBLE_EQ((*v.quantiles)[2], 10.0);
  EXPECT_DOUBLE_EQ((*v.quantiles)[3], 10.0);
}

TEST(Metrics, QuantilesNearestRankExactMultiples) {
  // n = 10: A50 -> index 4, A90 -> index 8 (0.9*10 is exactly 9), A95 -> 9, A99 -> 9.
  std::vector<float> errs;
  for (int i = 1; i <= 10; ++i) errs.push_back(static_cast<float>(i));
  const ImageMetrics m = eval_errors(errs, eth3d_protocol(), 100.f);
  ASSERT_TRUE(m.all.values && m.all.values->quantiles);
  const auto& q = *m.all.values->quantiles;
  EXPECT_DOUBLE_EQ(q[0], 5.0);
  EXPECT_DOUBLE_EQ(q[1], 9.0);
  EXPECT_DOUBLE_EQ(q[2], 10.0);
  EXPECT_DOUBLE_EQ(q[3], 10.0);
  // A single pixel: every quantile is its error.
  const ImageMetrics one = eval_errors({2.5f}, eth3d_protocol());
  for (double x : *one.all.values->quantiles) EXPECT_DOUBLE_EQ(x, 2.5);
}

TEST(Metrics, D1NeedsBothAbsoluteAndRelativeError) {
  // gt 100: e 4 (4 %), 5 (exactly 5 %), 6 (6 %); gt 10: e 3.5 (35 %), 3 (exactly 3 px).
  const cv::Mat gt = row({100, 100, 100, 10, 10});
  const cv::Mat pred = row({104, 105, 106, 13.5f, 13});
  const ImageMetrics m = evaluate_image(pred, gt, {}, kitti_protocol());
  ASSERT_TRUE(m.ok());
  EXPECT_EQ(m.all.sums.d1_count, 2);            // 6 and 3.5
  EXPECT_EQ(m.all.sums.protocol_bad_count, 4);  // KITTI Out3: > 3 px
  EXPECT_DOUBLE_EQ(m.all.values->d1, 0.4);
  EXPECT_DOUBLE_EQ(m.all.values->bad_protocol, 0.8);
  EXPECT_DOUBLE_EQ(m.all.values->bad[3], 0.8);
}

TEST(Metrics, AcceptsDoubleMapsAndChecksSizes) {
  cv::Mat gt(2, 2, CV_64FC1, cv::Scalar(5.0)), pred(2, 2, CV_64FC1, cv::Scalar(6.0));
  const ImageMetrics m = evaluate_image(pred, gt, {}, eth3d_protocol());
  EXPECT_DOUBLE_EQ(m.all.values->epe, 1.0);
  EXPECT_THROW(evaluate_image(row({1, 2}), row({1, 2, 3}), {}, eth3d_protocol()),
               std::invalid_argument);
  EXPECT_THROW(evaluate_image(row({1, 2}), row({1, 2}), row({1}), eth3d_protocol()),
               std::invalid_argument);
  cv::Mat three(1, 2, CV_32FC3, cv::Scalar(1, 1, 1));
  EXPECT_THROW(evaluate_image(three, three, {}, eth3d_protocol()), std::invalid_argument);
  EXPECT_THROW(evaluate_image(cv::Mat(), row({1}), {}, eth3d_protocol()), std::invalid_argument);
}

// ---- valid-pixel rules ----------------------------------------------------------------------

TEST(Protocols, ThingsValidRule) {
  const Protocol p = things_protocol();
  EXPECT_TRUE(p.is_valid(10.f));
  EXPECT_TRUE(p.is_valid(-10.f));  // |gt| < 192
  EXPECT_TRUE(p.is_valid(191.9f));
  EXPECT_TRUE(p.is_valid(0.f));
  EXPECT_FALSE(p.is_valid(192.f));  // exactly on the bound
  EXPECT_FALSE(p.is_valid(-192.f));
  EXPECT_FALSE(p.is_valid(500.f));
  EXPECT_FALSE(p.is_valid(kInf));
  EXPECT_FALSE(p.is_valid(-kInf));
  EXPECT_FALSE(p.is_valid(kNaN));
  EXPECT_FALSE(p.is_valid(10.f, false));
  // The valid mask: >= 0.5 (0.5 itself is valid), NaN is not.
  const cv::Mat gt = row({10, 10, 10, 10, 192, -191});
  const cv::Mat valid = row({1, 0.5f, 0.49f, kNaN, 1, 1});
  const ImageMetrics m = evaluate_image(gt, gt, valid, p);
  EXPECT_EQ(m.all.pixels, 3);  // pixels 0, 1, 5
  const cv::Mat vm = valid_mask(gt, valid, p);
  ASSERT_EQ(vm.type(), CV_8UC1);
  const unsigned char expect[6] = {255, 255, 0, 0, 0, 255};
  for (int i = 0; i < 6; ++i) EXPECT_EQ(vm.at<unsigned char>(0, i), expect[i]) << i;
}

TEST(Protocols, KittiValidRule) {
  const Protocol p = kitti_protocol("2012");
  EXPECT_FALSE(p.is_valid(0.f));  // 0 = no ground truth
  EXPECT_FALSE(p.is_valid(-1.f));
  EXPECT_TRUE(p.is_valid(1.f / 256));
  EXPECT_TRUE(p.is_valid(250.f));
  EXPECT_FALSE(p.is_valid(kInf));  // finite required (an assumption: KITTI PNGs hold no inf)
  EXPECT_FALSE(p.is_valid(kNaN));
  // 8-bit masks: non-zero = set (0/1 and 0/255 alike).
  const cv::Mat gt = row({5, 5, 5, 0});
  cv::Mat valid(1, 4, CV_8UC1);
  valid.at<unsigned char>(0, 0) = 1;
  valid.at<unsigned char>(0, 1) = 255;
  valid.at<unsigned char>(0, 2) = 0;
  valid.at<unsigned char>(0, 3) = 1;
  EXPECT_EQ(evaluate_image(gt, gt, valid, p).all.pixels, 2);
}

TEST(Protocols, MiddleburyValidRule) {
  const Protocol p = middlebury_protocol('F');
  EXPECT_TRUE(p.is_valid(999.9f));
  EXPECT_FALSE(p.is_valid(1000.f));  // gt < 1000
  EXPECT_FALSE(p.is_valid(kInf));    // inf = unknown in MiddEval3 PFMs
  EXPECT_FALSE(p.is_valid(-kInf));
  EXPECT_FALSE(p.is_valid(kNaN));
  EXPECT_TRUE(p.is_valid(0.f));
  EXPECT_TRUE(p.is_valid(-5.f));  // the reference has no lower bound
}

TEST(Protocols, Eth3dValidRule) {
  const Protocol p = eth3d_protocol();
  EXPECT_TRUE(p.is_valid(1023.5f));
  EXPECT_FALSE(p.is_valid(1024.f));
  EXPECT_FALSE(p.is_valid(kInf));
  EXPECT_FALSE(p.is_valid(kNaN));
  EXPECT_TRUE(p.is_valid(0.f));
  // inf and NaN ground truth never reach the error sums.
  const cv::Mat gt = row({1, kInf, kNaN, 2000, 3});
  const cv::Mat pred = row({2, 5, 5, 5, 3});
  const ImageMetrics m = evaluate_image(pred, gt, {}, p);
  EXPECT_EQ(m.all.pixels, 2);
  EXPECT_DOUBLE_EQ(m.all.values->epe, 0.5);
}

TEST(Protocols, ReferenceSettingsAsData) {
  const Protocol t = things_protocol();
  EXPECT_EQ(t.bad_threshold, 1.0);
  EXPECT_EQ(t.bad_averaging, Averaging::kPooled);
  EXPECT_EQ(t.epe_averaging, Averaging::kPerImageMean);
  EXPECT_EQ(t.bad_label, "Out1.0");
  const Protocol k = kitti_protocol();
  EXPECT_EQ(k.bad_threshold, 3.0);
  EXPECT_EQ(k.bad_averaging, Averaging::kPooled);
  EXPECT_EQ(k.display_name, "KITTI2015");
  const Protocol m = middlebury_protocol('Q');
  EXPECT_EQ(m.bad_threshold, 2.0);
  EXPECT_EQ(m.bad_averaging, Averaging::kPerImageMean);
  EXPECT_EQ(m.display_name, "MiddleburyQ");
  const Protocol e = eth3d_protocol();
  EXPECT_EQ(e.bad_threshold, 1.0);
  EXPECT_EQ(e.bad_averaging, Averaging::kPerImageMean);
  for (const Protocol& p : {t, k, m, e}) EXPECT_EQ(p.epe_averaging, Averaging::kPerImageMean);

  EXPECT_EQ(protocol_by_name("things").name, "things");
  EXPECT_EQ(protocol_by_name("kitti12").display_name, "KITTI2012");
  EXPECT_EQ(protocol_by_name("kitti15").display_name, "KITTI2015");
  EXPECT_EQ(protocol_by_name("middlebury_H").display_name, "MiddleburyH");
  EXPECT_EQ(protocol_by_name("eth3d").name, "eth3d");
  EXPECT_THROW(protocol_by_name("middlebury_X"), std::invalid_argument);
  EXPECT_THROW(protocol_by_name("sintel"), std::invalid_argument);
  EXPECT_THROW(kitti_protocol("2013"), std::invalid_argument);
  EXPECT_THROW(middlebury_protocol('A'), std::invalid_argument);
  EXPECT_EQ(t.valid_rule(), "valid >= 0.5 && |gt| < 192 && isfinite(gt)");
  EXPECT_EQ(k.valid_rule(), "valid >= 0.5 && gt > 0 && isfinite(gt)");
}

// ---- n/a --------------------------------------------------------------------------------------

TEST(Metrics, EmptyValidMaskIsNotApplicableNeverNaN) {
  const cv::Mat gt = row({0, 0, -1});  // nothing valid for KITTI
  const ImageMetrics m = evaluate_image(row({1, 2, 3}), gt, {}, kitti_protocol(), {}, "empty");
  EXPECT_FALSE(m.ok());
  EXPECT_EQ(m.all.status, RegionStatus::kNoValidPixels);
  EXPECT_FALSE(m.all.values.has_value());
  EXPECT_EQ(m.all.pixels, 0);
  const nlohmann::json j = to_json(m);
  EXPECT_TRUE(j["regions"]["all"]["values"].is_null());
  EXPECT_EQ(j["regions"]["all"]["status"], "no_valid_pixels");

  Accumulator acc(kitti_protocol());
  acc.add(m);
  DatasetSummary s = acc.summary();
  EXPECT_FALSE(s.epe.has_value());
  EXPECT_FALSE(s.bad.has_value());
  EXPECT_EQ(s.all.images_skipped, 1);
  EXPECT_EQ(s.summary_line(),
            "Validation KITTI2015: EPE n/a, Out3 n/a (skipped 1 of 1 images: 1 without valid "
            "pixels)");
  const std::string dumped = acc.to_json().dump();
  EXPECT_EQ(dumped.find("nan"), std::string::npos) << dumped;
  EXPECT_EQ(dumped.find("NaN"), std::string::npos) << dumped;

  // A valid image besides: the empty one is skipped for the means and counted.
  acc.add(eval_errors({0, 4}, kitti_protocol()));
  s = acc.summary();
  EXPECT_EQ(s.images, 2);
  EXPECT_EQ(s.all.images_used, 1);
  EXPECT_EQ(s.all.images_skipped, 1);
  ASSERT_TRUE(s.epe.has_value());
  EXPECT_DOUBLE_EQ(*s.epe, 2.0);
  EXPECT_DOUBLE_EQ(*s.bad, 0.5);
  EXPECT_EQ(s.summary_line(),
            "Validation KITTI2015: EPE 2.0, Out3 50.0 (skipped 1 of 2 images: 1 without valid "
            "pixels)");
}

TEST(Metrics, NonFinitePredictionIsNotApplicable) {
  const ImageMetrics m = evaluate_image(row({1, kNaN, kInf}), row({1, 2, 3}), {}, eth3d_protocol());
  EXPECT_EQ(m.all.status, RegionStatus::kNonFinitePrediction);
  EXPECT_FALSE(m.all.values.has_value());
  EXPECT_EQ(m.all.pixels, 3);
  EXPECT_EQ(m.all.nonfinite_predictions, 2);
  // A NaN prediction at an invalid pixel does not matter.
  const ImageMetrics ok = evaluate_image(row({1, kNaN}), row({1, kInf}), {}, eth3d_protocol());
  EXPECT_TRUE(ok.ok());
  Accumulator acc(things_protocol());
  acc.add(m);
  acc.add(eval_errors({0.5f}, things_protocol()));
  const DatasetSummary s = acc.summary();
  EXPECT_EQ(s.all.images_skipped_nonfinite, 1);
  EXPECT_EQ(s.summary_line(),
            "Validation FlyingThings: EPE 0.5, Out1.0 0.0 (skipped 1 of 2 images: 1 with "
            "non-finite predictions)");
}

// ---- per dataset: pooled vs per-image ----------------------------------------------------

namespace {
// Image A: errors {0, 3} (EPE 1.5, Bad1 1/2, Bad2 1/2); image B: {0, 0, 0, 0.5}
// (EPE 0.125, Bad1 0, Bad2 0). Per-image means: EPE 0.8125, Bad1 0.25, Bad2 0.25.
// Pooled: EPE 3.5/6, Bad1 1/6, Bad2 1/6.
Accumulator two_images(const Protocol& p) {
  Accumulator acc(p);
  acc.add(eval_errors({0, 3}, p, 10.f, "A"), 0.5);
  acc.add(eval_errors({0, 0, 0, 0.5f}, p, 10.f, "B"), 0.5);
  return acc;
}
}  // namespace

TEST(Accumulator, PooledVersusPerImageMean) {
  const DatasetSummary s = two_images(things_protocol()).summary();
  ASSERT_TRUE(s.all.mean && s.all.pooled);
  EXPECT_DOUBLE_EQ(s.all.mean->epe, 0.8125);
  EXPECT_DOUBLE_EQ(s.all.pooled->epe, 3.5 / 6);
  EXPECT_DOUBLE_EQ(s.all.mean->bad[1], 0.25);
  EXPECT_DOUBLE_EQ(s.all.pooled->bad[1], 1.0 / 6);
  EXPECT_DOUBLE_EQ(s.all.mean->rms, (std::sqrt(4.5) + 0.25) / 2);
  EXPECT_DOUBLE_EQ(s.all.pooled->rms, std::sqrt(9.25 / 6));
  EXPECT_FALSE(s.all.pooled->quantiles.has_value());
  ASSERT_TRUE(s.all.mean->quantiles.has_value());
  EXPECT_DOUBLE_EQ((*s.all.mean->quantiles)[0], 0.0);   // A50: A 0, B 0
  EXPECT_DOUBLE_EQ((*s.all.mean->quantiles)[3], 1.75);  // A99: A 3, B 0.5
  EXPECT_EQ(s.all.pixels, 6);
  EXPECT_EQ(s.all.pooled_sums.count, 6);
  EXPECT_EQ(s.all.pooled_sums.protocol_bad_count, 1);
  // Things: EPE per-image mean, Out1.0 pooled.
  EXPECT_DOUBLE_EQ(*s.epe, 0.8125);
  EXPECT_DOUBLE_EQ(*s.bad, 1.0 / 6);
  EXPECT_EQ(s.summary_line(),
            "Validation FlyingThings: EPE 0.8125, Out1.0 16.666666666666664, 2.00-FPS (0.500s)");
}

TEST(Accumulator, ReferenceSummaryLines) {
  EXPECT_EQ(two_images(kitti_protocol("2015")).summary().summary_line(),
            "Validation KITTI2015: EPE 0.8125, Out3 0.0, 2.00-FPS (0.500s)");
  // Middlebury and ETH3D: mean of per-image rates, no FPS.
  const DatasetSummary mid = two_images(middlebury_protocol('H')).summary();
  EXPECT_DOUBLE_EQ(*mid.bad, 0.25);
  EXPECT_EQ(mid.summary_line(), "Validation MiddleburyH: EPE 0.8125, Out2 25.0");
  EXPECT_EQ(two_images(eth3d_protocol()).summary().summary_line(),
            "Validation ETH3D: EPE 0.812500, Out1 25.000000");
  // No runtimes: no FPS part.
  Accumulator acc(things_protocol());
  acc.add(eval_errors({2}, things_protocol()));
  EXPECT_EQ(acc.summary().summary_line(), "Validation FlyingThings: EPE 2.0, Out1.0 100.0");
}

TEST(Accumulator, RuntimeSkipsTheFirst51Images) {
  Accumulator acc(kitti_protocol());
  for (int i = 0; i < 53; ++i) acc.add(eval_errors({1}, kitti_protocol()), i < 51 ? 1.0 : 0.25);
  const DatasetSummary s = acc.summary();
  ASSERT_TRUE(s.mean_runtime_s.has_value());
  EXPECT_DOUBLE_EQ(*s.mean_runtime_s, 0.25);
  EXPECT_EQ(s.runtimes_averaged, 2);
  EXPECT_EQ(s.summary_line(), "Validation KITTI2015: EPE 1.0, Out3 0.0, 4.00-FPS (0.250s)");
}

TEST(Accumulator, RegionsSharesAndDetailLine) {
  // Errors 0, 1, 2, 3 at gt 10; "noc" = the first two pixels, "occ" = the last one.
  const Protocol p = middlebury_protocol('H');
  const cv::Mat gt = row({10, 10, 10, 10});
  const cv::Mat pred = row({10, 11, 12, 13});
  cv::Mat noc = row({1, 1, 0, 0}), occ = row({0, 0, 0, 1});
  const ImageMetrics m = evaluate_image(pred, gt, {}, p, {{"occ", occ}, {"noc", noc}}, "img");
  ASSERT_TRUE(m.ok());
  ASSERT_NE(m.region("noc"), nullptr);
  EXPECT_EQ(m.region("missing"), nullptr);
  EXPECT_DOUBLE_EQ(m.all.values->epe, 1.5);
  EXPECT_DOUBLE_EQ(m.region("noc")->values->epe, 0.5);
  EXPECT_DOUBLE_EQ(m.region("occ")->values->epe, 3.0);
  EXPECT_DOUBLE_EQ(*m.share("noc"), 0.5);
  EXPECT_DOUBLE_EQ(*m.share("occ"), 0.25);
  EXPECT_THROW(evaluate_image(pred, gt, {}, p, {{"all", noc}}), std::invalid_argument);

  // An image whose occluded region is empty: n/a for that region only.
  const ImageMetrics m2 =
      evaluate_image(pred, gt, {}, p, {{"occ", row({0, 0, 0, 0})}, {"noc", noc}}, "img2");
  EXPECT_TRUE(m2.ok());
  EXPECT_EQ(m2.region("occ")->status, RegionStatus::kNoValidPixels);

  Accumulator acc(p);
  acc.add(m);
  acc.add(m2);
  const DatasetSummary s = acc.summary();
  ASSERT_EQ(s.regions.size(), 2u);
  EXPECT_EQ(s.regions[0].name, "occ");
  EXPECT_EQ(s.regions[0].images_used, 1);
  EXPECT_EQ(s.regions[0].images_skipped, 1);
  EXPECT_DOUBLE_EQ(*s.regions[0].share_mean, 0.125);  // (0.25 + 0) / 2
  EXPECT_DOUBLE_EQ(*s.all.share_mean, 1.0);
  EXPECT_EQ(s.detail_line(),
            "Validation MiddleburyH: All(100.0%): EPE 1.5 Out2 25.0, \n"
            "Occ(12.5%): EPE 3.0 Out2 100.0, NOcc(50.0%): EPE 0.5 Out2 0.0");
  const nlohmann::json j = acc.to_json();
  EXPECT_EQ(j["regions"]["noc"]["images_used"], 2);
  EXPECT_DOUBLE_EQ(j["regions"]["occ"]["share_mean_pct"].get<double>(), 12.5);
  EXPECT_EQ(j["per_image"].size(), 2u);
  EXPECT_TRUE(j["per_image"][1]["regions"]["occ"]["values"].is_null());
  EXPECT_DOUBLE_EQ(j["per_image"][0]["regions"]["noc"]["share_pct"].get<double>(), 50.0);
}

TEST(Output, JsonHasEverything) {
  const nlohmann::json j = two_images(things_protocol()).to_json();
  EXPECT_EQ(j["dataset"], "FlyingThings");
  EXPECT_EQ(j["images"], 2);
  EXPECT_DOUBLE_EQ(j["epe"].get<double>(), 0.8125);
  EXPECT_DOUBLE_EQ(j["bad_pct"].get<double>(), 100.0 / 6);
  EXPECT_EQ(j["protocol"]["bad_averaging"], "pooled");
  EXPECT_EQ(j["protocol"]["epe_averaging"], "per_image_mean");
  const auto& all = j["regions"]["all"];
  EXPECT_DOUBLE_EQ(all["pooled"]["bad1"].get<double>(), 100.0 / 6);
  EXPECT_DOUBLE_EQ(all["mean_per_image"]["bad1"].get<double>(), 25.0);
  EXPECT_DOUBLE_EQ(all["mean_per_image"]["avgerr"].get<double>(), 0.8125);
  EXPECT_TRUE(all["pooled"]["a50"].is_null());
  EXPECT_EQ(all["pooled_sums"]["count"], 6);
  EXPECT_EQ(all["pooled_sums"]["bad_counts"]["bad0.5"], 1);
  for (const char* k : {"epe", "rms", "bad0.5", "bad1", "bad2", "bad3", "bad4", "d1", "a50", "a90",
                        "a95", "a99", "bad_protocol"}) {
    EXPECT_TRUE(all["mean_per_image"].contains(k)) << k;
  }
  EXPECT_DOUBLE_EQ(j["runtime"]["mean_s"].get<double>(), 0.5);
  EXPECT_EQ(j["per_image"][0]["name"], "A");
  EXPECT_DOUBLE_EQ(j["per_image"][0]["regions"]["all"]["values"]["epe"].get<double>(), 1.5);
}

TEST(Output, MarkdownTable) {
  Accumulator empty(eth3d_protocol());
  empty.add(evaluate_image(row({1}), row({kInf}), {}, eth3d_protocol()));
  const std::string t = markdown_table({two_images(things_protocol()).summary(), empty.summary()});
  const std::string header =
      "| dataset | images | skipped | EPE | Bad0.5 | Bad1 | Bad2 | Bad3 | Bad4 | D1 | RMS | A50 | "
      "A90 | A95 | A99 |\n"
      "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n";
  ASSERT_EQ(t.compare(0, header.size(), header), 0) << t;
  // Things: Bad columns pooled (1/6 = 16.67 % for Bad0.5..Bad2), EPE per-image mean.
  EXPECT_NE(t.find("| FlyingThings | 2 | 0 | 0.812 | 16.67 | 16.67 | 16.67 | 0.00 | 0.00 | 0.00 |"),
            std::string::npos)
      << t;
  EXPECT_NE(t.find("| ETH3D | 0 | 1 | n/a | n/a |"), std::string::npos) << t;
  EXPECT_EQ(t.find("nan"), std::string::npos);
}

TEST(Output, CustomBadThresholdsInValuesJsonAndTable) {
  defom::CustomDatasetConfig cfg;
  cfg.bad_thresholds = {1, 5, 10};
  const Protocol p = custom_protocol("custom:r", cfg);
  // Errors 0.5 1 3 5 7 12: > 1: 4, > 5: 2, > 10: 1 (a threshold equal to an error never counts).
  const ImageMetrics m = eval_errors({0.5f, 1, 3, 5, 7, 12}, p);
  ASSERT_TRUE(m.ok());
  const MetricValues& v = *m.all.values;
  EXPECT_EQ(v.bad_thresholds, (std::vector<double>{1, 5, 10}));
  EXPECT_DOUBLE_EQ(*v.bad_at(1), 4.0 / 6);
  EXPECT_DOUBLE_EQ(*v.bad_at(5), 2.0 / 6);
  EXPECT_DOUBLE_EQ(*v.bad_at(10), 1.0 / 6);
  EXPECT_FALSE(v.bad_at(3).has_value());
  const auto j = to_json(v);
  EXPECT_DOUBLE_EQ(j["bad10"].get<double>(), 100.0 / 6);
  EXPECT_FALSE(j.contains("bad0.5"));
  EXPECT_EQ(to_json(m.all)["sums"]["bad_counts"]["bad5"], 2);
  Accumulator acc(p);
  acc.add(m);
  EXPECT_EQ(acc.summary().to_json()["protocol"]["bad_thresholds"], nlohmann::json({1, 5, 10}));
  // A table with a paper set and the custom one: a column per threshold of either, "-" where a
  // set does not report it.
  const std::string t = markdown_table({two_images(things_protocol()).summary(), acc.summary()});
  EXPECT_EQ(
      t.rfind("| dataset | images | skipped | EPE | Bad0.5 | Bad1 | Bad2 | Bad3 | Bad4 | Bad5 "
              "| Bad10 | D1 |",
              0),
      0u)
      << t;
  EXPECT_NE(
      t.find("| FlyingThings | 2 | 0 | 0.812 | 16.67 | 16.67 | 16.67 | 0.00 | 0.00 | - | - |"),
      std::string::npos)
      << t;
  EXPECT_NE(t.find("| custom:r | 1 | 0 | 4.750 | - | 66.67 | - | - | - | 33.33 | 16.67 |"),
            std::string::npos)
      << t;
  // Sums with other thresholds cannot be added.
  ErrorSums a = m.all.sums;
  EXPECT_THROW(a += eval_errors({1}, things_protocol()).all.sums, std::logic_error);
}

TEST(Output, PythonFloatRepr) {
  EXPECT_EQ(format_python_float(0.1), "0.1");
  EXPECT_EQ(format_python_float(1.0), "1.0");
  EXPECT_EQ(format_python_float(100.0), "100.0");
  EXPECT_EQ(format_python_float(-2.5), "-2.5");
  EXPECT_EQ(format_python_float(0.0), "0.0");
  EXPECT_EQ(format_python_float(1.0 / 3), "0.3333333333333333");
  EXPECT_EQ(format_python_float(100.0 / 6), "16.666666666666668");
  EXPECT_EQ(format_python_float(100.0 * (1.0 / 6)), "16.666666666666664");
  EXPECT_EQ(format_python_float(0.0001), "0.0001");
  EXPECT_EQ(format_python_float(0.00001), "1e-05");
  EXPECT_EQ(format_python_float(1.5e-7), "1.5e-07");
  EXPECT_EQ(format_python_float(123456789012345.0), "123456789012345.0");
  EXPECT_EQ(format_python_float(1e16), "1e+16");
  EXPECT_EQ(format_python_float(1.5e16), "1.5e+16");
  EXPECT_EQ(format_python_float(std::nan("")), "nan");
  EXPECT_EQ(format_python_float(-std::numeric_limits<double>::infinity()), "-inf");
}

// ---- Middlebury in detail --------------------------------------------------------------------

TEST(Middlebury, RegionsFromNoccMask) {
  cv::Mat m(1, 4, CV_8UC1);
  m.at<unsigned char>(0, 0) = 0;
  m.at<unsigned char>(0, 1) = 128;
  m.at<unsigned char>(0, 2) = 255;
  m.at<unsigned char>(0, 3) = 127;
  const MiddleburyRegions r = middlebury_regions(m);
  const unsigned char occ[4] = {0, 255, 0, 0}, noc[4] = {0, 0, 255, 0};
  for (int i = 0; i < 4; ++i) {
    EXPECT_EQ(r.occ.at<unsigned char>(0, i), occ[i]) << i;
    EXPECT_EQ(r.noc.at<unsigned char>(0, i), noc[i]) << i;
  }
  TempDir dir("metrics");
  const std::string path = dir.file("mask0nocc.png");
  defom::io::write_png(path, m);
  const MiddleburyRegions rr = read_middlebury_regions(path);
  EXPECT_EQ(cv::countNonZero(rr.occ != r.occ), 0);
  EXPECT_EQ(cv::countNonZero(rr.noc != r.noc), 0);
}

namespace {
// 64x64: columns 0..31 flat (value 100), 32..63 uniform noise; `ch` channels.
cv::Mat flat_and_noise(int size, int ch) {
  std::mt19937 rng(7);
  std::uniform_int_distribution<int> u(0, 255);
  cv::Mat img(size, size, CV_8UC(ch));
  for (int y = 0; y < size; ++y) {
    for (int x = 0; x < size; ++x) {
      for (int c = 0; c < ch; ++c) {
        img.ptr<unsigned char>(y)[x * ch + c] =
            static_cast<unsigned char>(x < size / 2 ? 100 : u(rng));
      }
    }
  }
  return img;
}
}  // namespace

TEST(Middlebury, TexturelessFlatVersusNoise) {
  for (int ch : {1, 3}) {
    const cv::Mat img = flat_and_noise(64, ch);
    const cv::Mat m = textureless_mask(img, 'F');
    ASSERT_EQ(m.type(), CV_8UC1);
    ASSERT_EQ(m.size(), img.size());
    // Deep inside the flat half (window radius 16): textureless; the noise half: not.
    for (int y : {0, 10, 32, 63}) {
      for (int x : {0, 5, 10}) EXPECT_EQ(m.at<unsigned char>(y, x), 255) << y << "," << x;
      for (int x : {40, 50, 63}) EXPECT_EQ(m.at<unsigned char>(y, x), 0) << y << "," << x;
    }
    // Float input 0..255 goes the same way (divided by its maximum); float 0..1 input is not
    // rescaled and still separates flat from textured.
    cv::Mat f;
    img.convertTo(f, CV_32F);
    EXPECT_EQ(cv::countNonZero(textureless_mask(f, 'F') != m), 0);
    cv::Mat unit;
    img.convertTo(unit, CV_32F, 1.0 / 255);
    const cv::Mat mu = textureless_mask(unit, 'F');
    EXPECT_EQ(mu.at<unsigned char>(32, 5), 255);
    EXPECT_EQ(mu.at<unsigned char>(32, 50), 0);
  }
  // A constant image is textureless everywhere; at H and Q too.
  const cv::Mat flat(20, 24, CV_32FC3, cv::Scalar(50, 60, 70));
  for (char res : {'F', 'H', 'Q'}) {
    EXPECT_EQ(cv::countNonZero(textureless_mask(flat, res)), 20 * 24) << res;
  }
  EXPECT_THROW(textureless_mask(flat, 'X'), std::invalid_argument);
}

TEST(Middlebury, TexturelessAtHalfAndQuarterResolution) {
  for (char res : {'H', 'Q'}) {
    const cv::Mat img = flat_and_noise(32, 3);
    const cv::Mat m = textureless_mask(img, res);
    ASSERT_EQ(m.size(), img.size());
    // Computed on the upsampled image: the window covers 16 px there, i.e. 8 (H) or 4 (Q) px
    // of the input.
    const int reach = res == 'H' ? 8 : 4;
    for (int y : {0, 16, 31}) {
      for (int x = 0; x < 16 - reach - 1; ++x) {
        EXPECT_EQ(m.at<unsigned char>(y, x), 255) << res << " " << y << "," << x;
      }
      for (int x : {20, 25, 31}) EXPECT_EQ(m.at<unsigned char>(y, x), 0) << res << " " << x;
    }
  }
}

TEST(Middlebury, DetailRegionsFeedEvaluateImage) {
  const cv::Mat img = flat_and_noise(64, 3);
  cv::Mat nocc(64, 64, CV_8UC1, cv::Scalar(255));
  nocc(cv::Rect(0, 0, 64, 8)).setTo(128);  // 8 occluded rows
  const auto regions = middlebury_detail_regions(nocc, img, 'F');
  ASSERT_EQ(regions.size(), 3u);
  EXPECT_EQ(regions[0].name, "occ");
  EXPECT_EQ(regions[1].name, "noc");
  EXPECT_EQ(regions[2].name, "textureless");
  const cv::Mat gt(64, 64, CV_32FC1, cv::Scalar(20.f));
  const ImageMetrics m = evaluate_image(gt, gt, {}, middlebury_protocol('F'), regions);
  EXPECT_DOUBLE_EQ(*m.share("occ"), 0.125);
  EXPECT_DOUBLE_EQ(*m.share("noc"), 0.875);
  const double tl = *m.share("textureless");
  EXPECT_GT(tl, 0.2);
  EXPECT_LT(tl, 0.5);
}
