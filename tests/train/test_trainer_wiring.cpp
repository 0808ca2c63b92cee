// The trainer's optimiser wiring, read back from what a real train::Trainer run writes: the rate of
// every step (train.jsonl) is OneCycleLR's over num_steps + 100 (REFERENCE.md, "Training recipe"),
// AdamW's decoupled weight decay shrinks the weights by lr_t * wd per step, and a resumed run
// continues the schedule where the checkpoint left it.
//
// train.jsonl numbers its records by the steps completed: the record of step s (1-based) carries
// the rate of optimizer step s - 1 (0-based), OneCycleSchedule::lr(s - 1).
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <sstream>

#include "synth/synth.h"
#include "io/checkpoint.h"
#include "synth_util.h"
#include "test_util.h"
#include "train/schedule.h"
#include "train/train_test_util.h"
#include "train/trainer.h"
#include "util/run_log.h"

using namespace defom;
namespace fs = std::filesystem;

namespace {

// The reference's pct_start, which the trainer does not expose: 1 % of num_steps + 100.
constexpr double kPctStart = 0.01;

// One intra-op thread while a test trains: the numbers these tests read do not depend on it, and
// on a busy 2-core host two OpenMP threads spin-waiting for each other made the runs ~10x slower
// (measured: 56 s instead of 5 s for the first test under a load of 3).
class OneThread {
 public:
  OneThread() : saved_(torch::get_num_threads()) { torch::set_num_threads(1); }
  ~OneThread() { torch::set_num_threads(saved_); }
  OneThread(const OneThread&) = delete;
  OneThread& operator=(const OneThread&) = delete;

 private:
  int saved_;
};

// defom_synth's Scene Flow layout with 4 training pairs, generated once per process.
const std::string& synth_root() {
  static const defom::testing::TempDir dir("trainer_wiring_synth");
  static const std::string root = [] {
    const auto o = defom::testing::small_synth(dir.file("Synthetic"), 4, 1);
    synth::generate_synthetic(o);
    return o.out;
  }();
  return root;
}

// tiny_train_config made smaller still (one 32-channel GRU, batch 1, 32x64 crops, 2 iterations):
// these tests look at the optimiser, not at what the model learns.
Config wiring_config(const std::string& dir, const std::string& name, int num_steps) {
  Config c = defom::testing::tiny_train_config(dir, name);
  c.model.hidden_dims = {32, 32, 32};
  c.model.n_gru_layers = 1;
  c.train.batch_size = 1;
  c.train.image_size = {32, 64};
  c.train.train_iters = 2;
  c.train.num_steps = num_steps;
  c.train.lr = 2e-4;
  c.data.roots["sceneflow"] = synth_root();
  return c;
}

train::TrainerOptions options(std::ostream& log, int64_t stop_after = -1, bool resume = false) {
  train::TrainerOptions o;
  o.log = &log;
  o.stop_after = stop_after;
  o.resume = resume;
  return o;
}

// (step, lr) of every training record of the run's train.jsonl, in file order.
std::vector<std::pair<int64_t, double>> logged_rates(const Config& cfg) {
  std::vector<std::pair<int64_t, double>> out;
  for (const auto& rec :
       util::read_jsonl((fs::path(cfg.train.log_dir) / cfg.train.name / "train.jsonl").string())) {
    if (rec.contains("lr"))
      out.emplace_back(rec.at("step").get<int64_t>(), rec.at("lr").get<double>());
  }
  return out;
}

// Expects each logged rate to be the schedule's rate of its step, to 1e-12 relative.
void expect_schedule_rates(const std::vector<std::pair<int64_t, double>>& rates,
                           const train::OneCycleSchedule& schedule) {
  for (const auto& [step, lr] : rates) {
    ASSERT_GE(step, 1);
    const double want = schedule.lr(step - 1);
    EXPECT_NEAR(lr, want, 1e-12 * want) << "train.jsonl record of step " << step;
  }
}

// Rewrites the step counter of a resume point (latest.pth), leaving the rest as it is.
void set_checkpoint_step(const std::string& path, int64_t step) {
  std::ifstream in(path, std::ios::binary);
  const std::vector<char> bytes((std::istreambuf_iterator<char>(in)), {});
  auto root = torch::pickle_load(bytes).toGenericDict();
  root.insert_or_assign("step", step);
  io::save_pickle(path, root);
}

}  // namespace

// Warm-up, peak and end of a run: num_steps 300 makes the schedule 400 steps long, so steps 0..2
// warm up from max_lr / 25, step 3 is the peak (pct_start * 400 - 1 = 3) and annealing follows.
// The run trains steps 0..4, then resumes from its latest.pth with the step counter moved to 296
// and trains the run's last four steps 296..299 (where OneCycle over num_steps alone would have
// reached max_lr / 25 / 1e4).
TEST(TrainerWiring, EveryStepsRateIsOneCycleOverNumStepsPlus100) {
  const defom::testing::TempDir tmp("trainer_wiring_rates");
  const OneThread one_thread;
  std::ostringstream log;
  const auto cfg = wiring_config(tmp.str(), "rates", 300);
  const train::OneCycleSchedule schedule(cfg.train.lr, cfg.train.num_steps + 100, kPctStart);
  {
    train::Trainer t(cfg, options(log, /*stop_after=*/5));
    ASSERT_EQ(t.run(), 5) << log.str();
  }
  set_checkpoint_step(tmp.file("checkpoints/rates/latest.pth"), 296);
  {
    train::Trainer t(cfg, options(log, -1, /*resume=*/true));
    ASSERT_EQ(t.step(), 296);
    ASSERT_EQ(t.run(), 300) << log.str();
  }
  const auto rates = logged_rates(cfg);
  const std::vector<int64_t> want_steps = {1, 2, 3, 4, 5, 297, 298, 299, 300};
  ASSERT_EQ(rates.size(), want_steps.size()) << log.str();
  for (size_t i = 0; i < rates.size(); ++i) EXPECT_EQ(rates[i].first, want_steps[i]) << i;
  expect_schedule_rates(rates, schedule);
  // The phases the run covers, as numbers: the warm-up starts at max_lr / 25 and rises, the peak
  // is max_lr, then the rate falls to the last step's, far above OneCycle's final max_lr / 25e4.
  const double max_lr = cfg.train.lr;
  EXPECT_NEAR(rates[0].second, max_lr / 25, 1e-12 * max_lr);
  EXPECT_LT(rates[0].second, rates[1].second);
  EXPECT_LT(rates[1].second, rates[2].second);
  EXPECT_LT(rates[2].second, rates[3].second);
  EXPECT_NEAR(rates[3].second, max_lr, 1e-12 * max_lr);
  EXPECT_LT(rates[4].second, rates[3].second);
  for (size_t i = 6; i < rates.size(); ++i) EXPECT_LT(rates[i].second, rates[i - 1].second);
  EXPECT_GT(rates.back().second, 0.2 * max_lr);
}

// Weight decay as the only force: a gradient hook zeroes every gradient, so AdamW's update is
// 0 / (0 + eps) = 0 and its decoupled decay p *= 1 - lr_t * wd alone moves the weights. Every
// step's checkpoint against the previous one (initial.pth before step 0), for every trainable
// parameter, to 1e-6 relative (float32 rounding; measured: at most 9e-8 a step, 3e-7 over the
// four). A large lr * wd (up to 0.05 a step) makes the decay visible in float32.
TEST(TrainerWiring, WeightDecayAloneShrinksTheWeightsByLrTimesWdPerStep) {
  const defom::testing::TempDir tmp("trainer_wiring_wd");
  const OneThread one_thread;
  std::ostringstream log;
  auto cfg = wiring_config(tmp.str(), "wd", 4);
  cfg.train.lr = 0.1;
  cfg.train.wdecay = 0.5;
  cfg.train.save_ckpt_freq = 1;
  const train::OneCycleSchedule schedule(cfg.train.lr, cfg.train.num_steps + 100, kPctStart);
  auto o = options(log);
  int hook_calls = 0;
  o.after_backward = [&hook_calls](const std::vector<torch::Tensor>& params) {
    ++hook_calls;
    torch::NoGradGuard ng;
    for (const auto& p : params) {
      if (p.grad().defined())
        p.grad().zero_();
      else
        p.mutable_grad() = torch::zeros_like(p);
    }
  };
  std::vector<std::string> trainable;
  {
    train::Trainer t(cfg, o);
    for (const auto& [name, p] : t.model()->unique_named_parameters(/*trainable_only=*/true))
      trainable.push_back(name);
    ASSERT_EQ(t.run(), 4) << log.str();
  }
  EXPECT_EQ(hook_calls, 4);
  ASSERT_FALSE(trainable.empty());
  auto load = [&](const std::string& file) {
    std::map<std::string, torch::Tensor> m;
    for (auto& [k, v] : io::load_state_dict(tmp.file("checkpoints/wd/" + file)))
      m[k] = v.to(torch::kFloat64);
    return m;
  };
  // Largest |after - before * factor| / |before * factor| over the trainable parameters.
  auto worst = [&](const std::map<std::string, torch::Tensor>& before,
                   const std::map<std::string, torch::Tensor>& after, double factor) {
    double w = 0;
    for (const auto& name : trainable) {
      EXPECT_TRUE(before.count(name) && after.count(name)) << name;
      if (!before.count(name) || !after.count(name)) continue;
      const auto want = before.at(name) * factor;
      const auto err = (after.at(name) - want).abs() / want.abs().clamp_min(1e-30);
      w = std::max(w, err.max().item<double>());
    }
    return w;
  };
  const auto initial = load("initial.pth");
  auto before = initial;
  double product = 1;
  for (int64_t t = 0; t < cfg.train.num_steps; ++t) {
    const auto after = load(std::to_string(t + 1) + "_wd.pth");
    const double factor = 1 - schedule.lr(t) * cfg.train.wdecay;
    product *= factor;
    EXPECT_LE(worst(before, after, factor), 1e-6) << "step " << t << ", factor " << factor;
    before = after;
  }
  // The whole run: the product of the factors (0.998 * 0.95^3 here), 1e-6 relative per step.
  EXPECT_LE(worst(initial, load("wd.pth"), product), 1e-6 * cfg.train.num_steps);
  EXPECT_LT(product, 0.9);
}

// A run stopped after N = 2 steps (latest.pth) and resumed to M = 6 logs the rates of an
// uninterrupted run: the schedule is indexed by the step the checkpoint holds, not restarted at 0.
// Steps 2..5 cross the end of the warm-up (num_steps 300: the peak is step 3).
TEST(TrainerWiring, ResumeContinuesTheSchedule) {
  const defom::testing::TempDir tmp("trainer_wiring_resume");
  const OneThread one_thread;
  std::ostringstream log;
  constexpr int64_t kN = 2, kM = 6;
  const auto straight = wiring_config(tmp.str(), "straight", 300);
  const auto resumed = wiring_config(tmp.str(), "resumed", 300);
  {
    train::Trainer t(straight, options(log, kM));
    ASSERT_EQ(t.run(), kM) << log.str();
  }
  {
    train::Trainer t(resumed, options(log, kN));
    ASSERT_EQ(t.run(), kN) << log.str();
  }
  ASSERT_EQ(logged_rates(resumed).size(), static_cast<size_t>(kN));
  {
    train::Trainer t(resumed, options(log, kM, /*resume=*/true));
    EXPECT_EQ(t.step(), kN);  // the first step the resumed run trains is step N
    ASSERT_EQ(t.run(), kM) << log.str();
  }
  const auto a = logged_rates(straight), b = logged_rates(resumed);
  ASSERT_EQ(a.size(), static_cast<size_t>(kM));
  ASSERT_EQ(b.size(), static_cast<size_t>(kM));
  // The resumed run's records continue the first run's: steps N + 1..M after 1..N (1-based).
  for (int64_t i = 0; i < kM; ++i) {
    EXPECT_EQ(a[i].first, i + 1);
    EXPECT_EQ(b[i].first, i + 1);
    EXPECT_NEAR(b[i].second, a[i].second, 1e-12 * a[i].second) << "step " << i + 1;
  }
  const train::OneCycleSchedule schedule(straight.train.lr, straight.train.num_steps + 100,
                                         kPctStart);
  expect_schedule_rates(b, schedule);
  // The resumed steps are not the schedule's first ones: a restarted schedule would show here.
  EXPECT_GT(b[kN].second, 2 * schedule.lr(0));
}
