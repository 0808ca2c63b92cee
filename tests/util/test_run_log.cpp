#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "test_util.h"
#include "util/run_log.h"

namespace fs = std::filesystem;
using defom::testing::slurp;
using defom::testing::TempDir;
using defom::util::JsonlLog;
using defom::util::Progress;
using defom::util::read_jsonl;
using defom::util::RunningMeans;
using nlohmann::json;

using defom::testing::Contains;
using defom::testing::spit;

namespace {

std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> out;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) out.push_back(line);
  return out;
}

}  // namespace

TEST(JsonlLog, LinesParseBack) {
  TempDir dir("run_log");
  const std::string path = dir.file("logs/run/train.jsonl");  // parent dirs created
  {
    JsonlLog log(path);
    EXPECT_EQ(log.path(), path);
    log.write({{"step", 100}, {"loss", 3.25}, {"tag", "a\nb"}});
    log.write({{"step", 200}, {"metrics", {{"epe", 1.5}, {"1px", 0.25}}}});
    // Flushed per line: visible before the log is closed.
    EXPECT_EQ(lines_of(slurp(path)).size(), 2u);
    log.write({{"step", 300}, {"nan", std::nan("")}});
  }
  const std::string text = slurp(path);
  ASSERT_FALSE(text.empty());
  EXPECT_EQ(text.back(), '\n');
  const std::vector<std::string> lines = lines_of(text);
  ASSERT_EQ(lines.size(), 3u);
  const json first = json::parse(lines[0]);
  EXPECT_EQ(first["step"], 100);
  EXPECT_EQ(first["loss"], 3.25);
  EXPECT_EQ(first["tag"], "a\nb");  // the newline is escaped inside the one line
  EXPECT_EQ(json::parse(lines[1])["metrics"]["1px"], 0.25);
  EXPECT_TRUE(json::parse(lines[2])["nan"].is_null());

  const std::vector<json> records = read_jsonl(path);
  ASSERT_EQ(records.size(), 3u);
  EXPECT_EQ(records[1]["step"], 200);
}

TEST(JsonlLog, AppendsToExistingFile) {
  TempDir dir("run_log");
  const std::string path = dir.file("log.jsonl");
  { JsonlLog(path).write({{"run", 1}}); }
  { JsonlLog(path).write({{"run", 2}}); }
  const std::vector<json> records = read_jsonl(path);
  ASSERT_EQ(records.size(), 2u);
  EXPECT_EQ(records[0]["run"], 1);
  EXPECT_EQ(records[1]["run"], 2);
}

TEST(JsonlLog, RepairsUnterminatedLastLine) {
  TempDir dir("run_log");
  // A writer that died mid-record: the fragment is cut away.
  const std::string cut = dir.file("cut.jsonl");
  spit(cut, "{\"step\":1}\n{\"step\":2,\"lo");
  JsonlLog(cut).write({{"step", 3}});
  EXPECT_EQ(slurp(cut), "{\"step\":1}\n{\"step\":3}\n");
  // A complete record without its newline is kept.
  const std::string unterminated = dir.file("unterminated.jsonl");
  spit(unterminated, "{\"step\":1}");
  JsonlLog(unterminated).write({{"step", 2}});
  EXPECT_EQ(slurp(unterminated), "{\"step\":1}\n{\"step\":2}\n");
  // A fragment longer than the backwards scan's chunk, with no newline at all.
  const std::string long_cut = dir.file("long.jsonl");
  spit(long_cut, "{\"x\":\"" + std::string(10000, 'y'));
  JsonlLog(long_cut).write({{"step", 1}});
  EXPECT_EQ(slurp(long_cut), "{\"step\":1}\n");
}

TEST(JsonlLog, ReadJsonlErrorsAndCrashTail) {
  TempDir dir("run_log");
  const std::string path = dir.file("x.jsonl");
  spit(path, "{\"a\":1}\n\n{\"a\":2}\n{\"a\":");
  const std::vector<json> records = read_jsonl(path);  // cut-off tail ignored
  ASSERT_EQ(records.size(), 2u);
  EXPECT_EQ(records[1]["a"], 2);
  spit(path, "{\"a\":1}\nnot json\n{\"a\":2}\n");
  try {
    read_jsonl(path);
    FAIL() << "no exception";
  } catch (const std::runtime_error& e) {
    EXPECT_TRUE(Contains(e.what(), path + ": line 2"));
  }
  EXPECT_THROW(read_jsonl(dir.file("missing.jsonl")), std::runtime_error);
}

TEST(JsonlLog, UnopenablePathThrows) {
  TempDir dir("run_log");
  spit(dir.file("plain"), "x");
  EXPECT_THROW(JsonlLog(dir.file("plain/log.jsonl")), std::runtime_error);
}

TEST(Progress, FormatsTheReferenceLine) {
  const Progress p(200000, "step");
  const std::map<std::string, double> scalars = {{"loss", 3.141}, {"epe", 2.71}, {"1px", 0.41},
                                                 {"3px", 0.78},   {"5px", 0.86}, {"lr", 2e-4}};
  // 1200 steps at 3.178 steps/s: 198800 steps left take 62555 s = 17h22m35s.
  EXPECT_EQ(p.line(1200, scalars, 1200 / 3.178),
            "step 1200/200000 (0.6%)  loss 3.141  epe 2.71  1px 0.41  3px 0.78  5px 0.86  "
            "lr 2.0e-04  3.2 samples/s  ETA 17h22m");
}

TEST(Progress, ScalarOrderAndFormats) {
  const Progress p(0, "it");  // unknown total: no percentage, no ETA
  EXPECT_EQ(
      p.line(10,
             {{"zeta", 1.0}, {"learning_rate", 1.5e-5}, {"alpha", 123456.0}, {"loss", 0.000123456}},
             5.0),
      "it 10  loss 0.0001235  alpha 1.235e+05  zeta 1  learning_rate 1.5e-05  2.0 samples/s");
}

TEST(Progress, RatesAndEta) {
  // Resumed at step 1000, batch 4: 100 steps in 10 s = 10 steps/s = 40 samples/s.
  const Progress resumed(2000, "step", 1000, 4);
  EXPECT_EQ(resumed.line(1100, {}, 10.0), "step 1100/2000 (55.0%)  40.0 samples/s  ETA 1m30s");
  // Slow and fast rates.
  const Progress p(100, "step");
  EXPECT_EQ(p.line(1, {}, 20.0), "step 1/100 (1.0%)  0.05 samples/s  ETA 33m00s");
  EXPECT_EQ(p.line(50, {}, 0.1), "step 50/100 (50.0%)  500 samples/s  ETA 0s");
  EXPECT_EQ(p.line(99, {}, 99.0 * 3600.0), "step 99/100 (99.0%)  0.000278 samples/s  ETA 1h00m");
  // No progress or no time yet: unknown rate.
  EXPECT_EQ(p.line(0, {}, 5.0), "step 0/100 (0.0%)  -- samples/s  ETA --");
  EXPECT_EQ(p.line(3, {}, 0.0), "step 3/100 (3.0%)  -- samples/s  ETA --");
  // Finished.
  EXPECT_EQ(p.line(100, {}, 50.0), "step 100/100 (100.0%)  2.0 samples/s  ETA 0s");
  EXPECT_THROW(Progress(10, "step", 0, 0), std::invalid_argument);
}

TEST(Progress, FormatDuration) {
  EXPECT_EQ(Progress::format_duration(0), "0s");
  EXPECT_EQ(Progress::format_duration(59.4), "59s");
  EXPECT_EQ(Progress::format_duration(59.6), "1m00s");
  EXPECT_EQ(Progress::format_duration(3599), "59m59s");
  EXPECT_EQ(Progress::format_duration(3600), "1h00m");
  EXPECT_EQ(Progress::format_duration(62555), "17h22m");
  EXPECT_EQ(Progress::format_duration(86399), "23h59m");
  EXPECT_EQ(Progress::format_duration(86400 + 3600 + 59), "1d01h");
  EXPECT_EQ(Progress::format_duration(-1), "--");
  EXPECT_EQ(Progress::format_duration(std::numeric_limits<double>::infinity()), "--");
  EXPECT_EQ(Progress::format_duration(std::nan("")), "--");
}

TEST(Progress, UsesWallClockSinceConstruction) {
  const Progress p(1000, "step");
  std::this_thread::sleep_for(std::chrono::milliseconds(30));
  EXPECT_GE(p.elapsed_seconds(), 0.025);
  const std::string line = p.line(1, {{"loss", 1.0}});
  EXPECT_TRUE(Contains(line, "step 1/1000 (0.1%)  loss 1  ")) << line;
  EXPECT_TRUE(Contains(line, " samples/s  ETA ")) << line;
  EXPECT_FALSE(Contains(line, "--")) << line;
}

TEST(RunningMeans, MeanSinceLastResetAndReset) {
  RunningMeans m(3);
  EXPECT_EQ(m.window(), 3);
  EXPECT_FALSE(m.push({{"loss", 1.0}, {"epe", 10.0}}));
  EXPECT_FALSE(m.push({{"loss", 2.0}}));  // epe missing this step
  EXPECT_EQ(m.steps(), 2);
  EXPECT_TRUE(m.push({{"loss", 6.0}, {"epe", 20.0}}));
  const auto means = m.take();
  ASSERT_EQ(means.size(), 2u);
  EXPECT_DOUBLE_EQ(means.at("loss"), 3.0);
  EXPECT_DOUBLE_EQ(means.at("epe"), 15.0);  // over the steps that reported it
  // take() reset everything: the next window starts empty.
  EXPECT_EQ(m.steps(), 0);
  EXPECT_TRUE(m.means().empty());
  EXPECT_FALSE(m.push({{"loss", 100.0}}));
  EXPECT_DOUBLE_EQ(m.means().at("loss"), 100.0);
  m.reset();
  EXPECT_TRUE(m.means().empty());
  EXPECT_THROW(RunningMeans(0), std::invalid_argument);
}

TEST(RunningMeans, ReferenceScheduleOfHundredSteps) {
  // push() every step, print and reset when it says so: windows of 100 steps each.
  RunningMeans m;  // window 100, RAFT-Stereo's SUM_FREQ
  std::vector<int> printed_at;
  std::vector<double> printed_means;
  for (int step = 1; step <= 250; ++step) {
    if (m.push({{"loss", static_cast<double>(step)}})) {
      printed_at.push_back(step);
      printed_means.push_back(m.take().at("loss"));
    }
  }
  EXPECT_EQ(printed_at, (std::vector<int>{100, 200}));
  ASSERT_EQ(printed_means.size(), 2u);
  EXPECT_DOUBLE_EQ(printed_means[0], 50.5);   // mean of 1..100
  EXPECT_DOUBLE_EQ(printed_means[1], 150.5);  // mean of 101..200
  EXPECT_EQ(m.steps(), 50);
  EXPECT_DOUBLE_EQ(m.means().at("loss"), 225.5);  // 201..250 so far
}
