// Helpers of the tests that run defom_train as several processes (tests/train/test_distributed.cpp
// on loopback, test_distributed_hosts.cpp across network namespaces): a fake Scene Flow tree, the
// tiny configs and arguments, the ranks' environment, and what the runs wrote read back.
#pragma once

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "io/checkpoint.h"
#include "io/formats.h"
#include "process_test_util.h"
#include "test_util.h"

namespace defom::testing {

struct Child {
  pid_t pid = -1;
  std::string out;  // stdout+stderr file
};

// Starts `args` with the current environment plus `env`, stdout and stderr to `out`.
inline Child spawn(const std::vector<std::string>& args, const std::vector<std::string>& env,
                   const std::string& out) {
  return {start_process(args, env, {out}), out};
}

// Exit code of the child (128+signal if killed), or -1 if it is still running after timeout_s
// (it is then killed).
inline int wait_for(Child& c, double timeout_s) {
  const int code = wait_process(c.pid, timeout_s);
  c.pid = -1;
  return code;
}

inline const std::string kTrain = std::string(DEFOM_BINARY_DIR) + "/defom_train";

// The collective timeout of the two-process runs (dist.timeout_s): far above anything a
// rank of a healthy run waits for (the other process's start-up, a step, rank 0's checkpoint
// writes: seconds each, under load too), however slow or loaded the machine; not more, since
// the long-validation test must outlast it.
constexpr int kDistTimeoutS = 60;

// How long a test lets one defom_train run go before it kills it and fails: a hang guard only
// (the runs take seconds, the long-validation one a little over a minute), well under
// ctest's 900 s per test.
constexpr double kHangGuardS = 300;

// A fake Scene Flow tree, clean and final passes with 2 FlyingThings3D TRAIN frames, 1 Monkaa
// and 1 Driving frame each (8 samples): random texture shifted by a constant disparity (dense,
// every pixel valid, so every rank's loss averages over as many pixels).
inline void sceneflow_tree(const std::string& root) {
  const int w = 112, h = 80;
  const std::vector<std::pair<std::string, std::string>> parts = {
      {"FlyingThings3D", "TRAIN/A/0000"},
      {"FlyingThings3D", "TRAIN/B/0001"},
      {"Monkaa", "a_rain_of_stones_x2"},
      {"Driving", "15mm_focallength/scene_forwards/fast"}};
  int f = 0;
  for (const char* pass : {"clean", "final"}) {
    for (const auto& [sub, rest] : parts) {
      const std::string img = root + "/" + sub + "/frames_" + pass + "pass/" + rest + "/";
      const std::string dsp = root + "/" + sub + "/disparity/" + rest + "/";
      for (const char* side : {"left", "right"}) {
        std::filesystem::create_directories(img + side);
        std::filesystem::create_directories(dsp + side);
      }
      const int d = 2 + f % 5;
      cv::RNG rng(100 + f++);
      cv::Mat tex(h, w + d, CV_8UC3);
      rng.fill(tex, cv::RNG::UNIFORM, 0, 255);
      ASSERT_TRUE(cv::imwrite(img + "left/0006.png", tex(cv::Rect(d, 0, w, h))));
      ASSERT_TRUE(cv::imwrite(img + "right/0006.png", tex(cv::Rect(0, 0, w, h))));
      const cv::Mat disp(h, w, CV_32FC1, cv::Scalar(static_cast<float>(d)));
      io::write_pfm(dsp + "left/0006.pfm", disp);
      io::write_pfm(dsp + "right/0006.pfm", disp);
    }
  }
}

// The DEFOM baseline variant (no DAv2) at a tiny crop, or with `full` the full ViT-S model
// (random DINOv2 weights) with one scale update and drop path off: drop path draws per sample
// from each process's generator, so ranks with one sample each draw other masks than one
// process with both (in the reference's DDP runs too).
inline std::string write_config(const TempDir& dir, int num_steps, bool full = false) {
  const std::string path = dir.file("tiny.yaml");
  std::ofstream f(path);
  f << "model:\n"
    << (full ? "  drop_path_rate: 0.0\n"
             : "  use_defom_context: false\n  use_defom_feature: false\n  depth_init: false\n"
               "  scale_update: false\n")
    << "train:\n"
       "  batch_size: 2\n  num_steps: "
    << num_steps << "\n  image_size: [64, 96]\n  train_iters: 3\n  scale_iters: " << (full ? 1 : 0)
    << "\n"
       "  num_workers: 0\n  save_latest_ckpt_freq: 1\n  save_ckpt_freq: 1000\n  log_freq: 1\n"
       "  val_freq: 1000\n"
       "dist:\n  timeout_s: "
    << kDistTimeoutS
    << "\n"
       "eval:\n  scale_iters: "
    << (full ? 1 : 0)
    << "\n"
       "data:\n  roots:\n    sceneflow: "
    << dir.file("SceneFlow") << "\n";
  return path;
}

inline std::vector<std::string> train_args(const std::string& config, const std::string& dir,
                                           const std::string& name) {
  return {kTrain,      "--config",
          config,      "--no-validation",
          "--threads", "1",
          "--set",     "train.name=" + name,
          "--set",     "train.checkpoint_dir=" + dir + "/checkpoints",
          "--set",     "train.log_dir=" + dir + "/runs"};
}

// A custom validation list (data.custom.<name>.list) of the tree's clean and final FlyingThings3D
// and Monkaa pairs (4), `repeats` times.
inline std::string validation_list(const TempDir& dir, int repeats) {
  std::string list;
  for (int rep = 0; rep < repeats; ++rep)
    for (const char* pass : {"clean", "final"})
      for (const char* rest : {"FlyingThings3D/%s/TRAIN/A/0000", "Monkaa/%s/a_rain_of_stones_x2"}) {
        char img[256], dsp[256];
        std::snprintf(img, sizeof img, rest, (std::string("frames_") + pass + "pass").c_str());
        std::snprintf(dsp, sizeof dsp, rest, "disparity");
        list += std::string("SceneFlow/") + img + "/left/0006.png SceneFlow/" + img +
                "/right/0006.png SceneFlow/" + dsp + "/left/0006.pfm\n";
      }
  const std::string path = dir.file("val.txt");
  std::ofstream(path) << list;
  return path;
}

// train_args with validation on `list` every `val_freq` steps.
inline std::vector<std::string> validating_train_args(const std::string& config,
                                                      const std::string& dir,
                                                      const std::string& name,
                                                      const std::string& list, int val_freq) {
  auto a = train_args(config, dir, name);
  a.erase(std::find(a.begin(), a.end(), "--no-validation"));
  a.insert(a.end(), {"--set", "train.val_freq=" + std::to_string(val_freq), "--set",
                     "train.val_dataset=custom:val", "--set", "data.custom.val.list=" + list});
  return a;
}

// The records of a train.jsonl with a "validation".
inline std::vector<nlohmann::json> read_validations(const std::string& path) {
  std::vector<nlohmann::json> out;
  std::ifstream in(path);
  for (std::string line; std::getline(in, line);) {
    if (line.empty()) continue;
    auto j = nlohmann::json::parse(line);
    if (j.contains("validation")) out.push_back(j);
  }
  return out;
}

inline std::vector<std::string> rank_env(int rank, int world, int port) {
  return {"RANK=" + std::to_string(rank),
          "WORLD_SIZE=" + std::to_string(world),
          "LOCAL_RANK=" + std::to_string(rank),
          "LOCAL_WORLD_SIZE=" + std::to_string(world),
          "MASTER_ADDR=127.0.0.1",
          "MASTER_PORT=" + std::to_string(port)};
}

// The records of a train.jsonl with a "loss" (one per logged step).
inline std::vector<nlohmann::json> read_jsonl(const std::string& path) {
  std::vector<nlohmann::json> out;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    auto j = nlohmann::json::parse(line);
    if (j.contains("loss")) out.push_back(j);
  }
  return out;
}

inline size_t count_files(const std::string& dir) {
  if (!std::filesystem::exists(dir)) return 0;
  size_t n = 0;
  for (const auto& e : std::filesystem::recursive_directory_iterator(dir))
    if (e.is_regular_file()) ++n;
  return n;
}

// The per-step loss, gradient norm (after the all-reduce) and EPE of two runs of `steps` steps
// on the global batch agree. Step 1 runs the same weights on the same samples, split otherwise
// between the ranks: only the order of float sums differs. Measured <= 3.5e-6 relative (the
// gradient norm: AVX-512 host with OpenBLAS's own kernel choice, 5.4e-7 with
// OPENBLAS_CORETYPE=Haswell; 4.0e-6 on an AVX2 host), so 1e-5. AdamW's first update is
// lr * sign(g) elementwise, so the gradient elements that rounding leaves near 0 step by +-lr in
// one run and the other way in the other, and from step 2 on the runs compute on weights that
// differ (by 5.5e-4 to 7.1e-4 of the update at step 3): measured <= 1.7e-5 at step 2 and
// <= 6.9e-5 at step 3, on the same host, its two OpenBLAS kernel sets (the drift grows with
// step 1's rounding, which they change 6.5x), so 3e-4. What the checks are for is of another
// order: a step on one rank's samples or a metric not averaged over the ranks moves these by
// the samples' spread (metrics not averaged from step 2 on: 19-38 %).
inline void expect_steps_agree(const std::string& jsonl_a, const std::string& jsonl_b,
                               size_t steps) {
  const auto a = read_jsonl(jsonl_a);
  const auto b = read_jsonl(jsonl_b);
  ASSERT_EQ(a.size(), steps) << jsonl_a;
  ASSERT_EQ(b.size(), steps) << jsonl_b;
  for (size_t k = 0; k < steps; ++k) {
    const double tol = k == 0 ? 1e-5 : 3e-4;
    std::ostringstream line;
    line << "step " << k + 1 << " relative differences:";
    for (const char* key : {"loss", "grad_norm", "epe"}) {
      const double x = a[k].at(key), y = b[k].at(key);
      line << " " << key << " " << std::abs(x - y) / std::abs(x);
      EXPECT_NEAR(x, y, tol * std::abs(x)) << key << " at step " << k + 1;
    }
    std::cerr << line.str() << std::endl;
  }
}

// How far the weights of two runs from the same initial weights are apart: the largest element
// difference, and the difference's norm relative to the update's (a's weights minus init).
struct WeightsComparison {
  double max_diff = 0.0, relative = 0.0, update_norm = 0.0;
};

inline WeightsComparison compare_weights(const std::string& a_path, const std::string& b_path,
                                         const std::string& init_path) {
  const auto a = io::load_state_dict(a_path);
  const auto b = io::load_state_dict(b_path);
  const auto init = io::load_state_dict(init_path);
  EXPECT_EQ(a.size(), b.size());
  EXPECT_EQ(a.size(), init.size());
  WeightsComparison c;
  double diff2 = 0.0, update2 = 0.0;
  for (size_t i = 0; i < std::min({a.size(), b.size(), init.size()}); ++i) {
    EXPECT_EQ(a[i].first, b[i].first);
    if (!a[i].second.is_floating_point()) {
      EXPECT_TRUE(torch::equal(a[i].second, b[i].second)) << a[i].first;
      continue;
    }
    const auto d = (a[i].second - b[i].second).to(torch::kFloat64);
    const auto u = (a[i].second - init[i].second).to(torch::kFloat64);
    c.max_diff = std::max(c.max_diff, d.abs().max().item<double>());
    diff2 += d.pow(2).sum().item<double>();
    update2 += u.pow(2).sum().item<double>();
  }
  c.update_norm = std::sqrt(update2);
  c.relative = update2 > 0 ? std::sqrt(diff2 / update2) : 0.0;
  std::cerr << "weights: max |a - b| " << c.max_diff << ", |difference| / |update| " << c.relative
            << ", |update| " << c.update_norm << "\n";
  return c;
}

}  // namespace defom::testing
