// The camera: section (a calibrated rig for defom_infer) and the flags that set its keys: one
// source for the calibration path, the rectification alpha, the left-right check and the point
// cloud filters, from a config file or from defom_infer's flags.
#include <gtest/gtest.h>

#include <CLI/CLI.hpp>
#include <string>
#include <vector>

#include "io/config.h"
#include "io/config_cli.h"
#include "io/config_test_util.h"
#include "test_util.h"

using defom::Config;
using defom::testing::config_error_of;
using defom::testing::TempDir;

namespace {

// Parses args with the config and camera options, then resolves the configuration.
Config resolve(std::vector<std::string> args) {
  CLI::App app("test");
  defom::ConfigOptions opts;
  defom::add_config_options(app, opts);
  defom::add_camera_options(app, opts, "camera");
  std::vector<char*> argv;
  std::string prog = "defom_test";
  argv.push_back(prog.data());
  for (std::string& a : args) argv.push_back(a.data());
  app.parse(static_cast<int>(argv.size()), argv.data());
  return defom::resolve_config(opts);
}

}  // namespace

TEST(ConfigCamera, SectionLoadsPrintsAndLoadsBack) {
  TempDir dir;
  const std::string f = dir.write("rig.yaml",
                                  "camera:\n  calib: rigs/left.yaml,rigs/right.yaml\n"
                                  "  rectify_alpha: 0.5\n  confidence: true\n  lr_tau: 2\n"
                                  "  min_depth: 0.3\n  max_depth: 20\n  min_confidence: 0.4\n");
  const Config c = defom::load_config({f});
  EXPECT_EQ(c.camera.calib, "rigs/left.yaml,rigs/right.yaml");
  EXPECT_EQ(c.camera.rectify_alpha, 0.5);
  EXPECT_TRUE(c.camera.confidence);
  EXPECT_EQ(c.camera.lr_tau, 2.0);
  EXPECT_EQ(c.camera.min_depth, 0.3);
  EXPECT_EQ(c.camera.max_depth, 20.0);
  EXPECT_EQ(c.camera.min_confidence, 0.4);
  const std::string yaml = defom::to_yaml(c);
  EXPECT_CONTAINS(yaml, "camera:\n  calib: ");
  EXPECT_EQ(defom::load_config({dir.write("back.yaml", yaml)}), c);
  // Defaults: no calibration, the reference-free choices of defom_infer.
  const Config d = defom::load_config({});
  EXPECT_EQ(d.camera.calib, "");
  EXPECT_EQ(d.camera.lr_tau, 1.0);
  EXPECT_FALSE(d.camera.confidence);
}

TEST(ConfigCamera, FlagsOverrideTheFileAndKeepAnyPath) {
  TempDir dir;
  const std::string f = dir.write("rig.yaml",
                                  "camera:\n  calib: from_file.txt\n  lr_tau: 2\n"
                                  "  max_depth: 20\n");
  // A path that YAML would not read as a plain string: quotes, a backslash, ': ' and '#'.
  const std::string odd = "my rig/\"a\" b\\c: #1.txt";
  const Config c = resolve({"--config", f, "--calib", odd, "--min-depth", "0.5", "--confidence",
                            "--min-confidence", "0.25", "--rectify-alpha", "1"});
  EXPECT_EQ(c.camera.calib, odd);
  EXPECT_EQ(c.camera.min_depth, 0.5);
  EXPECT_TRUE(c.camera.confidence);
  EXPECT_EQ(c.camera.min_confidence, 0.25);
  EXPECT_EQ(c.camera.rectify_alpha, 1.0);
  EXPECT_EQ(c.camera.lr_tau, 2.0);  // from the file
  EXPECT_EQ(c.camera.max_depth, 20.0);
  // Without flags the file's values stand.
  EXPECT_EQ(resolve({"--config", f}).camera.calib, "from_file.txt");
}

TEST(ConfigCamera, ProblemsNameTheKey) {
  // A value the key cannot take fails the flag's parse, naming the flag and the key.
  std::string e;
  try {
    resolve({"--lr-tau", "abc"});
    ADD_FAILURE() << "--lr-tau abc was accepted";
  } catch (const CLI::ValidationError& ex) {
    e = ex.what();
  }
  EXPECT_CONTAINS(e, "--lr-tau");
  EXPECT_CONTAINS(e, "camera.lr_tau");
  e = config_error_of([] { resolve({"--min-confidence", "0.5"}); });
  EXPECT_CONTAINS(e, "camera.min_confidence");
  EXPECT_CONTAINS(e, "needs camera.confidence");
  e = config_error_of([] { resolve({"--min-depth", "5", "--max-depth", "2"}); });
  EXPECT_CONTAINS(e, "camera.max_depth");
  EXPECT_CONTAINS(e, "larger than camera.min_depth");
  e = config_error_of([] { resolve({"--rectify-alpha", "1.5", "--lr-tau", "-1"}); });
  EXPECT_CONTAINS(e, "camera.rectify_alpha");
  EXPECT_CONTAINS(e, "camera.lr_tau");
  e = config_error_of([] { defom::load_config({}, {"camera.calibration=x.txt"}); });
  EXPECT_CONTAINS(e, "did you mean 'camera.calib'");
}
