// The trainer end to end on a small in-memory dataset: checkpoints and logs are written, a run
// stopped after step k and resumed reaches the same weights as an uninterrupted run, an
// existing run is never overwritten, and a non-finite loss stops training naming the samples.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <iterator>

#include "data/dataset.h"
#include "io/checkpoint.h"
#include "models/weights.h"
#include "test_util.h"
#include "train/train_test_util.h"
#include "train/trainer.h"
#include "util/run_log.h"

using namespace defom;
namespace fs = std::filesystem;

namespace {

// Random-texture pairs with a constant disparity per sample (exact ground truth).
class ShiftDataset : public data::StereoDataset {
 public:
  ShiftDataset(int n, int h, int w, bool poison = false) : h_(h), w_(w), poison_(poison) {
    for (int i = 0; i < n; ++i) {
      data::SampleFiles f;
      f.left = "mem/" + std::to_string(i) + "_left.png";
      f.right = "mem/" + std::to_string(i) + "_right.png";
      files_.push_back(f);
    }
  }
  std::string name() const override { return "shift"; }
  bool sparse() const override { return false; }
  const std::vector<data::SampleFiles>& samples() const override { return files_; }
  data::StereoSample load(size_t i) const override {
    cv::RNG rng(1000 + i);  // cv::randu would use OpenCV's global RNG state
    const int d = 2 + static_cast<int>(i % 5);
    cv::Mat tex(h_, w_ + d, CV_32FC3);
    rng.fill(tex, cv::RNG::UNIFORM, 0, 255);
    data::StereoSample s;
    s.left = tex(cv::Rect(d, 0, w_, h_)).clone();
    s.right = tex(cv::Rect(0, 0, w_, h_)).clone();
    s.disp = cv::Mat(h_, w_, CV_32FC1, cv::Scalar(poison_ ? std::nanf("") : static_cast<float>(d)));
    s.valid = cv::Mat(h_, w_, CV_32FC1, cv::Scalar(1.0f));
    s.files = files_[i];
    return s;
  }

 private:
  int h_, w_;
  bool poison_;
  std::vector<data::SampleFiles> files_;
};

Config tiny_config(const std::string& dir, const std::string& name) {
  Config c = defom::testing::tiny_train_config(dir, name);
  c.train.num_steps = 4;
  c.train.save_latest_ckpt_freq = 2;
  c.train.save_ckpt_freq = 2;
  c.train.val_freq = 1000;
  return c;
}

train::TrainerOptions options(std::shared_ptr<const data::StereoDataset> ds, std::ostream* log) {
  train::TrainerOptions o;
  o.dataset = std::move(ds);
  o.log = log;
  return o;
}

// A finished two-step run "run" in `dir` (checkpoints/run/latest.pth and the final run.pth).
Config finished_two_step_run(const std::string& dir,
                             const std::shared_ptr<const data::StereoDataset>& ds,
                             std::ostream& log) {
  auto cfg = tiny_config(dir, "run");
  cfg.train.num_steps = 2;
  train::Trainer(cfg, options(ds, &log)).run();
  return cfg;
}

}  // namespace

// The variants the resume test runs: the baseline (no DAv2), and the full ViT-S model at a tiny
// crop with the DINOv2 ViT's drop path active (rate 0.2, drawn from the CPU generator that the
// checkpoint saves) and a scale update, which users train.
Config resume_config(const std::string& dir, const std::string& name, bool full) {
  auto c = tiny_config(dir, name);
  if (full) {
    c.model = ModelConfig();  // DEFOM-Stereo ViT-S, random DINOv2 weights
    c.model.drop_path_rate = 0.2;
    c.train.scale_iters = 1;
    c.eval.scale_iters = 1;
  }
  return c;
}

// Sum of squared differences of two state dicts' floating-point tensors; non-floating ones must
// be equal.
double squared_difference(const std::vector<std::pair<std::string, torch::Tensor>>& a,
                          const std::vector<std::pair<std::string, torch::Tensor>>& b) {
  EXPECT_EQ(a.size(), b.size());
  double d2 = 0;
  for (size_t i = 0; i < a.size() && i < b.size(); ++i) {
    EXPECT_EQ(a[i].first, b[i].first);
    if (a[i].second.is_floating_point())
      d2 += (a[i].second - b[i].second).to(torch::kFloat64).pow(2).sum().item<double>();
  }
  return d2;
}

class TrainerResume : public ::testing::TestWithParam<bool> {};

TEST_P(TrainerResume, ReachesTheSameWeightsAsAnUninterruptedRun) {
  const bool full = GetParam();
  const defom::testing::TempDir tmp("trainer_" + std::string(full ? "resume_full" : "resume"));
  const auto dir = tmp.str();
  auto ds = std::make_shared<ShiftDataset>(6, 80, 112);
  std::ostringstream log;
  torch::set_num_threads(1);  // bitwise-reproducible CPU kernels
  {
    train::Trainer t(resume_config(dir, "straight", full), options(ds, &log));
    EXPECT_EQ(t.run(), 4);
  }
  {
    auto o = options(ds, &log);
    o.stop_after = 2;
    train::Trainer t(resume_config(dir, "resumed", full), o);
    EXPECT_EQ(t.run(), 2);
  }
  {
    auto o = options(ds, &log);
    o.resume = true;
    train::Trainer t(resume_config(dir, "resumed", full), o);
    EXPECT_EQ(t.step(), 2);
    EXPECT_EQ(t.run(), 4);
  }
  torch::set_num_threads(2);
  auto a = io::load_state_dict(dir + "/checkpoints/straight/straight.pth");
  auto b = io::load_state_dict(dir + "/checkpoints/resumed/resumed.pth");
  auto init = io::load_state_dict(dir + "/checkpoints/straight/initial.pth");
  ASSERT_EQ(a.size(), b.size());
  int differing = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    ASSERT_EQ(a[i].first, b[i].first);
    if (!torch::equal(a[i].second, b[i].second)) ++differing;
  }
  EXPECT_EQ(differing, 0) << log.str();
  // The runs trained: the weights moved away from the initial ones (by ~lr per element).
  EXPECT_GT(squared_difference(a, init), 1e-6);
  if (full) {
    // The full model's drop path draws from the generator: a resume that did not restore it
    // trains other weights. Two runs from different seeds tell the test can see that.
    auto other = resume_config(dir, "reseeded", true);
    other.train.seed = 4321;
    torch::set_num_threads(1);
    train::Trainer(other, options(ds, &log)).run();
    torch::set_num_threads(2);
    EXPECT_GT(squared_difference(a, io::load_state_dict(dir + "/checkpoints/reseeded/"
                                                              "reseeded.pth")),
              0.0);
  }
  // The files a run promises.
  for (const char* f : {"config.yaml", "initial.pth", "latest.pth", "2_straight.pth",
                        "4_straight.pth", "straight.pth"}) {
    EXPECT_TRUE(fs::exists(dir + "/checkpoints/straight/" + f)) << f;
  }
  auto records = util::read_jsonl(dir + "/runs/straight/train.jsonl");
  ASSERT_EQ(records.size(), 4u);
  EXPECT_EQ(records.back().at("step"), 4);
  EXPECT_TRUE(records.back().contains("loss"));
  bool has_events = false;
  for (const auto& e : fs::directory_iterator(dir + "/runs/straight")) {
    has_events |= e.path().filename().string().rfind("events.out.tfevents.", 0) == 0;
  }
  EXPECT_TRUE(has_events);
  // No temporary files are left behind.
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    EXPECT_EQ(e.path().filename().string().find(".tmp."), std::string::npos) << e.path();
  }
}

INSTANTIATE_TEST_SUITE_P(Variants, TrainerResume, ::testing::Values(false, true),
                         [](const ::testing::TestParamInfo<bool>& i) {
                           return i.param ? "FullViTSWithDropPath" : "Baseline";
                         });

// The BatchNorm modes (train.bn_mode) on the context encoder's BatchNorm layers, read from the
// checkpoints: num_batches_tracked counts the training-mode forwards, running statistics move
// only then, and validation (eval mode) leaves them alone and restores the mode.
struct BnRun {
  int64_t tracked_at_2 = 0, tracked_at_4 = 0;
  double moved_by_2 = 0, moved_2_to_4 = 0;  // squared change of the running statistics
};

BnRun train_bn_mode(BnMode mode, bool validate) {
  const defom::testing::TempDir tmp("trainer_bn_" + to_string(mode) + (validate ? "_val" : ""));
  const auto dir = tmp.str();
  auto ds = std::make_shared<ShiftDataset>(6, 80, 112);
  std::ostringstream log;
  auto cfg = tiny_config(dir, "bn");
  cfg.train.bn_mode = mode;
  cfg.train.val_freq = 2;
  auto o = options(ds, &log);
  if (validate) o.validation = std::make_shared<ShiftDataset>(1, 64, 96);
  train::Trainer t(cfg, o);
  EXPECT_EQ(t.run(), 4) << log.str();
  int validations = 0;
  for (const auto& rec : util::read_jsonl(dir + "/runs/bn/train.jsonl"))
    validations += rec.contains("validation");
  EXPECT_EQ(validations, validate ? 2 : 0);
  auto stats = [&](const std::string& file) {
    std::vector<std::pair<std::string, torch::Tensor>> out;
    int64_t tracked = -1;
    for (auto& [k, v] : io::load_state_dict(dir + "/checkpoints/bn/" + file)) {
      if (k.rfind("cnet.", 0) != 0) continue;
      if (k.find("running_") != std::string::npos) out.emplace_back(k, v);
      if (k == "cnet.norm1.num_batches_tracked") tracked = v.item<int64_t>();
    }
    return std::make_pair(out, tracked);
  };
  const auto s0 = stats("initial.pth"), s2 = stats("2_bn.pth"), s4 = stats("bn.pth");
  EXPECT_FALSE(s0.first.empty());
  EXPECT_EQ(s0.second, 0);
  BnRun r;
  r.tracked_at_2 = s2.second;
  r.tracked_at_4 = s4.second;
  r.moved_by_2 = squared_difference(s2.first, s0.first);
  r.moved_2_to_4 = squared_difference(s4.first, s2.first);
  return r;
}

TEST(TrainerBatchNorm, TrainsFrozenOrUntilTheFirstValidation) {
  // train: every step's forward updates the statistics, validation does not and leaves
  // BatchNorm training (the validation set is evaluated at steps 2 and 4).
  const BnRun tr = train_bn_mode(BnMode::train, /*validate=*/true);
  EXPECT_EQ(tr.tracked_at_2, 2);
  EXPECT_EQ(tr.tracked_at_4, 4);
  EXPECT_GT(tr.moved_by_2, 0.0);
  EXPECT_GT(tr.moved_2_to_4, 0.0);
  // frozen: eval mode from step 0, the statistics are the initial ones.
  const BnRun fr = train_bn_mode(BnMode::frozen, /*validate=*/false);
  EXPECT_EQ(fr.tracked_at_4, 0);
  EXPECT_EQ(fr.moved_by_2, 0.0);
  EXPECT_EQ(fr.moved_2_to_4, 0.0);
  // until_validation (the reference's single-process run): trains for steps 1..val_freq, frozen
  // after, with or without a validation set.
  for (bool validate : {false, true}) {
    const BnRun uv = train_bn_mode(BnMode::until_validation, validate);
    EXPECT_EQ(uv.tracked_at_2, 2) << validate;
    EXPECT_EQ(uv.tracked_at_4, 2) << validate;
    EXPECT_GT(uv.moved_by_2, 0.0) << validate;
    EXPECT_EQ(uv.moved_2_to_4, 0.0) << validate;
  }
}

TEST(Trainer, AnExistingRunIsNotOverwritten) {
  const defom::testing::TempDir tmp("trainer_exists");
  const auto dir = tmp.str();
  auto ds = std::make_shared<ShiftDataset>(4, 80, 112);
  std::ostringstream log;
  const auto cfg = finished_two_step_run(dir, ds, log);
  try {
    train::Trainer t(cfg, options(ds, &log));
    FAIL() << "expected an error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("--resume"), std::string::npos) << e.what();
  }
}

// A resume point whose optimizer state does not fit is refused as a whole: the weights, the
// optimizer and the step stay as they were (the weights used to be copied before the optimizer
// state was checked).
TEST(Trainer, ARefusedResumePointChangesNothing) {
  const defom::testing::TempDir tmp("trainer_refused_resume");
  const auto dir = tmp.str();
  auto ds = std::make_shared<ShiftDataset>(4, 80, 112);
  std::ostringstream log;
  auto cfg = finished_two_step_run(dir, ds, log);
  const std::string good = dir + "/checkpoints/run/latest.pth";

  // The same file with the last parameter's exp_avg one element short.
  std::ifstream in(good, std::ios::binary);
  const std::vector<char> bytes((std::istreambuf_iterator<char>(in)), {});
  auto root = torch::pickle_load(bytes).toGenericDict();
  auto state = root.at("optimizer").toGenericDict().at("state").toGenericDict();
  ASSERT_GT(state.size(), 1u);
  int64_t last = -1;
  for (const auto& e : state) last = std::max(last, e.key().toInt());
  auto entry = state.at(last).toGenericDict();
  const auto m = entry.at("exp_avg").toTensor().flatten();
  entry.insert_or_assign("exp_avg", m.slice(0, 0, m.numel() - 1).clone());
  const std::string bad = dir + "/bad.pth";
  io::save_pickle(bad, root);

  auto fresh = cfg;
  fresh.train.name = "fresh";
  train::Trainer t(fresh, options(ds, &log));
  io::StateDict before;  // copies: state_dict shares the model's storage
  for (const auto& [k, v] : models::state_dict(*t.model())) before.emplace_back(k, v.clone());
  try {
    t.load_state(bad);
    FAIL() << "expected a CheckpointError";
  } catch (const io::CheckpointError& e) {
    EXPECT_NE(std::string(e.what()).find("has the wrong shape"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find(bad), std::string::npos) << e.what();
  }
  EXPECT_EQ(t.step(), 0);
  EXPECT_EQ(squared_difference(before, models::state_dict(*t.model())), 0.0);
  // The intact file loads: the weights and the step change.
  t.load_state(good);
  EXPECT_EQ(t.step(), 2);
  EXPECT_GT(squared_difference(before, models::state_dict(*t.model())), 0.0);
}

TEST(Trainer, NonFiniteLossStopsWithStepAndFiles) {
  const defom::testing::TempDir tmp("trainer_nan");
  const auto dir = tmp.str();
  auto ds = std::make_shared<ShiftDataset>(4, 80, 112, /*poison=*/true);
  std::ostringstream log;
  auto cfg = tiny_config(dir, "nan");
  train::Trainer t(cfg, options(ds, &log));
  try {
    t.run();
    FAIL() << "expected a TrainingError";
  } catch (const train::TrainingError& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find("step 0"), std::string::npos) << msg;
    EXPECT_NE(msg.find("mem/"), std::string::npos) << msg;
  }
}

// Every Table-3 variant trains: its config file, overridden to a tiny crop and one step.
// (full_vitl is left out for time: one ViT-L step takes minutes on 2 cores; its construction
// and parameter count are tested in tests/models/test_param_counts.cpp.)
class AblationTrains : public ::testing::TestWithParam<std::string> {};

TEST_P(AblationTrains, OneStepOnATinyCrop) {
  const defom::testing::TempDir tmp("trainer_ablation_" + GetParam());
  const auto dir = tmp.str();
  const std::string file =
      std::string(DEFOM_SOURCE_DIR) + "/configs/ablation/" + GetParam() + ".yaml";
  auto cfg = load_config(
      {file}, {"model.dav2_checkpoint=''", "train.num_steps=1", "train.batch_size=1",
               "train.image_size=[64,96]", "train.num_workers=0",
               "train.checkpoint_dir=" + dir + "/checkpoints", "train.log_dir=" + dir + "/runs"});
  cfg.train.train_iters = 2;
  if (cfg.train.scale_iters > 0) {
    cfg.train.scale_iters = 1;  // one scale update, one delta update
    cfg.eval.scale_iters = 1;
  }
  auto ds = std::make_shared<ShiftDataset>(2, 80, 112);
  std::ostringstream log;
  train::Trainer t(cfg, options(ds, &log));
  EXPECT_EQ(t.run(), 1) << log.str();
  EXPECT_TRUE(fs::exists(t.final_path()));
}

INSTANTIATE_TEST_SUITE_P(Table3, AblationTrains,
                         ::testing::Values("baseline", "cfe", "cce_cfe", "di", "di_su",
                                           "full_vits"));
