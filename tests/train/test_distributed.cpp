// Distributed data-parallel training (src/train/distributed.h): the loader's DistributedSampler
// shards, the Gloo collectives in-process, and defom_train end to end with 2 processes on
// loopback: the weights equal a single-process run with the global batch, rank 0 alone writes
// files, a killed rank stops the other with an error, a missing peer times out, and a validation
// longer than the collective timeout does not stop the run.
//
// No test here depends on how fast the machine is: the runs' collective timeout
// (kDistTimeoutS) is far above anything a healthy rank waits for, the limits on the runs
// (kHangGuardS) only stop a hung test, and the long validation is made long by a test hook.
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <torch/torch.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "data/datasets.h"
#include "data/loader.h"
#include "eval/evaluate.h"
#include "golden.h"
#include "infer/predictor_test_util.h"
#include "io/checkpoint.h"
#include "io/config_cli.h"
#include "io/config_test_util.h"
#include "io/formats.h"
#include "models/defom_stereo.h"
#include "models/fill.h"
#include "test_util.h"
#include "train/dist_train_test_util.h"
#include "train/distributed.h"
#include "train/distributed_test_util.h"
#include "train/schedule.h"
#include "train/step.h"

using namespace defom;
namespace fs = std::filesystem;
namespace tu = defom::testing;
using defom::testing::free_port;
using defom::testing::run_two_ranks;
using namespace defom::testing;  // the process-run helpers of dist_train_test_util.h

namespace {

// ---- helpers -----------------------------------------------------------------------------------

// In-memory samples whose left image encodes the index (loader sharding).
class IndexDataset : public data::StereoDataset {
 public:
  explicit IndexDataset(size_t n) {
    for (size_t i = 0; i < n; ++i) {
      data::SampleFiles f;
      f.left = "mem/" + std::to_string(i);
      files_.push_back(f);
    }
  }
  std::string name() const override { return "index"; }
  bool sparse() const override { return false; }
  const std::vector<data::SampleFiles>& samples() const override { return files_; }
  data::StereoSample load(size_t i) const override {
    data::StereoSample s;
    s.files = files_.at(i);
    s.left = cv::Mat(4, 4, CV_32FC3, cv::Scalar::all(static_cast<double>(i)));
    s.right = s.left.clone();
    s.disp = cv::Mat(4, 4, CV_32FC1, cv::Scalar(1.0f));
    return s;
  }

 private:
  std::vector<data::SampleFiles> files_;
};

}  // namespace

// ---- sharding ----------------------------------------------------------------------------------

TEST(Distributed, ShardsFollowDistributedSampler) {
  // torch: indices += indices[:padding]; indices[rank:total_size:num_replicas].
  const std::vector<size_t> order = {7, 3, 5, 0, 1};
  EXPECT_EQ(data::shard_order(order, 0, 2), (std::vector<size_t>{7, 5, 1}));
  EXPECT_EQ(data::shard_order(order, 1, 2), (std::vector<size_t>{3, 0, 7}));
  EXPECT_EQ(data::shard_order(order, 2, 3), (std::vector<size_t>{5, 7}));
  EXPECT_EQ(data::shard_order({4}, 2, 3), (std::vector<size_t>{4}));
  EXPECT_THROW(data::shard_order(order, 2, 2), std::invalid_argument);
}

TEST(Distributed, RankBatchesTogetherAreTheSingleProcessBatch) {
  auto ds = std::make_shared<IndexDataset>(13);
  data::LoaderOptions single;
  single.batch_size = 6;
  single.num_workers = 0;
  single.augment = false;
  single.seed = 5;
  single.num_epochs = 3;
  data::Loader one(ds, single);
  std::vector<data::Loader*> ranks;
  std::vector<std::unique_ptr<data::Loader>> owned;
  for (int r = 0; r < 3; ++r) {
    auto o = single;
    o.batch_size = 2;
    o.num_replicas = 3;
    o.rank = r;
    owned.push_back(std::make_unique<data::Loader>(ds, o));
  }
  EXPECT_EQ(one.batches_per_epoch(), 2);        // 13 / 6
  EXPECT_EQ(owned[0]->batches_per_epoch(), 2);  // ceil(13 / 3) = 5 per rank, / 2
  for (int k = 0; k < 6; ++k) {
    auto b = one.next();
    ASSERT_TRUE(b);
    std::multiset<size_t> want(b->indices.begin(), b->indices.end()), got;
    for (auto& l : owned) {
      auto rb = l->next();
      ASSERT_TRUE(rb);
      EXPECT_EQ(rb->epoch, b->epoch);
      EXPECT_EQ(rb->batch, b->batch);
      got.insert(rb->indices.begin(), rb->indices.end());
    }
    EXPECT_EQ(got, want) << "batch " << k;
  }
}

// ---- collectives in one process
// ------------------------------------------------------------------

TEST(Distributed, GlooAveragesGradientsAndBroadcasts) {
  std::vector<std::vector<torch::Tensor>> grads(2), bcast(2);
  std::vector<std::vector<double>> means(2);
  const auto errors = run_two_ranks([&](int rank, train::Distributed& d) {
    // Three parameters; the second has a gradient on rank 1 only, the third on none.
    std::vector<torch::Tensor> ps = {torch::zeros({3, 4}, torch::requires_grad()),
                                     torch::zeros({5}, torch::requires_grad()),
                                     torch::zeros({2}, torch::requires_grad())};
    ps[0].mutable_grad() = torch::full({3, 4}, rank == 0 ? 1.0 : 3.0);
    if (rank == 1) ps[1].mutable_grad() = torch::full({5}, 4.0);
    d.set_step(7);
    d.average_gradients(ps, /*bucket_mb=*/1e-5);  // tiny buckets: several in flight
    for (auto& p : ps) grads[rank].push_back(p.grad());
    std::vector<torch::Tensor> ts = {torch::full({2, 2}, rank + 1.0),
                                     torch::full({3}, rank + 10, torch::kInt64)};
    d.broadcast(ts);
    bcast[rank] = ts;
    means[rank] = d.average({rank * 2.0, 1.0});
  });
  for (int r = 0; r < 2; ++r) {
    ASSERT_EQ(errors[r], "") << "rank " << r;
    EXPECT_TRUE(torch::allclose(grads[r][0], torch::full({3, 4}, 2.0)));
    ASSERT_TRUE(grads[r][1].defined());
    EXPECT_TRUE(torch::allclose(grads[r][1], torch::full({5}, 2.0)));
    EXPECT_FALSE(grads[r][2].defined());
    EXPECT_TRUE(torch::equal(bcast[r][0], torch::full({2, 2}, 1.0)));
    EXPECT_TRUE(torch::equal(bcast[r][1], torch::full({3}, 10, torch::kInt64)));
    EXPECT_EQ(means[r], (std::vector<double>{1.0, 1.0}));
  }
}

// ---- SyncBatchNorm ---------------------------------------------------------------------------

// The dist section from torchrun's environment, then defom_train's flags (which win); the -1
// defaults resolved by dist_options; the ranges checked by the configuration.
TEST(Distributed, EnvironmentFlagsAndValidation) {
  const auto resolve = [](std::vector<std::string> args) {
    CLI::App app("test");
    ConfigOptions opts;
    add_config_options(app, opts);
    add_distributed_options(app, opts, "Distributed");
    std::vector<char*> argv{const_cast<char*>("defom_train")};
    for (std::string& a : args) argv.push_back(a.data());
    app.parse(static_cast<int>(argv.size()), argv.data());
    return resolve_config(opts);
  };
  ::setenv("WORLD_SIZE", "4", 1);
  ::setenv("RANK", "2", 1);
  ::setenv("MASTER_ADDR", "10.0.0.1", 1);
  ::setenv("MASTER_PORT", "1234", 1);
  auto o = train::dist_options(resolve({}).dist);
  EXPECT_EQ(o.world_size, 4);
  EXPECT_EQ(o.rank, 2);
  EXPECT_EQ(o.local_rank, 2);
  EXPECT_EQ(o.local_world_size, 4);
  EXPECT_EQ(o.master_addr, "10.0.0.1");
  EXPECT_EQ(o.master_port, 1234);
  EXPECT_DOUBLE_EQ(o.timeout_s, 1800);
  o = train::dist_options(resolve({"--rank", "3", "--set", "dist.timeout_s=5"}).dist);
  EXPECT_EQ(o.rank, 3);
  EXPECT_EQ(o.local_rank, 3);
  EXPECT_DOUBLE_EQ(o.timeout_s, 5);
  std::string msg = defom::testing::config_error_of([&] { resolve({"--rank", "4"}); });
  EXPECT_NE(msg.find("dist.rank = 4"), std::string::npos) << msg;
  EXPECT_NE(msg.find("0 to dist.world_size - 1"), std::string::npos) << msg;
  ::setenv("RANK", "x", 1);
  msg = defom::testing::config_error_of([&] { resolve({}); });
  EXPECT_NE(msg.find("environment variable RANK='x'"), std::string::npos) << msg;
  for (const char* v : {"WORLD_SIZE", "RANK", "MASTER_ADDR", "MASTER_PORT"}) ::unsetenv(v);
  msg = defom::testing::config_error_of([&] { resolve({"--set", "train.dist_timeout_s=3"}); });
  EXPECT_NE(msg.find("renamed dist.timeout_s"), std::string::npos) << msg;
}

// Where Gloo listens: MASTER_ADDR 127.0.0.1 means this machine; a name is resolved and the
// address routing to it is used, with a warning when that is loopback while ranks are said to
// run on other machines (LOCAL_WORLD_SIZE < WORLD_SIZE: Debian maps the hostname to 127.0.1.1).
TEST(Distributed, GlooListensOnTheAddressThatRoutesToTheMaster) {
  for (const bool several_machines : {false, true}) {
    std::string endpoint[2];
    const auto errors =
        run_two_ranks([&](int rank, train::Distributed& d) { endpoint[rank] = d.endpoint(); },
                      [&](train::DistOptions& o) {
                        o.master_addr = "localhost";
                        o.local_world_size = several_machines ? 1 : 2;
                      });
    ASSERT_EQ(errors[0], "");
    ASSERT_EQ(errors[1], "");
    for (const auto& e : endpoint) {
      EXPECT_TRUE(Contains(e, "(the address that routes to MASTER_ADDR localhost)")) << e;
      EXPECT_EQ(Contains(e, "warning: a loopback address"), several_machines) << e;
    }
  }
  std::string endpoint;
  ASSERT_EQ(run_two_ranks([&](int rank, train::Distributed& d) {
              if (rank == 0) endpoint = d.endpoint();
            })[0],
            "");
  EXPECT_EQ(endpoint, "127.0.0.1");
}

// ---- defom_train, two processes
// ------------------------------------------------------------------

// The baseline and the full model (BatchNorm training: SyncBatchNorm across the ranks).
class DistributedTrainVariants : public ::testing::TestWithParam<bool> {};

TEST_P(DistributedTrainVariants, TwoRanksMatchOneProcessWithTheGlobalBatch) {
  const bool full = GetParam();
  tu::TempDir dir(full ? "dist_train_full" : "dist_train");
  sceneflow_tree(dir.file("SceneFlow"));
  const std::string config = write_config(dir, 3, full);
  const auto t0 = std::chrono::steady_clock::now();
  // Single process, global batch 2.
  Child single = spawn(train_args(config, dir.str(), "single"), {}, dir.file("single.log"));
  ASSERT_GT(single.pid, 0);
  ASSERT_EQ(wait_for(single, kHangGuardS), 0) << tu::slurp(dir.file("single.log"));
  const auto t1 = std::chrono::steady_clock::now();
  // Two ranks with batch 1 each; rank 1 is given its own output folders, which must stay empty.
  const int port = free_port();
  auto a0 = train_args(config, dir.str(), "dist");
  auto a1 = train_args(config, dir.file("rank1"), "dist");
  Child r0 = spawn(a0, rank_env(0, 2, port), dir.file("rank0.log"));
  Child r1 = spawn(a1, rank_env(1, 2, port), dir.file("rank1.log"));
  ASSERT_GT(r0.pid, 0);
  ASSERT_GT(r1.pid, 0);
  const int c0 = wait_for(r0, kHangGuardS), c1 = wait_for(r1, 60);
  const std::string log0 = tu::slurp(dir.file("rank0.log"));
  const std::string log1 = tu::slurp(dir.file("rank1.log"));
  ASSERT_EQ(c0, 0) << log0;
  ASSERT_EQ(c1, 0) << log1;
  const auto t2 = std::chrono::steady_clock::now();
  std::cerr << "single " << std::chrono::duration<double>(t1 - t0).count() << " s, 2 ranks "
            << std::chrono::duration<double>(t2 - t1).count() << " s\n";
  EXPECT_NE(log0.find("2 ranks"), std::string::npos) << log0;
  EXPECT_NE(log0.find("BatchNorm: trains (SyncBatchNorm)"), std::string::npos) << log0;
  EXPECT_EQ(log1, "");                            // rank 0 alone logs
  EXPECT_EQ(count_files(dir.file("rank1")), 0u);  // and writes files
  EXPECT_TRUE(fs::exists(dir.file("runs/dist/train.jsonl")));

  // The per-step loss and gradient norm (after the all-reduce) of the global batch.
  expect_steps_agree(dir.file("runs/single/train.jsonl"), dir.file("runs/dist/train.jsonl"), 3);
  // The weights. AdamW turns gradient elements that are ~0 into ~lr-sized steps of either sign,
  // so a few elements may differ by up to a step (a few lr): the update as a whole must agree.
  const tu::WeightsComparison w = tu::compare_weights(dir.file("checkpoints/single/single.pth"),
                                                      dir.file("checkpoints/dist/dist.pth"),
                                                      dir.file("checkpoints/dist/initial.pth"));
  EXPECT_GT(w.update_norm, 1e-2);  // training moved the weights
  // Measured 5.5e-4 to 7.1e-4 on an AVX-512 host (1.4e-3 on another); other samples or a wrong
  // averaging give differences of the order of the update itself.
  EXPECT_LT(w.relative, 1e-2);
  // An element moves by at most ~lr in each of Adam's first steps (|m / sqrt(v)| <= 1.001 for
  // t <= 3 at betas (0.9, 0.999)), so two runs differ by at most twice the steps' rates,
  // 2 (8e-6 + 2e-4 + 2e-4) = 8.2e-4 (one-cycle: the first step at lr / 25), reached by an
  // element whose gradient is ~0 in both later steps (measured 8.0e-4 for ViT-S, 5.0e-4 to
  // 5.8e-4 for the baseline); 5 lr is above it on every host and catches a larger update.
  EXPECT_LT(w.max_diff, 5 * 2e-4);
}

INSTANTIATE_TEST_SUITE_P(Variants, DistributedTrainVariants, ::testing::Values(false, true),
                         [](const ::testing::TestParamInfo<bool>& i) {
                           return i.param ? "FullViTS" : "Baseline";
                         });

TEST(DistributedTrain, KillingARankStopsTheOtherWithAnError) {
  tu::TempDir dir("dist_kill");
  sceneflow_tree(dir.file("SceneFlow"));
  const std::string config = write_config(dir, 1000);
  const int port = free_port();
  Child r0 =
      spawn(train_args(config, dir.str(), "kill"), rank_env(0, 2, port), dir.file("rank0.log"));
  Child r1 =
      spawn(train_args(config, dir.str(), "kill"), rank_env(1, 2, port), dir.file("rank1.log"));
  ASSERT_GT(r0.pid, 0);
  ASSERT_GT(r1.pid, 0);
  // Wait for a checkpoint (a step done on both ranks), then kill rank 1.
  const std::string latest = dir.file("checkpoints/kill/latest.pth");
  const auto deadline =
      std::chrono::steady_clock::now() + std::chrono::duration<double>(kHangGuardS);
  while (!fs::exists(latest) && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  ASSERT_TRUE(fs::exists(latest)) << tu::slurp(dir.file("rank0.log"));
  ::kill(r1.pid, SIGKILL);
  EXPECT_EQ(wait_for(r1, 60), 128 + SIGKILL);
  const auto killed = std::chrono::steady_clock::now();
  // Rank 0 notices in its next collective (the connection closes), at the latest when that
  // times out: the guard is above the timeout, and the time it took is printed, not judged.
  static_assert(kHangGuardS > 2 * kDistTimeoutS);
  const int code = wait_for(r0, kHangGuardS);
  const double took =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - killed).count();
  const std::string log0 = tu::slurp(dir.file("rank0.log"));
  EXPECT_NE(code, 0) << log0;
  EXPECT_NE(code, -1) << "rank 0 still running " << kHangGuardS << " s after rank 1 died:\n"
                      << log0;
  EXPECT_NE(log0.find("rank 0: peer lost during"), std::string::npos) << log0;
  EXPECT_NE(log0.find("latest.pth"), std::string::npos) << log0;
  std::cerr << "rank 0 stopped " << took << " s after rank 1 was killed\n";
  // The last good checkpoint is intact.
  EXPECT_NO_THROW(io::load_state_dict(latest));
  EXPECT_NO_THROW(io::load_pickle_file(latest));
}

TEST(DistributedTrain, AMissingPeerTimesOut) {
  tu::TempDir dir("dist_alone");
  sceneflow_tree(dir.file("SceneFlow"));
  const std::string config = write_config(dir, 5);
  auto args = train_args(config, dir.str(), "alone");
  // The timeout is what this test is about, and no peer exists: a short one decides nothing
  // that a slow machine would change.
  args.insert(args.end(), {"--set", "dist.timeout_s=3"});
  const auto t0 = std::chrono::steady_clock::now();
  Child r0 = spawn(args, rank_env(0, 2, free_port()), dir.file("rank0.log"));
  ASSERT_GT(r0.pid, 0);
  const int code = wait_for(r0, kHangGuardS);
  const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const std::string log0 = tu::slurp(dir.file("rank0.log"));
  EXPECT_NE(code, 0) << log0;
  EXPECT_NE(code, -1) << "still waiting for its peer after " << kHangGuardS << " s:\n" << log0;
  EXPECT_NE(log0.find("rank 0: cannot rendezvous with 2 ranks"), std::string::npos) << log0;
  EXPECT_NE(log0.find(" within 3 s "), std::string::npos) << log0;
  // It waited for the peer (a lower bound: a slower machine only waits longer).
  EXPECT_GE(took, 3.0);
  EXPECT_EQ(count_files(dir.file("checkpoints")), 0u);
}

// Validation sharded over two ranks: its numbers equal one process's evaluation of the same
// weights.
TEST(DistributedTrain, ShardedValidationEqualsOneProcess) {
  tu::TempDir dir("dist_val");
  sceneflow_tree(dir.file("SceneFlow"));
  const std::string list = validation_list(dir, 1);
  const std::string config = write_config(dir, 2);
  const int port = free_port();
  Child r0 = spawn(validating_train_args(config, dir.str(), "val", list, 1), rank_env(0, 2, port),
                   dir.file("rank0.log"));
  Child r1 = spawn(validating_train_args(config, dir.file("rank1"), "val", list, 1),
                   rank_env(1, 2, port), dir.file("rank1.log"));
  ASSERT_GT(r0.pid, 0);
  ASSERT_GT(r1.pid, 0);
  const int c0 = wait_for(r0, kHangGuardS), c1 = wait_for(r1, 60);
  const std::string log0 = tu::slurp(dir.file("rank0.log"));
  ASSERT_EQ(c0, 0) << log0;
  ASSERT_EQ(c1, 0) << tu::slurp(dir.file("rank1.log"));
  EXPECT_EQ(count_files(dir.file("rank1")), 0u);

  const auto validations = read_validations(dir.file("runs/val/train.jsonl"));
  ASSERT_EQ(validations.size(), 2u) << log0;  // steps 1 and 2: training went on after the first
  for (const auto& v : validations)
    std::cerr << "validation at step " << v["step"] << ": " << v["validation_s"] << " s\n";

  // One process, the final weights (identical on both ranks), one thread as the ranks had.
  at::set_num_threads(1);
  DataConfig data;
  data.custom["val"].list = list;
  const auto ds = data::make_dataset("custom:val", data);
  ModelConfig model;
  model.use_defom_context = model.use_defom_feature = model.depth_init = model.scale_update = false;
  infer::PredictorOptions po;
  po.ckpt = dir.file("checkpoints/val/val.pth");
  // eval.scale_iters of the config; iters: the default 32
  infer::Predictor predictor(defom::testing::predictor_config(model, EvalConfig().valid_iters, 0),
                             po);
  const auto one =
      eval::evaluate_dataset(predictor, *ds, eval::protocol_for_dataset("custom:val", data), {});
  auto want = one.accumulator.summary().to_json();
  auto got = validations.back()["validation"];
  for (const char* timed : {"runtime", "summary_line"}) {  // the FPS part differs
    want.erase(timed);
    got.erase(timed);
  }
  // The ranks' model and the one loaded from its checkpoint differ in float rounding (measured:
  // EPE 154.473033 vs 154.473039, 4e-8 relative); the sharding itself is exact
  // (tests/eval/test_eval_sharded.cpp).
  EXPECT_EQ(got["images"], want["images"]);
  EXPECT_EQ(got["regions"]["all"]["pixels"], want["regions"]["all"]["pixels"]);
  const double epe = want["epe"];
  EXPECT_NEAR(got["epe"].get<double>(), epe, 1e-6 * epe);
  EXPECT_NEAR(got["bad_pct"].get<double>(), want["bad_pct"].get<double>(), 0.02);
  EXPECT_GT(epe, 0.0);
}

// A validation longer than dist.timeout_s does not stop the run: a rank that has done its
// share waits for the others' for as long as they report images done, not for a fixed time
// (before sharding, rank 1 waited in its next all-reduce while rank 0 validated alone, and the
// collective timed out). The trainer's test hook DEFOM_TEST_VALIDATION_DELAY_S, set for rank 0
// only, makes each of its images take kDistTimeoutS / 4 + 2 s longer: its 4 images add up to
// more than the timeout on any machine, while rank 1, done with its share in seconds, waits;
// each image stays far within the timeout, and every other wait of the run has the same
// generous timeout as the other tests.
TEST(DistributedTrain, AValidationLongerThanTheTimeoutDoesNotStopTheRun) {
  tu::TempDir dir("dist_val_long");
  sceneflow_tree(dir.file("SceneFlow"));
  const std::string list = validation_list(dir, 2);  // 8 images, 4 per rank
  const std::string config = write_config(dir, 3);
  constexpr int kDelayS = kDistTimeoutS / 4 + 2;
  static_assert(4 * kDelayS > kDistTimeoutS && 2 * kDelayS < kDistTimeoutS);
  // One validation, at step 2 of 3 (step 3's all-reduces come after it), of 4 iterations: the
  // hook's delays make it long, not the images.
  auto args = [&](const std::string& out) {
    auto a = validating_train_args(config, out, "long", list, 2);
    a.insert(a.end(), {"--set", "eval.valid_iters=4"});
    return a;
  };
  const int port = free_port();
  auto env0 = rank_env(0, 2, port);
  env0.push_back("DEFOM_TEST_VALIDATION_DELAY_S=" + std::to_string(kDelayS));
  Child r0 = spawn(args(dir.str()), env0, dir.file("rank0.log"));
  Child r1 = spawn(args(dir.file("rank1")), rank_env(1, 2, port), dir.file("rank1.log"));
  ASSERT_GT(r0.pid, 0);
  ASSERT_GT(r1.pid, 0);
  const int c0 = wait_for(r0, kHangGuardS), c1 = wait_for(r1, 60);
  const std::string log0 = tu::slurp(dir.file("rank0.log"));
  ASSERT_EQ(c0, 0) << log0;
  ASSERT_EQ(c1, 0) << tu::slurp(dir.file("rank1.log"));

  const auto validations = read_validations(dir.file("runs/long/train.jsonl"));
  ASSERT_EQ(validations.size(), 1u) << log0;
  EXPECT_EQ(validations[0]["step"], 2);
  EXPECT_EQ(validations[0]["validation"]["images"], 8) << validations[0].dump();
  // Rank 0's share slept 4 * kDelayS s: longer than the timeout, by construction.
  EXPECT_GT(validations[0]["validation_s"].get<double>(), kDistTimeoutS) << validations[0].dump();
  std::cerr << "validation: " << validations[0]["validation_s"] << " s, timeout " << kDistTimeoutS
            << " s\n";
  // Training went on after it, and the run finished.
  const auto steps = read_jsonl(dir.file("runs/long/train.jsonl"));
  ASSERT_EQ(steps.size(), 3u) << log0;
  EXPECT_EQ(steps.back()["step"], 3);
  EXPECT_TRUE(fs::exists(dir.file("checkpoints/long/long.pth"))) << log0;
}
