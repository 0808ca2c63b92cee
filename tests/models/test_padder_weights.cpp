// InputPadder against the reference's vectors; checkpoint load/save through the model.
#include <gtest/gtest.h>

#include <filesystem>
#include <functional>
#include <limits>

#include "golden.h"
#include "models/fill.h"
#include "models/padder.h"
#include "models/weights.h"
#include "test_util.h"

using namespace defom;
using namespace defom::models;

TEST(InputPadder, MatchesReferenceVectors) {
  DEFOM_REQUIRE_GOLDEN();
  for (const auto& c : defom::testing::golden_json("numbers.json").at("input_padder")) {
    InputPadder p(c.at("h"), c.at("w"), c.at("divis_by"));
    const auto expect = c.at("pad_left_right_top_bottom").get<std::vector<int64_t>>();
    EXPECT_EQ(std::vector<int64_t>(p.padding().begin(), p.padding().end()), expect)
        << c.at("h") << "x" << c.at("w");
    auto x = torch::rand({1, 3, c.at("h").get<int64_t>(), c.at("w").get<int64_t>()});
    auto padded = p.pad(x);
    EXPECT_EQ(padded.size(2) % 32, 0);
    EXPECT_EQ(padded.size(3) % 32, 0);
    EXPECT_TRUE(torch::equal(p.unpad(padded), x));
  }
}

namespace {
ModelConfig baseline() {
  ModelConfig c;
  c.use_defom_context = c.use_defom_feature = c.depth_init = c.scale_update = false;
  return c;
}
std::string temp_file(const std::string& name) {
  static const defom::testing::TempDir dir("weights");
  return dir.file(name);
}
}  // namespace

TEST(Weights, SaveThenLoadRestoresEveryTensor) {
  DEFOMStereo a(baseline()), b(baseline());
  fill_deterministic(*a);
  const auto path = temp_file("a.pth");
  save_checkpoint(a, path);
  auto report = load_checkpoint(b, path, /*strict=*/true);
  EXPECT_TRUE(report.missing.empty());
  EXPECT_TRUE(report.unexpected.empty());
  auto sa = state_dict(*a), sb = state_dict(*b);
  ASSERT_EQ(sa.size(), sb.size());
  for (size_t i = 0; i < sa.size(); ++i)
    EXPECT_TRUE(torch::equal(sa[i].second, sb[i].second)) << sa[i].first;
  std::filesystem::remove(path);
}

TEST(Weights, StrictLoadNamesMissingUnexpectedAndShapes) {
  DEFOMStereo model(baseline());
  auto sd = state_dict(*model);
  io::StateDict partial(sd.begin() + 1, sd.end());
  partial.emplace_back("not.a.key", torch::zeros({1}));
  try {
    load_state_dict(*model, partial, true, "ckpt.pth");
    FAIL() << "expected an error";
  } catch (const io::CheckpointError& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find("ckpt.pth"), std::string::npos) << msg;
    EXPECT_NE(msg.find("missing 1 key"), std::string::npos) << msg;
    EXPECT_NE(msg.find(sd[0].first), std::string::npos) << msg;
    EXPECT_NE(msg.find("not.a.key"), std::string::npos) << msg;
  }
  // Non-strict tolerates both but reports them.
  auto report = load_state_dict(*model, partial, false, "ckpt.pth");
  EXPECT_EQ(report.missing.size(), 1u);
  EXPECT_EQ(report.unexpected.size(), 1u);
  // A wrong shape is an error even when not strict, naming both shapes.
  auto wrong = sd;
  wrong[0].second = torch::zeros({7, 7});
  try {
    load_state_dict(*model, wrong, false, "ckpt.pth");
    FAIL() << "expected an error";
  } catch (const io::CheckpointError& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find("[7, 7]"), std::string::npos) << msg;
    EXPECT_NE(msg.find(sd[0].first), std::string::npos) << msg;
  }
}

TEST(Weights, NonFiniteValuesAreRefused) {
  DEFOMStereo model(baseline());
  auto sd = state_dict(*model);
  for (auto& [k, v] : sd) v = v.clone();
  sd[0].second.view(-1)[0] = std::numeric_limits<float>::quiet_NaN();
  EXPECT_THROW(load_state_dict(*model, sd, true, "nan.pth"), io::CheckpointError);
}

TEST(Weights, Dav2IntoBaselineIsRefused) {
  // An existing, readable file: the refusal must come from the variant, not from the file.
  DEFOMStereo model(baseline());
  const auto path = temp_file("dav2_into_baseline.pth");
  save_checkpoint(model, path);
  try {
    load_dav2_checkpoint(model, path);
    FAIL() << "expected an error";
  } catch (const io::CheckpointError& e) {
    const std::string msg = e.what();
    EXPECT_EQ(msg.rfind(path + ": ", 0), 0u) << msg;
    EXPECT_NE(msg.find("uses no Depth Anything V2"), std::string::npos) << msg;
  }
  std::filesystem::remove(path);
}

namespace {
// Deep copies of every tensor of `module`, in state-dict order.
io::StateDict snapshot(const torch::nn::Module& module) {
  io::StateDict out;
  for (const auto& [k, v] : state_dict(module)) out.emplace_back(k, v.detach().clone());
  return out;
}

// Every tensor of `module` equals the snapshot.
void expect_unchanged(const torch::nn::Module& module, const io::StateDict& before) {
  const auto now = state_dict(module);
  ASSERT_EQ(now.size(), before.size());
  size_t changed = 0;
  for (size_t i = 0; i < now.size(); ++i) {
    if (!torch::equal(now[i].second, before[i].second)) {
      if (++changed <= 3) ADD_FAILURE() << now[i].first << " changed by a refused load";
    }
  }
  EXPECT_EQ(changed, 0u);
}

// Index of the last floating-point tensor of `sd` (late in the order: a loader that copies as it
// checks has copied everything before it).
size_t last_floating(const io::StateDict& sd) {
  for (size_t i = sd.size(); i-- > 0;)
    if (sd[i].second.is_floating_point()) return i;
  return 0;
}
}  // namespace

// A checkpoint load is all or nothing: one bad tensor late in the order (NaN, a wrong shape, a
// wrong element type) is refused before any tensor is copied.
TEST(Weights, RefusedLoadLeavesEveryTensorAsItWas) {
  DEFOMStereo source(baseline()), target(baseline());  // two different random inits
  const auto before = snapshot(*target);
  const auto good = snapshot(*source);
  const size_t late = last_floating(good);
  ASSERT_GT(late, good.size() / 2);
  struct Case {
    const char* what;
    std::function<void(io::StateDict&)> spoil;
    const char* message;
  };
  const std::vector<Case> cases = {
      {"NaN",
       [&](io::StateDict& sd) {
         sd[late].second.view(-1)[0] = std::numeric_limits<float>::quiet_NaN();
       },
       "NaN or infinity"},
      {"shape",
       [&](io::StateDict& sd) { sd[late].second = torch::zeros({sd[late].second.numel() + 1}); },
       "wrong shape"},
      {"dtype", [&](io::StateDict& sd) { sd[late].second = sd[late].second.to(torch::kInt32); },
       "wrong element type"},
  };
  for (const auto& c : cases) {
    SCOPED_TRACE(c.what);
    auto sd = snapshot(*source);
    c.spoil(sd);
    const auto path = temp_file(std::string("spoilt_") + c.what + ".pth");
    io::save_state_dict(path, sd);
    for (bool strict : {true, false}) {
      try {
        load_checkpoint(target, path, strict);
        ADD_FAILURE() << "expected an error";
      } catch (const io::CheckpointError& e) {
        const std::string msg = e.what();
        EXPECT_NE(msg.find(c.message), std::string::npos) << msg;
        EXPECT_NE(msg.find(good[late].first), std::string::npos) << msg;
      }
      expect_unchanged(*target, before);
    }
    std::filesystem::remove(path);
  }
  // The unspoilt file loads (the cases above fail for their own reason).
  const auto path = temp_file("unspoilt.pth");
  io::save_state_dict(path, good);
  load_checkpoint(target, path, true);
  expect_unchanged(*target, good);
  std::filesystem::remove(path);
}

// The same for Depth Anything V2 weights: a file with all of DINOv2 and depth_head plus one key
// that does not belong is refused without loading the rest.
TEST(Weights, RefusedDav2LoadLeavesEveryTensorAsItWas) {
  ModelConfig c;                     // the full model (DAv2 with depth_head)
  DEFOMStereo source(c), target(c);  // two different random inits
  io::StateDict dav2;
  for (const auto& [k, v] : state_dict(*source->defomencoder->depth_anything)) {
    if (k.rfind("depth_feat.", 0) != 0) dav2.emplace_back(k, v.detach().clone());
  }
  ASSERT_FALSE(dav2.empty());
  const auto before = snapshot(*target);
  auto spoilt = dav2;
  spoilt.emplace_back("not_dav2.weight", torch::zeros({1}));
  const auto path = temp_file("dav2_spoilt.pth");
  io::save_state_dict(path, spoilt);
  try {
    load_dav2_checkpoint(target, path);
    FAIL() << "expected an error";
  } catch (const io::CheckpointError& e) {
    EXPECT_NE(std::string(e.what()).find("not_dav2.weight"), std::string::npos) << e.what();
  }
  expect_unchanged(*target, before);
  // A file short of one DINOv2 key is refused naming it (only depth_feat, DEFOM's own head, may
  // be absent).
  auto incomplete = dav2;
  const std::string dropped = incomplete.front().first;
  incomplete.erase(incomplete.begin());
  io::save_state_dict(path, incomplete);
  try {
    load_dav2_checkpoint(target, path);
    FAIL() << "expected an error";
  } catch (const io::CheckpointError& e) {
    EXPECT_NE(std::string(e.what()).find("lacks key(s):\n    " + dropped), std::string::npos)
        << e.what();
  }
  expect_unchanged(*target, before);
  // Without the extra key it loads: the DAv2 tensors now differ from `before`.
  io::save_state_dict(path, dav2);
  const auto report = load_dav2_checkpoint(target, path);
  EXPECT_EQ(report.loaded, dav2.size());
  std::filesystem::remove(path);
}

// forward on a size the encoders cannot take is an error naming the size and the requirement,
// not a silently misaligned initial disparity; InputPadder's output is always accepted.
TEST(Forward, SizeNotAMultipleOf16IsAClearError) {
  torch::NoGradGuard ng;
  for (const bool full : {false, true}) {
    SCOPED_TRACE(full ? "full model" : "baseline");
    DEFOMStereo model(full ? ModelConfig{} : baseline());
    model->eval();
    ASSERT_EQ(input_size_multiple(model->cfg.n_downsample), 16);
    for (const auto& [h, w] : std::vector<std::pair<int64_t, int64_t>>{{64, 72}, {66, 96}}) {
      const auto x = torch::full({1, 3, h, w}, 100.0f);
      try {
        model->forward(x, x, 1, 0, true);
        ADD_FAILURE() << h << "x" << w << ": expected an error";
      } catch (const std::invalid_argument& e) {
        const std::string msg = e.what();
        EXPECT_NE(msg.find(std::to_string(h) + "x" + std::to_string(w)), std::string::npos) << msg;
        EXPECT_NE(msg.find("multiple of 16"), std::string::npos) << msg;
        EXPECT_NE(msg.find("InputPadder"), std::string::npos) << msg;
      }
    }
  }
  // A multiple of 16 that is not one of 32 runs, and so does what InputPadder makes of 66x72.
  DEFOMStereo model(baseline());
  model->eval();
  auto out = model->forward(torch::full({1, 3, 48, 80}, 100.0f), torch::full({1, 3, 48, 80}, 90.0f),
                            1, 0, true);
  ASSERT_EQ(out.size(), 1u);
  EXPECT_EQ(out[0].sizes(), (std::vector<int64_t>{1, 1, 48, 80}));
  InputPadder padder(66, 72, 32);
  const auto padded = padder.pad(torch::full({1, 3, 66, 72}, 100.0f));
  out = model->forward(padded, padded, 1, 0, true);
  EXPECT_EQ(padder.unpad(out[0]).sizes(), (std::vector<int64_t>{1, 1, 66, 72}));
  // A malformed pair is an error too.
  EXPECT_THROW(
      model->forward(torch::zeros({1, 3, 48, 80}), torch::zeros({1, 3, 48, 64}), 1, 0, true),
      std::invalid_argument);
}
