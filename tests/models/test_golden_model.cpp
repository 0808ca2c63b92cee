// Parity with the reference: the deterministic fill, the correlation block, convex upsampling
// and the whole DEFOM-Stereo forward against tensors recorded from the authors' code.
#include <gtest/gtest.h>

#include "golden.h"
#include "models/corr.h"
#include "models/defom_stereo.h"
#include "models/fill.h"
#include "models/kernels/winograd_conv.h"
#include "precision_test_util.h"

using namespace defom;
using namespace defom::models;
using defom::testing::golden_json;
using defom::testing::golden_tensors;
using defom::testing::max_abs_error;
using defom::testing::rel_error;

namespace {

ModelConfig model_config_from_json(const nlohmann::ordered_json& j) {
  ModelConfig c;
  c.dinov2_encoder = j.at("dinov2_encoder");
  c.idepth_scale = j.at("idepth_scale");
  c.hidden_dims = j.at("hidden_dims").get<std::vector<int>>();
  c.corr_levels = j.at("corr_levels");
  c.corr_radius = j.at("corr_radius");
  c.scale_list = j.at("scale_list").get<std::vector<double>>();
  c.scale_corr_radius = j.at("scale_corr_radius");
  c.n_downsample = j.at("n_downsample");
  c.context_norm = j.at("context_norm");
  c.n_gru_layers = j.at("n_gru_layers");
  return c;
}

DEFOMStereo filled_model(const ModelConfig& cfg) {
  DEFOMStereo model(cfg);
  fill_deterministic(*model);
  model->eval();
  return model;
}

}  // namespace

TEST(Fill, StateDictKeysAndShapesMatchReference) {
  DEFOM_REQUIRE_GOLDEN();
  auto j = golden_json("fill_check.json");
  DEFOMStereo model{ModelConfig{}};
  std::vector<std::pair<std::string, std::vector<int64_t>>> ours;
  // Reference order: per module, parameters then buffers, then children. Compare as sets
  // with shapes, and report every difference.
  std::map<std::string, std::vector<int64_t>> mine;
  for (auto& p : model->named_parameters()) mine[p.key()] = p.value().sizes().vec();
  for (auto& b : model->named_buffers()) mine[b.key()] = b.value().sizes().vec();
  std::set<std::string> expected;
  for (const auto& e : j.at("state_dict_keys_vits")) {
    const std::string key = e.at("key");
    expected.insert(key);
    auto it = mine.find(key);
    if (it == mine.end()) {
      ADD_FAILURE() << "missing key " << key;
      continue;
    }
    EXPECT_EQ(it->second, e.at("shape").get<std::vector<int64_t>>()) << key;
  }
  for (const auto& [k, shape] : mine) EXPECT_TRUE(expected.count(k)) << "unexpected key " << k;
}

TEST(Fill, SamplesMatchFillCheck) {
  DEFOM_REQUIRE_GOLDEN();
  auto j = golden_json("fill_check.json");
  for (const auto& s : j.at("samples")) {
    const std::string key = s.at("key");
    auto t = torch::empty(s.at("shape").get<std::vector<int64_t>>());
    fill_tensor(key, t);
    auto flat = t.flatten();
    const auto first = s.at("first").get<std::vector<double>>();
    for (size_t i = 0; i < first.size(); ++i)
      EXPECT_FLOAT_EQ(flat[i].item<float>(), first[i]) << key;
    EXPECT_NEAR(flat.to(torch::kFloat64).sum().item<double>(), s.at("sum").get<double>(),
                1e-6 * std::max(1.0, std::abs(s.at("sum").get<double>())))
        << key;
  }
}

class CorrGolden : public ::testing::TestWithParam<std::string> {};

TEST_P(CorrGolden, VolumePyramidAndLookupsMatch) {
  DEFOM_REQUIRE_GOLDEN();
  auto j = golden_json(GetParam() + ".json");
  auto g = golden_tensors(GetParam() + ".pt");
  CorrBlock1D corr(g["fmap1"], g["fmap2"], j.at("levels"), j.at("radius"),
                   j.at("scale_list").get<std::vector<double>>(), j.at("scale_radius"));
  for (int l = 0; l < j.at("levels").get<int>(); ++l) {
    EXPECT_LT(rel_error(corr.volume(l), g["volume" + std::to_string(l)]), 1e-5) << "volume" << l;
  }
  EXPECT_LT(rel_error(corr.pyramid_lookup(g["disp"]), g["pyramid_lookup"]), 1e-5);
  EXPECT_LT(rel_error(corr.scale_lookup(g["disp"]), g["scale_lookup"]), 1e-5);
}

INSTANTIATE_TEST_SUITE_P(Levels, CorrGolden, ::testing::Values("corr_levels2", "corr_levels4"));

TEST(UpsampleGolden, ConvexUpsamplingFactor4) {
  DEFOM_REQUIRE_GOLDEN();
  auto g = golden_tensors("upsample_factor4.pt");
  ModelConfig cfg;
  cfg.use_defom_context = cfg.use_defom_feature = cfg.depth_init = cfg.scale_update = false;
  DEFOMStereo model(cfg);
  EXPECT_LT(rel_error(model->upsample_disp(g["disp"], g["mask"]), g["up"]), 1e-6);
}

TEST(DanV2IoSize, MatchesReferenceVectors) {
  DEFOM_REQUIRE_GOLDEN();
  auto j = golden_json("numbers.json");
  for (const auto& c : j.at("danv2_io_size")) {
    auto got = danv2_io_size(c.at("h"), c.at("w"), c.at("n_downsample"));
    EXPECT_EQ(got, c.at("result").get<std::vector<int64_t>>()) << c.at("h") << "x" << c.at("w");
  }
}

class ModelGolden : public ::testing::TestWithParam<bool> {};

TEST_P(ModelGolden, TrainItersWithIntermediates) {
  DEFOM_REQUIRE_GOLDEN();
  auto j = golden_json("model_vits_64x128_train_iters.json");
  auto g = golden_tensors("model_vits_64x128_train_iters.pt");
  auto cfg = model_config_from_json(j.at("model"));
  cfg.winograd = GetParam() ? WinogradMode::on : WinogradMode::off;
  auto model = filled_model(cfg);
  WinogradEverywhereScope everywhere;  // the golden images are below Winograd's size threshold
  torch::NoGradGuard ng;
  Trace trace;
  auto preds = model->forward(g["input.left"], g["input.right"], j.at("iters"), j.at("scale_iters"),
                              j.at("test_mode"), &trace);
  ASSERT_EQ(preds.size(), static_cast<size_t>(j.at("iters").get<int>()));
  // Walk the keys in the reference's order, so the first divergence is reported first.
  std::vector<std::string> order;
  for (auto& [k, shape] : j.at("keys").items()) order.push_back(k);
  for (const auto& key : order) {
    if (key.rfind("input.", 0) == 0) continue;
    auto it = trace.find(key);
    if (it == trace.end()) {
      ADD_FAILURE() << "trace lacks " << key;
      continue;
    }
    const auto& ref = g.at(key);
    ASSERT_EQ(it->second.sizes(), ref.sizes()) << key;
    const bool is_disp = key.rfind("output.", 0) == 0 || key.find("disp") != std::string::npos ||
                         key.find(".delta") != std::string::npos;
    if (is_disp) {
      EXPECT_LT(max_abs_error(it->second, ref), 1e-3) << key;
    } else {
      EXPECT_LT(rel_error(it->second, ref), 1e-4) << key;
    }
  }
}

// The same with the encoders' and update blocks' 3x3 convolutions by Winograd F(4x4, 3x3)
// (model.winograd).
INSTANTIATE_TEST_SUITE_P(Convolutions, ModelGolden, ::testing::Values(false, true),
                         [](const auto& info) { return info.param ? "Winograd" : "Direct"; });

enum class Variant { Contiguous, ChannelsLast, Winograd };
class TestModeGolden : public ::testing::TestWithParam<Variant> {};

// Parity holds in both memory formats (channels-last is what inference uses) and with the
// encoders' and update blocks' 3x3 convolutions by Winograd F(4x4, 3x3) (model.winograd, NCHW).
TEST_P(TestModeGolden, Batch2TestMode32Iterations) {
  DEFOM_REQUIRE_GOLDEN();
  auto j = golden_json("model_vits_b2_96x160_test.json");
  auto g = golden_tensors("model_vits_b2_96x160_test.pt");
  auto cfg = model_config_from_json(j.at("model"));
  cfg.winograd = GetParam() == Variant::Winograd ? WinogradMode::on : WinogradMode::off;
  auto model = filled_model(cfg);
  if (GetParam() == Variant::ChannelsLast) model->to_channels_last();
  WinogradEverywhereScope everywhere;  // the golden images are below Winograd's size threshold
  torch::InferenceMode im;
  auto preds =
      model->forward(g["input.left"], g["input.right"], j.at("iters"), j.at("scale_iters"), true);
  ASSERT_EQ(preds.size(), 1u);
  const double err = max_abs_error(preds[0], g["output.disp"]);
  std::printf("max |d - reference| %.3g px\n", err);
  EXPECT_LT(err, 1e-3);
}

INSTANTIATE_TEST_SUITE_P(Variants, TestModeGolden,
                         ::testing::Values(Variant::Contiguous, Variant::ChannelsLast,
                                           Variant::Winograd),
                         [](const auto& info) {
                           switch (info.param) {
                             case Variant::ChannelsLast:
                               return "ChannelsLast";
                             case Variant::Winograd:
                               return "Winograd";
                             default:
                               return "Contiguous";
                           }
                         });

// model.precision bf16 is an approximation: its cost against the reference's fp32 output is
// measured here and bounded (docs/training.md states the bounds).
TEST(TestModeGoldenBf16, Batch2TestMode32IterationsWithinBound) {
  DEFOM_SKIP_WHERE_BF16_CANNOT_RUN();
  DEFOM_REQUIRE_GOLDEN();
  auto j = golden_json("model_vits_b2_96x160_test.json");
  auto g = golden_tensors("model_vits_b2_96x160_test.pt");
  auto cfg = model_config_from_json(j.at("model"));
  cfg.precision = Precision::bf16;
  auto model = filled_model(cfg);
  model->to_channels_last();
  torch::InferenceMode im;
  auto preds =
      model->forward(g["input.left"], g["input.right"], j.at("iters"), j.at("scale_iters"), true);
  ASSERT_EQ(preds.size(), 1u);
  ASSERT_EQ(preds[0].scalar_type(), torch::kFloat32);  // the disparity stays fp32
  const auto& ref = g["output.disp"];
  const double epe = (preds[0] - ref).abs().mean().item<double>();
  const double max_err = max_abs_error(preds[0], ref);
  const double range = (ref.max() - ref.min()).item<double>();
  std::printf("bf16 vs fp32 reference: mean |d| %.4f px, max %.4f px (disparity range %.2f px)\n",
              epe, max_err, range);
  EXPECT_GT(epe, 0.0);  // it really ran in bf16
  // Measured: mean 0.4485 px, max 3.98 px with 2 threads (three runs alike), 0.4514 / 3.89 px
  // with 1 thread. Bounded at about twice that, so a real regression shows (range 112 px).
  EXPECT_LE(epe, 1.0);
  EXPECT_LE(max_err, 6.0);
}
