// Helpers of the process tests (tests/apps/): run one of the real binaries (built beside the
// tests: DEFOM_BINARY_DIR) with an argument vector, no shell, and capture its exit code, stdout
// and stderr; and the tiny data the tests share (a synthetic Scene Flow set written by
// defom_synth itself, the RAFT-Stereo baseline config with two iterations, and checkpoints
// written by a one-step defom_train run), made once per test process on first use.
//
// Torch-free: the suite links defomlib_base only (config, formats, OpenCV, JSON) and looks at
// what the binaries wrote through the project's own readers.
#pragma once

#include <gtest/gtest.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "process_test_util.h"
#include "test_util.h"

namespace defom::testing {

// A generous guard against a hung binary only (every run here takes seconds); no test asserts
// on time.
constexpr double kHangGuardS = 300;

struct ProcResult {
  std::string command;   // as typed in a shell (for the failure messages)
  int exit_code = -1;    // the exit status; 128 + signal when killed; -1 when it did not start
  bool hung = false;     // killed by the hang guard
  std::string out, err;  // stdout, stderr
  std::string all() const { return out + err; }
  // Everything a failed expectation should show.
  std::string describe() const {
    std::ostringstream s;
    s << "$ " << command << "\nexit code " << exit_code << (hung ? " (killed: hung)" : "")
      << "\n--- stdout ---\n"
      << out << "--- stderr ---\n"
      << err << "--------------";
    return s.str();
  }
};

// The path of a binary built with the tests.
inline std::string binary_path(const std::string& name) {
  return std::string(DEFOM_BINARY_DIR) + "/" + name;
}

// Runs DEFOM_BINARY_DIR/<name> with `args` (and `env` entries "K=V" added to this process's
// environment), waits for it (killing it after `guard_s`) and returns what it did. stdout and
// stderr go to files (no pipe to fill up), read back at the end. The binaries run with one
// thread (OMP_NUM_THREADS=1 unless `env` sets it): on the shared 2-core machine a second
// intra-op thread made the tiny forwards 3x slower, and run_binaries below runs two at a time.
inline ProcResult run_binary(const std::string& name, const std::vector<std::string>& args,
                             std::vector<std::string> env = {}, double guard_s = kHangGuardS,
                             const std::string& cwd = "") {
  bool threads_set = false;
  for (const auto& e : env) threads_set |= e.rfind("OMP_NUM_THREADS=", 0) == 0;
  if (!threads_set) env.push_back("OMP_NUM_THREADS=1");
  ProcResult r;
  const std::string exe = binary_path(name);
  r.command = exe;
  for (const auto& a : args) {
    const bool plain = !a.empty() && a.find_first_of(" '\"*?$;&|<>()[]{}\\") == std::string::npos;
    r.command += " " + (plain ? a : "'" + a + "'");
  }
  if (!std::filesystem::exists(exe)) {
    r.err = exe + " is not built\n";
    return r;
  }
  TempDir io("proc");
  const std::string out_file = io.file("stdout"), err_file = io.file("stderr");
  std::vector<std::string> argv = {exe};
  argv.insert(argv.end(), args.begin(), args.end());
  const pid_t pid = start_process(argv, env, {out_file, err_file, false, cwd}, &r.err);
  if (pid < 0) return r;
  r.exit_code = wait_process(pid, guard_s);
  r.hung = r.exit_code == -1;
  r.out = slurp(out_file);
  r.err = slurp(err_file);
  return r;
}

struct Invocation {
  std::string binary;
  std::vector<std::string> args;
  std::string cwd = {};  // "" = this process's working directory
};

// Runs independent invocations, `jobs` at a time (the refusal tables: each run is mostly the
// process start-up); the results in the order given.
inline std::vector<ProcResult> run_binaries(const std::vector<Invocation>& runs, int jobs = 2) {
  std::vector<ProcResult> results(runs.size());
  std::atomic<size_t> next{0};
  std::vector<std::thread> workers;
  for (int j = 0; j < jobs; ++j)
    workers.emplace_back([&] {
      for (size_t i; (i = next.fetch_add(1)) < runs.size();)
        results[i] = run_binary(runs[i].binary, runs[i].args, {}, kHangGuardS, runs[i].cwd);
    });
  for (auto& w : workers) w.join();
  return results;
}

// A run that must be refused: a non-zero exit (1 when the binary reports "<binary>: error:",
// as every binary's main does; CLI11's own codes for a flag it rejects), no crash or hang, and
// `message` in stderr.
struct Refusal {
  std::string binary;
  std::vector<std::string> args;
  std::string message;
};

inline void expect_refusals(const std::vector<Refusal>& cases) {
  std::vector<Invocation> runs;
  for (const auto& c : cases) runs.push_back({c.binary, c.args});
  const auto results = run_binaries(runs);
  for (size_t i = 0; i < cases.size(); ++i) {
    const ProcResult& r = results[i];
    EXPECT_NE(r.exit_code, 0) << r.describe();
    EXPECT_FALSE(r.hung) << r.describe();
    EXPECT_LT(r.exit_code, 128) << "killed by a signal\n" << r.describe();
    if (r.err.find(cases[i].binary + ": error: ") != std::string::npos) {
      EXPECT_EQ(r.exit_code, 1) << r.describe();
    }
    EXPECT_TRUE(Contains(r.err, cases[i].message)) << r.describe();
  }
}

// Concatenation of argument lists: Args{"--a", "1"} + more.
inline std::vector<std::string> operator+(std::vector<std::string> a,
                                          const std::vector<std::string>& b) {
  a.insert(a.end(), b.begin(), b.end());
  return a;
}

inline bool exists(const std::string& path) { return std::filesystem::exists(path); }

// Whether two files hold the same bytes; when not, says where they first differ (not the bytes:
// PFMs are binary).
inline ::testing::AssertionResult SameBytes(const std::string& a, const std::string& b) {
  const std::string x = slurp(a), y = slurp(b);
  if (x.empty()) return ::testing::AssertionFailure() << a << " is empty or missing";
  if (x == y) return ::testing::AssertionSuccess();
  size_t i = 0;
  while (i < x.size() && i < y.size() && x[i] == y[i]) ++i;
  return ::testing::AssertionFailure() << a << " (" << x.size() << " bytes) and " << b << " ("
                                       << y.size() << " bytes) differ from byte " << i;
}

// ---- the shared tiny data ----------------------------------------------------------------------

// The folder of the data shared by the tests of this process, removed at exit.
inline const TempDir& shared_dir() {
  static const std::unique_ptr<TempDir> dir = std::make_unique<TempDir>("apps_shared");
  return *dir;
}

// The RAFT-Stereo baseline variant (no DAv2 parts, no scale update), two test-mode iterations,
// a 32x64 training crop of batch 1, no loader workers: every run on it takes seconds.
inline std::string tiny_model_yaml() {
  return "model:\n  use_defom_context: false\n  use_defom_feature: false\n"
         "  depth_init: false\n  scale_update: false\n"
         "train:\n  batch_size: 1\n  image_size: [32, 64]\n  train_iters: 1\n  scale_iters: 0\n"
         "  num_workers: 0\n"
         "eval:\n  valid_iters: 2\n  scale_iters: 0\n";
}

// A synthetic Scene Flow set made by `defom_synth` (64x96, procedural textures, 3 training and
// 2 TEST pairs), and beside it tiny.yaml: tiny_model_yaml() with data.roots.sceneflow at the set
// and eval.datasets [things]. Created on first use; a failure is fatal for the caller.
struct SharedSet {
  std::string root;    // the Scene Flow root
  std::string config;  // tiny.yaml
  std::string error;   // why it could not be made ("" when it was)
};

inline const SharedSet& shared_set() {
  static const SharedSet set = [] {
    SharedSet s;
    s.root = shared_dir().file("Synthetic");
    const ProcResult r =
        run_binary("defom_synth", {"--out", s.root, "--train", "3", "--test", "2", "--size",
                                   "64x96", "--max-disp", "16", "--no-photos", "--threads", "1"});
    if (r.exit_code != 0) {
      s.error = "defom_synth failed:\n" + r.describe();
      return s;
    }
    s.config = shared_dir().write(
        "tiny.yaml", tiny_model_yaml() + "data:\n  roots:\n    sceneflow: " + s.root + "\n");
    return s;
  }();
  return set;
}

// Stops a test whose shared set could not be made, with defom_synth's output.
#define REQUIRE_SHARED_SET() \
  ASSERT_TRUE(defom::testing::shared_set().error.empty()) << defom::testing::shared_set().error

// The two TEST pairs of shared_set() (final pass, as `things` evaluates them) and their ground
// truth, in the order the things reader lists them.
inline std::string shared_test_file(const std::string& kind, int k) {
  const std::string frame = k == 0 ? "0006" : "0007";
  const std::string root = shared_set().root + "/FlyingThings3D/";
  if (kind == "disparity") return root + "disparity/TEST/A/0000/left/" + frame + ".pfm";
  return root + "frames_finalpass/TEST/A/0000/" + kind + "/" + frame + ".png";
}

// Checkpoints of the tiny model: `initial` (random initial weights, before any step) and `final`
// (after one training step on shared_set()), written by a real `defom_train` run.
struct SharedCheckpoints {
  std::string initial, final_weights;
  std::string error;
};

inline const SharedCheckpoints& shared_checkpoints() {
  static const SharedCheckpoints c = [] {
    SharedCheckpoints k;
    const SharedSet& set = shared_set();
    if (!set.error.empty()) {
      k.error = set.error;
      return k;
    }
    const std::string ckdir = shared_dir().file("checkpoints");
    const ProcResult r = run_binary(
        "defom_train", {"--config", set.config, "--set", "train.name=tiny", "--set",
                        "train.num_steps=1", "--set", "train.checkpoint_dir=" + ckdir, "--set",
                        "train.log_dir=" + shared_dir().file("runs"), "--no-validation"});
    k.initial = ckdir + "/tiny/initial.pth";
    k.final_weights = ckdir + "/tiny/tiny.pth";
    if (r.exit_code != 0 || !exists(k.initial) || !exists(k.final_weights))
      k.error = "defom_train failed or wrote no checkpoints:\n" + r.describe();
    return k;
  }();
  return c;
}

}  // namespace defom::testing
