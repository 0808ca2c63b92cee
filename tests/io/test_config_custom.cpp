// The custom datasets of the configuration (data.custom.<name>, named custom:<name>): parsing,
// merging across layers, overrides, printing, validation and errors naming file:line.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "io/config.h"
#include "io/config_test_util.h"
#include "test_util.h"

namespace fs = std::filesystem;
using defom::Config;
using defom::ConfigError;

namespace {

template <class F>
std::string error_of(F&& fn) {
  return defom::testing::config_error_of(std::forward<F>(fn));
}

std::string write(const defom::testing::TempDir& d, const std::string& name,
                  const std::string& text) {
  std::ofstream(d.file(name)) << text;
  return d.file(name);
}

const char* kRig =
    "data:\n"
    "  custom:\n"
    "    myrig:\n"
    "      list: datasets/myrig/train.txt\n"
    "      disparity: png16\n"
    "      sparse: true\n"
    "    myrig_val:\n"
    "      left: datasets/myrig/val/left/*.png\n"
    "      right: datasets/myrig/val/right/*.png\n"
    "      gt: datasets/myrig/val/disp/*.png\n"
    "      disparity: depth\n"
    "      depth_scale: 1000\n"
    "      fx: 721.5\n"
    "      baseline: 0.54\n"
    "train:\n"
    "  train_datasets: [custom:myrig, kitti15]\n"
    "  train_folds: [3, 1]\n"
    "  val_dataset: custom:myrig_val\n"
    "eval:\n"
    "  datasets: [custom:myrig_val, kitti15]\n";

}  // namespace

TEST(ConfigCustom, DeclaredSetsLoadPrintAndLoadBack) {
  defom::testing::TempDir d("cfg_custom");
  const std::string file = write(d, "rig.yaml", kRig);
  const Config c = defom::load_config({file});
  ASSERT_EQ(c.data.custom.size(), 2u);
  const auto& rig = c.data.custom.at("myrig");
  EXPECT_EQ(rig.list, "datasets/myrig/train.txt");
  EXPECT_EQ(rig.disparity, "png16");
  EXPECT_TRUE(rig.sparse);
  EXPECT_EQ(rig.mask_use, "valid");  // defaults for the keys not given
  EXPECT_EQ(rig.bad_threshold, 0.0);
  const auto& val = c.data.custom.at("myrig_val");
  EXPECT_EQ(val.gt, "datasets/myrig/val/disp/*.png");
  EXPECT_EQ(val.fx, 721.5);
  EXPECT_EQ(val.depth_scale, 1000.0);
  EXPECT_EQ(c.train.val_dataset, "custom:myrig_val");

  const std::string text = defom::to_yaml(c);
  EXPECT_CONTAINS(text, "  custom:\n    myrig:\n      list: datasets/myrig/train.txt\n");
  Config back;
  defom::apply_yaml_text(back, text, "printed");
  EXPECT_EQ(back, c) << text;
  defom::validate(back);
  EXPECT_EQ(defom::to_yaml(back), text);

  // Equality sees a change in one key of one entry.
  Config other = c;
  other.data.custom["myrig"].baseline = 0.5;
  EXPECT_NE(other, c);
}

TEST(ConfigCustom, LayersMergeKeyByKeyAndOverridesSetOneKey) {
  defom::testing::TempDir d("cfg_custom");
  const std::string base = write(d, "rig.yaml", kRig);
  const std::string top = write(d, "top.yaml",
                                "data:\n  custom:\n    myrig:\n      mask_use: noc\n"
                                "      bad_threshold: 2\n");
  const Config c = defom::load_config(
      {base, top}, {"data.custom.myrig.max_disparity=256", "data.custom.extra={list: x.txt}"});
  const auto& rig = c.data.custom.at("myrig");
  EXPECT_EQ(rig.list, "datasets/myrig/train.txt");  // from the first file
  EXPECT_EQ(rig.mask_use, "noc");                   // from the second
  EXPECT_EQ(rig.bad_threshold, 2.0);
  EXPECT_EQ(rig.max_disparity, 256.0);  // from the override
  EXPECT_EQ(c.data.custom.at("extra").list, "x.txt");
}

TEST(ConfigCustom, BadThresholdsListLoadsPrintsAndIsChecked) {
  defom::testing::TempDir d("cfg_custom");
  const std::string f = write(d, "t.yaml",
                              "data:\n  custom:\n    r:\n      list: a.txt\n"
                              "      bad_thresholds: [1, 5, 10]\n");
  const Config c = defom::load_config({f});
  EXPECT_EQ(c.data.custom.at("r").bad_thresholds, (std::vector<double>{1, 5, 10}));
  EXPECT_CONTAINS(defom::to_yaml(c), "bad_thresholds: [1.0, 5.0, 10.0]");
  // Printed and read back: the same config; an override replaces the list.
  const std::string back = write(d, "back.yaml", defom::to_yaml(c));
  EXPECT_EQ(defom::load_config({back}), c);
  const Config o = defom::load_config({f}, {"data.custom.r.bad_thresholds=[2, 4]"});
  EXPECT_EQ(o.data.custom.at("r").bad_thresholds, (std::vector<double>{2, 4}));
  // Not a list, not increasing, negative: the key and what is wrong.
  std::string e = error_of([&] { defom::load_config({f}, {"data.custom.r.bad_thresholds=3"}); });
  EXPECT_CONTAINS(e, "'data.custom.r.bad_thresholds'");
  EXPECT_CONTAINS(e, "a list of numbers");
  e = error_of([&] { defom::load_config({f}, {"data.custom.r.bad_thresholds=[3, 1]"}); });
  EXPECT_CONTAINS(e, "data.custom.r.bad_thresholds = [3.0, 1.0]");
  EXPECT_CONTAINS(e, "must be increasing");
  e = error_of([&] { defom::load_config({f}, {"data.custom.r.bad_thresholds=[-1, 1]"}); });
  EXPECT_CONTAINS(e, "finite numbers >= 0");
}

TEST(ConfigCustom, ErrorsNameTheKeyFileAndLine) {
  defom::testing::TempDir d("cfg_custom");
  // Unknown key in an entry: file:line and the nearest key.
  const std::string bad =
      write(d, "bad.yaml", "data:\n  custom:\n    r:\n      list: a.txt\n      dispariti: pfm\n");
  std::string e = error_of([&] { defom::load_config({bad}); });
  EXPECT_CONTAINS(e, bad + ":5");
  EXPECT_CONTAINS(e, "unknown key 'data.custom.r.dispariti'");
  EXPECT_CONTAINS(e, "did you mean 'disparity'");
  // Wrong type.
  const std::string type = write(d, "type.yaml", "data:\n  custom:\n    r:\n      sparse: maybe\n");
  e = error_of([&] { defom::load_config({type}); });
  EXPECT_CONTAINS(e, type + ":4");
  EXPECT_CONTAINS(e, "'data.custom.r.sparse'");
  EXPECT_CONTAINS(e, "a boolean");
  // A name that cannot be part of a key.
  e = error_of([&] { defom::load_config({}, {"data.custom={\"a.b\": {list: x}}"}); });
  EXPECT_CONTAINS(e, "custom dataset name 'a.b'");

  // Validation: each problem names its key and where it was set.
  const std::string inval = write(d, "inval.yaml",
                                  "data:\n  custom:\n    r:\n      list: a.txt\n"
                                  "      left: l/*.png\n      disparity: depth\n"
                                  "      fx: 0\n      mask_use: sometimes\n");
  e = error_of([&] { defom::load_config({inval}); });
  EXPECT_CONTAINS(e, "data.custom.r.list = a.txt (set at " + inval + ":4): give either a list");
  EXPECT_CONTAINS(e, "data.custom.r.right");
  EXPECT_CONTAINS(e, "data.custom.r.fx = 0.0 (set at " + inval + ":7): must be > 0");
  EXPECT_CONTAINS(e, "data.custom.r.baseline");
  EXPECT_CONTAINS(e, "data.custom.r.mask_use = sometimes");
  // A calibration file instead of fx + baseline, for depth ground truth only.
  e = error_of([&] {
    defom::load_config({}, {"data.custom.r={list: a.txt, disparity: depth, calib: c.txt, fx: 5}"});
  });
  EXPECT_CONTAINS(e, "data.custom.r.calib = c.txt");
  EXPECT_CONTAINS(e, "not both");
  e = error_of([&] { defom::load_config({}, {"data.custom.r={list: a.txt, calib: c.txt}"}); });
  EXPECT_CONTAINS(e, "disparity: depth only");
  EXPECT_EQ(defom::load_config({}, {"data.custom.r={list: a.txt, disparity: depth, calib: c.txt}"})
                .data.custom.at("r")
                .calib,
            "c.txt");
  e = error_of([&] { defom::load_config({}, {"data.custom.r.left=x/*.png"}); });
  EXPECT_CONTAINS(e, "data.custom.r.right");

  // Undeclared custom names in every dataset list.
  e = error_of([&] {
    defom::load_config({}, {"data.custom.r.list=a.txt", "train.train_datasets=[custom:q]"});
  });
  EXPECT_CONTAINS(e, "train.train_datasets");
  EXPECT_CONTAINS(e, "custom dataset 'custom:q' is not declared");
  EXPECT_CONTAINS(e, "declared: r");
  e = error_of([&] { defom::load_config({}, {"eval.datasets=[custom:r]"}); });
  EXPECT_CONTAINS(e, "(none are declared)");
  e = error_of([&] { defom::load_config({}, {"train.val_dataset=kiti15"}); });
  EXPECT_CONTAINS(e, "train.val_dataset");
  EXPECT_CONTAINS(e, "did you mean 'kitti15'");
}
