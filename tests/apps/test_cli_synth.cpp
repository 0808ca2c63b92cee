// defom_synth as a process: both layouts (the Scene Flow tree and the list files of a custom
// dataset, the same scenes byte for byte), --check against the defom_synth.json marker (exit 0
// when the options match, 3 and the first difference when not), the refusal to overwrite, and
// bad options named in the error.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "apps/apps_test_util.h"
#include "io/formats.h"

namespace fs = std::filesystem;
using namespace defom::testing;

namespace {

// The options of every run below: 4 pairs of 32x48, procedural textures.
std::vector<std::string> small(const std::string& out) {
  return {"--out",  out, "--train",    "3",  "--test",      "1",         "--size", "32x48",
          "--seed", "5", "--max-disp", "12", "--no-photos", "--threads", "1"};
}

// Image and disparity files under `dir`.
int count_files(const std::string& dir) {
  int n = 0;
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    const std::string ext = e.path().extension().string();
    n += ext == ".png" || ext == ".pfm";
  }
  return n;
}

// Every disparity of the PFM is finite and in (0, max_disp); its size is 32x48.
void expect_disparity(const std::string& pfm, float max_disp) {
  ASSERT_TRUE(exists(pfm)) << pfm;
  const cv::Mat d = defom::io::read_pfm(pfm);
  ASSERT_EQ(d.size(), cv::Size(48, 32)) << pfm;
  double lo = 0, hi = 0;
  cv::minMaxLoc(d, &lo, &hi);
  EXPECT_GT(lo, 0.0) << pfm;
  EXPECT_LT(hi, max_disp) << pfm;
  EXPECT_TRUE(std::isfinite(lo) && std::isfinite(hi)) << pfm;
}

}  // namespace

TEST(CliSynth, SceneFlowLayoutWritesTheTreeAndCheckComparesTheOptions) {
  TempDir tmp("cli_synth");
  const std::string out = tmp.file("sf");
  auto r = run_binary("defom_synth", small(out));
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  // 1 FlyingThings3D TRAIN + 1 Monkaa + 1 Driving (10 %, at least 1 each) + 1 TEST; each pair
  // is 2 passes x 2 views of PNG + 2 PFM disparities.
  EXPECT_TRUE(Contains(r.out,
                       "defom_synth: wrote 4 pairs (1 FlyingThings3D TRAIN, 1 Monkaa, 1 Driving, "
                       "1 FlyingThings3D TEST; 24 files) to " +
                           out))
      << r.describe();
  EXPECT_EQ(count_files(out), 24);
  const std::string ft = out + "/FlyingThings3D/";
  for (const char* pass : {"clean", "final"})
    for (const char* view : {"left", "right"}) {
      for (const std::string split : {"TRAIN", "TEST"}) {
        const std::string png =
            ft + "frames_" + pass + "pass/" + split + "/A/0000/" + view + "/0006.png";
        ASSERT_TRUE(exists(png)) << png;
        EXPECT_EQ(defom::io::read_image_rgb(png).size(), cv::Size(48, 32)) << png;
      }
      EXPECT_TRUE(exists(out + "/Monkaa/frames_" + pass + "pass/synth_0000/" + view + "/0000.png"));
      EXPECT_TRUE(exists(out + "/Driving/frames_" + pass +
                         "pass/15mm_focallength/scene_backwards/fast/" + view + "/0001.png"));
    }
  for (const char* view : {"left", "right"}) {
    expect_disparity(ft + "disparity/TRAIN/A/0000/" + std::string(view) + "/0006.pfm", 12);
    expect_disparity(ft + "disparity/TEST/A/0000/" + std::string(view) + "/0006.pfm", 12);
  }
  const std::string test_png_before = slurp(ft + "frames_finalpass/TEST/A/0000/left/0006.png");
  const auto marker = nlohmann::json::parse(slurp(out + "/defom_synth.json"));
  EXPECT_EQ(marker["complete"], true);
  EXPECT_EQ(marker["seed"], 5);
  EXPECT_EQ(marker["height"], 32);
  EXPECT_EQ(marker["width"], 48);
  EXPECT_EQ(marker["layout"], "sceneflow");
  EXPECT_EQ(marker["pairs"]["Monkaa"], 1);

  // --check, four at once: the same options are up to date (exit 0, nothing written); other
  // options give exit 3 naming the first field that differs, its value and the asked one; a
  // folder without a set gives exit 3 naming the missing marker.
  const auto before = fs::last_write_time(out + "/defom_synth.json");
  auto args = small(out);
  ASSERT_EQ(args[8], "--seed");
  args[9] = "6";
  using defom::testing::run_binaries;
  const auto checks = run_binaries({
      {"defom_synth", small(out) + std::vector<std::string>{"--check"}},
      {"defom_synth", args + std::vector<std::string>{"--check"}},
      {"defom_synth", small(out) + std::vector<std::string>{"--check", "--no-final"}},
      {"defom_synth", small(tmp.file("none")) + std::vector<std::string>{"--check"}},
  });
  r = checks[0];
  EXPECT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(r.out, "defom_synth: " + out + " is up to date")) << r.describe();
  EXPECT_EQ(fs::last_write_time(out + "/defom_synth.json"), before);
  r = checks[1];
  EXPECT_EQ(r.exit_code, 3) << r.describe();
  EXPECT_TRUE(Contains(r.out, "defom_synth.json: seed 5, asked 6")) << r.describe();
  r = checks[2];
  EXPECT_EQ(r.exit_code, 3) << r.describe();
  EXPECT_TRUE(Contains(r.out, "final_pass true, asked false")) << r.describe();
  r = checks[3];
  EXPECT_EQ(r.exit_code, 3) << r.describe();
  EXPECT_TRUE(Contains(r.out, "no " + tmp.file("none") + "/defom_synth.json")) << r.describe();
  EXPECT_FALSE(exists(tmp.file("none")));  // --check writes nothing

  // An existing set is not overwritten without --overwrite (its marker unchanged) ...
  const std::string marker_before = slurp(out + "/defom_synth.json");
  r = run_binary("defom_synth", args);
  EXPECT_EQ(r.exit_code, 1) << r.describe();
  EXPECT_TRUE(Contains(r.err, "defom_synth: error: synth: " + out +
                                  " already holds a Scene Flow tree; pass --overwrite"))
      << r.describe();
  EXPECT_EQ(slurp(out + "/defom_synth.json"), marker_before);
  // ... and is replaced with it: the marker records the new seed, and --check agrees.
  r = run_binary("defom_synth", args + std::vector<std::string>{"--overwrite"});
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_EQ(nlohmann::json::parse(slurp(out + "/defom_synth.json"))["seed"], 6);
  EXPECT_FALSE(slurp(ft + "frames_finalpass/TEST/A/0000/left/0006.png") == test_png_before)
      << "the TEST image was not made again";
  r = run_binary("defom_synth", args + std::vector<std::string>{"--check"});
  EXPECT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_EQ(count_files(out), 24);
}

TEST(CliSynth, ListLayoutHoldsTheSameScenesAsTheSceneFlowTree) {
  TempDir tmp("cli_synth_list");
  const std::string sf = tmp.file("sf"), list = tmp.file("list");
  const auto made = defom::testing::run_binaries(
      {{"defom_synth", small(sf)},
       {"defom_synth", small(list) + std::vector<std::string>{"--layout", "list"}}});
  ASSERT_EQ(made[0].exit_code, 0) << made[0].describe();
  auto r = made[1];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  EXPECT_TRUE(Contains(
      r.out, "defom_synth: wrote 4 pairs (" + list + "/train.txt: 3, " + list + "/test.txt: 1;"))
      << r.describe();
  EXPECT_FALSE(exists(list + "/FlyingThings3D"));
  // One "left right disparity" line per pair, relative to the list file.
  const std::string train = slurp(list + "/train.txt"), test = slurp(list + "/test.txt");
  EXPECT_EQ(std::count(train.begin(), train.end(), '\n'), 3) << train;
  EXPECT_TRUE(Contains(test,
                       "test/left/000000.png test/right/000000.png "
                       "test/disparity/000000.pfm"))
      << test;
  // Train pairs come in the order FlyingThings3D TRAIN, Monkaa, Driving; the test pair is the
  // FlyingThings3D TEST pair (final pass): the same bytes in both layouts.
  const std::string ft = sf + "/FlyingThings3D/";
  EXPECT_TRUE(defom::testing::SameBytes(list + "/test/left/000000.png",
                                        ft + "frames_finalpass/TEST/A/0000/left/0006.png"));
  EXPECT_TRUE(defom::testing::SameBytes(list + "/test/right/000000.png",
                                        ft + "frames_finalpass/TEST/A/0000/right/0006.png"));
  EXPECT_TRUE(defom::testing::SameBytes(list + "/test/disparity/000000.pfm",
                                        ft + "disparity/TEST/A/0000/left/0006.pfm"));
  EXPECT_TRUE(defom::testing::SameBytes(list + "/train/left/000001.png",
                                        sf + "/Monkaa/frames_finalpass/synth_0000/left/0000.png"));
  EXPECT_TRUE(defom::testing::SameBytes(
      list + "/train/disparity/000002.pfm",
      sf + "/Driving/disparity/15mm_focallength/scene_backwards/fast/left/0001.pfm"));
  expect_disparity(list + "/train/disparity/000000.pfm", 12);
  // --check knows the layout: the list set matches its options, not the Scene Flow ones.
  const auto checks = defom::testing::run_binaries(
      {{"defom_synth", small(list) + std::vector<std::string>{"--layout", "list", "--check"}},
       {"defom_synth", small(list) + std::vector<std::string>{"--check"}}});
  EXPECT_EQ(checks[0].exit_code, 0) << checks[0].describe();
  r = checks[1];
  EXPECT_EQ(r.exit_code, 3) << r.describe();
  EXPECT_TRUE(Contains(r.out, "layout \"list\", asked \"sceneflow\"")) << r.describe();
}

// --dry-run checks the options as a real run does and prints the counts of each part, writing
// nothing (the docs tests run every documented defom_synth command with it).
TEST(CliSynth, DryRunPrintsTheCountsAndWritesNothing) {
  TempDir tmp("cli_synth_dry");
  const std::string out = tmp.file("out");
  auto args = [&](const std::string& train) {
    return std::vector<std::string>{"--out",      out,  "--train",     train,
                                    "--test",     "1",  "--size",      "32x48",
                                    "--max-disp", "12", "--no-photos", "--dry-run"};
  };
  const auto runs =
      defom::testing::run_binaries({{"defom_synth", args("30")}, {"defom_synth", args("2")}});
  const ProcResult& r = runs[0];
  ASSERT_EQ(r.exit_code, 0) << r.describe();
  // 30 training pairs: 10 % each (at least 1) Monkaa and Driving, the rest FlyingThings3D.
  EXPECT_EQ(r.out,
            "defom_synth: would write 30 training pairs (24 FlyingThings3D TRAIN, 3 Monkaa, 3 "
            "Driving) and 1 TEST pairs of 32x48 to " +
                out + " (sceneflow layout)\n")
      << r.describe();
  EXPECT_EQ(runs[1].exit_code, 1) << runs[1].describe();
  EXPECT_TRUE(Contains(runs[1].err, "train must be 0 or at least 3")) << runs[1].describe();
  EXPECT_FALSE(exists(out));
}

TEST(CliSynth, BadOptionsAreNamedAndWriteNothing) {
  TempDir tmp("cli_synth_bad");
  const std::string out = tmp.file("out");
  // small(out) with the options of `change` in place of its own of the same name.
  auto with = [&](const std::vector<std::string>& change) {
    auto args = small(out);
    for (size_t i = 0; i + 1 < change.size(); i += 2)
      for (size_t k = 0; k + 1 < args.size(); k += 2)
        if (args[k] == change[i]) args.erase(args.begin() + k, args.begin() + k + 2);
    return args + change;
  };
  const std::string s = "defom_synth";
  defom::testing::expect_refusals({
      {s, with({"--size", "32"}),
       "defom_synth: error: --size must be HxW, e.g. 256x512 (got '32')"},
      {s, with({"--size", "8x8"}), "image size must be at least 16x16"},
      {s, with({"--train", "2"}), "train must be 0 or at least 3"},
      {s, with({"--max-disp", "100"}), "max_disp must lie in [4, width]"},
      {s, with({"--layout", "tree"}), "--layout"},
      {s, with({"--no-such-flag"}), "--no-such-flag"},
  });
  EXPECT_FALSE(exists(out));
}
