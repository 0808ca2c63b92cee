// defom_sweep's command line: the variants it would run (--print-config) and its errors (the real
// binary, built beside the tests: DEFOM_BINARY_DIR).
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <fstream>
#include <string>

#include "test_util.h"

namespace {

struct Run {
  int status = -1;
  std::string output;  // stdout and stderr
};

Run run_sweep(const std::string& args) {
  const std::string cmd = std::string(DEFOM_BINARY_DIR) + "/defom_sweep " + args + " 2>&1";
  Run r;
  FILE* p = ::popen(cmd.c_str(), "r");
  if (!p) return r;
  std::array<char, 4096> buf;
  for (size_t n; (n = std::fread(buf.data(), 1, buf.size(), p)) > 0;)
    r.output.append(buf.data(), n);
  const int st = ::pclose(p);
  r.status = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}

}  // namespace

TEST(SweepCli, PrintsEveryVariantsConfigurationAndNamesBadInput) {
  defom::testing::TempDir tmp("sweep_cli");
  const std::string base = tmp.file("tiny.yaml");
  std::ofstream(base) << "model: {use_defom_context: false, use_defom_feature: false, "
                         "depth_init: false, scale_update: false}\n"
                         "train: {scale_iters: 0}\neval: {scale_iters: 0}\n";
  const std::string out = " --out " + tmp.file("out");
  auto r = run_sweep("--config " + base + " --grid train.lr=1e-4,2e-4 --steps 7" + out +
                     " --print-config");
  EXPECT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("# variant tiny+lr=1e-4\n"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("# variant tiny+lr=2e-4\n"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("num_steps: 7"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("name: \"tiny+lr=2e-4\""), std::string::npos) << r.output;
  // The evaluation's flags write each variant's eval keys.
  r = run_sweep("--config " + base + " --grid train.lr=1e-4 --dataset kitti15 --res quarter" +
                " --on-error skip" + out + " --print-config");
  EXPECT_EQ(r.status, 0) << r.output;
  for (const char* line :
       {"  datasets: [kitti15]\n", "  middlebury_res: Q\n", "  on_error: skip\n"})
    EXPECT_NE(r.output.find(line), std::string::npos) << line << r.output;

  r = run_sweep("--config " + base + " --grid train.lr" + out);
  EXPECT_EQ(r.status, 1) << r.output;
  EXPECT_NE(r.output.find("defom_sweep: error: --grid 'train.lr': expected KEY=V1,V2"),
            std::string::npos)
      << r.output;
  r = run_sweep("--config " + base + " --grid train.no_such_key=1,2" + out);
  EXPECT_EQ(r.status, 1) << r.output;
  EXPECT_NE(r.output.find("no_such_key"), std::string::npos) << r.output;
  r = run_sweep("--configs " + tmp.file("missing") + out);
  EXPECT_EQ(r.status, 1) << r.output;
  EXPECT_NE(r.output.find("config folder not found: " + tmp.file("missing")), std::string::npos)
      << r.output;
  r = run_sweep("--config " + base + " --grid train.lr=1e-4 --set train.name=x" + out);
  EXPECT_EQ(r.status, 1) << r.output;
  EXPECT_NE(r.output.find("train.name is set by the sweep"), std::string::npos) << r.output;
}
