// Tests of the torch.save reader/writer (src/io/checkpoint.h): reading, golden files, saving.
// Damaged and hostile files: test_checkpoint_corrupt.cpp.
//
// Fixtures: tests/data/checkpoints (scripts/make_checkpoint_fixtures.py; expected.json says
// what each file holds). Hostile files are made here: by editing bytes of a fixture, or by
// writing an archive with LibTorch's PyTorchStreamWriter around a hand-assembled pickle.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/checkpoint_test_util.h"

using namespace defom::testing::checkpoint;

namespace {

// ------------------------------------------------------------------------------------------
// Fixtures written by Python's torch.save

TEST_F(CheckpointTest, FixturesMatchExpectedJson) {
  std::ifstream in(fixture("expected.json"));
  ASSERT_TRUE(in) << "missing " << fixture("expected.json");
  const auto expected = nlohmann::json::parse(in);
  ASSERT_GE(expected.size(), 7u);
  for (const auto& [file, info] : expected.items()) {
    SCOPED_TRACE(file);
    const StateDict sd = file == "training.pth" ? defom::io::load_state_dict(fixture(file))
                                                : defom::io::read_tensor_file(fixture(file));
    const auto& keys = info.at("keys");
    ASSERT_EQ(sd.size(), keys.size());
    for (size_t i = 0; i < sd.size(); ++i) {
      const auto& k = keys[i];
      const std::string key = k.at("key");
      SCOPED_TRACE(key);
      EXPECT_EQ(sd[i].first, key);  // file order is kept
      const at::Tensor& t = sd[i].second;
      EXPECT_EQ(dtype_name(t.scalar_type()), k.at("dtype").get<std::string>());
      EXPECT_EQ(t.sizes().vec(), k.at("shape").get<std::vector<int64_t>>());
      EXPECT_TRUE(t.is_contiguous());
      EXPECT_FALSE(t.requires_grad());
      const at::Tensor flat = t.reshape({-1});
      const auto& first = k.at("first");
      ASSERT_EQ(static_cast<int64_t>(first.size()), std::min<int64_t>(6, flat.numel()));
      for (size_t j = 0; j < first.size(); ++j) {
        if (t.scalar_type() == at::kBool) {
          EXPECT_EQ(flat[j].item<bool>(), first[j].get<bool>());
        } else if (t.is_floating_point()) {
          EXPECT_DOUBLE_EQ(flat[j].item<double>(), first[j].get<double>());
        } else {
          EXPECT_EQ(flat[j].item<int64_t>(), first[j].get<int64_t>());
        }
      }
      const double sum = t.is_floating_point()
                             ? flat.to(at::kDouble).sum().item<double>()
                             : static_cast<double>(flat.to(at::kLong).sum().item<int64_t>());
      const double want = k.at("sum").get<double>();
      EXPECT_NEAR(sum, want, 1e-9 * std::max(1.0, std::abs(want)));
    }
  }
}

TEST_F(CheckpointTest, ModuleStateDictWithMetadata) {
  // Module.state_dict() carries `_metadata` (restored through BUILD): accepted.
  const StateDict sd = defom::io::load_state_dict(fixture("state_dict.pth"));
  ASSERT_EQ(sd.size(), 9u);
  EXPECT_EQ(sd[0].first, "conv.weight");
  const at::Tensor* nbt = defom::io::find_tensor(sd, "bn.num_batches_tracked");
  ASSERT_NE(nbt, nullptr);
  EXPECT_EQ(nbt->scalar_type(), at::kLong);
  EXPECT_EQ(nbt->dim(), 0);
  EXPECT_EQ(nbt->item<int64_t>(), 5);
  EXPECT_EQ(defom::io::find_tensor(sd, "nope"), nullptr);
}

TEST_F(CheckpointTest, TrainingCheckpointUnwrapsModel) {
  const StateDict sd = defom::io::load_state_dict(fixture("training.pth"));
  ASSERT_EQ(sd.size(), 9u);
  EXPECT_EQ(sd[0].first, "conv.weight");
  // The whole tree is available too.
  const PyValue root = defom::io::load_pickle_file(fixture("training.pth"));
  ASSERT_TRUE(root.is_dict());
  ASSERT_NE(root.find("step"), nullptr);
  EXPECT_EQ(root.find("step")->to_int(), 7);
  const PyValue* opt = root.find("optimizer");
  ASSERT_NE(opt, nullptr);
  const PyValue* state = opt->find("state");
  ASSERT_NE(state, nullptr);
  EXPECT_EQ(state->size(), 6u);
  ASSERT_NE(state->find(int64_t{0}), nullptr);  // integer keys
  const PyValue* exp_avg = state->find(int64_t{0})->find("exp_avg");
  ASSERT_NE(exp_avg, nullptr);
  EXPECT_TRUE(exp_avg->to_tensor().sizes().equals(sd[0].second.sizes()));
  const PyValue& group = opt->find("param_groups")->items().at(0);
  EXPECT_DOUBLE_EQ(group.find("lr")->to_float(), 1e-3);
  EXPECT_DOUBLE_EQ(group.find("weight_decay")->to_float(), 0.01);
  EXPECT_EQ(group.find("betas")->kind(), PyValue::Kind::Tuple);
  EXPECT_DOUBLE_EQ(group.find("betas")->items().at(1).to_float(), 0.999);
  EXPECT_FALSE(group.find("amsgrad")->to_bool());
  EXPECT_TRUE(group.find("foreach")->is_none());
  EXPECT_EQ(group.find("params")->items().size(), 6u);
  // read_tensor_file insists on a flat dict of tensors.
  expect_error([] { defom::io::read_tensor_file(fixture("training.pth")); },
               fixture("training.pth"), "entry 'model' is a dict, not a tensor");
}

TEST_F(CheckpointTest, ModulePrefixIsStripped) {
  const StateDict plain = defom::io::load_state_dict(fixture("state_dict.pth"));
  const StateDict stripped = defom::io::load_state_dict(fixture("module_prefixed.pth"));
  const StateDict raw = defom::io::read_tensor_file(fixture("module_prefixed.pth"));
  ASSERT_EQ(stripped.size(), plain.size());
  for (size_t i = 0; i < plain.size(); ++i) {
    EXPECT_EQ(stripped[i].first, plain[i].first);
    EXPECT_EQ(raw[i].first, "module." + plain[i].first);
  }
}

TEST_F(CheckpointTest, PrefixKeptUnlessAllKeysHaveIt) {
  const std::string path = tmp("mixed.pth");
  defom::io::save_state_dict(path, {{"module.a", torch::ones({1})}, {"b", torch::ones({1})}});
  const StateDict sd = defom::io::load_state_dict(path);
  EXPECT_EQ(sd[0].first, "module.a");
  EXPECT_EQ(sd[1].first, "b");
}

TEST_F(CheckpointTest, DtypesAndParameters) {
  const StateDict sd = defom::io::read_tensor_file(fixture("dtypes.pth"));
  const at::Tensor base = torch::linspace(-3.0, 3.0, 12).reshape({3, 4});
  EXPECT_TRUE(torch::equal(*defom::io::find_tensor(sd, "f32"), base));
  EXPECT_TRUE(torch::equal(*defom::io::find_tensor(sd, "f16"), base.to(at::kHalf)));
  EXPECT_TRUE(torch::equal(*defom::io::find_tensor(sd, "bf16"), base.to(at::kBFloat16)));
  EXPECT_TRUE(torch::equal(*defom::io::find_tensor(sd, "param"), base * 2.0));
  const at::Tensor i64 = *defom::io::find_tensor(sd, "i64");
  EXPECT_EQ(i64[0][0].item<int64_t>(), -(int64_t{1} << 62));
  EXPECT_EQ(i64[1][1].item<int64_t>(), int64_t{1} << 40);
  const at::Tensor b = *defom::io::find_tensor(sd, "bool");
  EXPECT_EQ(b.scalar_type(), at::kBool);
  EXPECT_TRUE(
      torch::equal(b, torch::tensor({true, false, true, false, false, true}).reshape({2, 3})));
  EXPECT_EQ(defom::io::find_tensor(sd, "i32")->data_ptr<int32_t>()[0], INT32_MIN);
  EXPECT_EQ(defom::io::find_tensor(sd, "u8")->data_ptr<uint8_t>()[3], 255);
}

TEST_F(CheckpointTest, ViewsOfOneStorage) {
  const StateDict sd = defom::io::read_tensor_file(fixture("views.pth"));
  const at::Tensor s = torch::arange(48, torch::kFloat).reshape({6, 8}) * 0.5;
  auto get = [&](const char* k) { return *defom::io::find_tensor(sd, k); };
  EXPECT_TRUE(torch::equal(get("base"), s));
  EXPECT_TRUE(torch::equal(get("transposed"), s.t()));
  using torch::indexing::None;
  using torch::indexing::Slice;
  EXPECT_TRUE(torch::equal(get("sliced"), s.index({Slice(1, 4), Slice(2, 7)})));
  EXPECT_TRUE(torch::equal(get("strided"), s.index({Slice(None, None, 2), Slice(1, None, 3)})));
  EXPECT_TRUE(torch::equal(get("offset_flat"), s.reshape({-1}).index({Slice(5, 17)})));
  EXPECT_TRUE(torch::equal(get("row"), s[5]));
  EXPECT_TRUE(torch::equal(get("expanded"), s.index({2, Slice(3, 4)}).expand({3, 4})));
  EXPECT_TRUE(torch::equal(get("other"), torch::arange(1, 5, torch::kLong)));
  // Independent memory: writing one tensor leaves the others alone.
  at::Tensor base = get("base");
  base.fill_(-1.0f);
  EXPECT_TRUE(torch::equal(get("transposed"), s.t()));
  EXPECT_TRUE(torch::equal(get("row"), s[5]));
}

TEST_F(CheckpointTest, ScalarAndEmptyTensors) {
  const StateDict sd = defom::io::read_tensor_file(fixture("edge_shapes.pth"));
  const at::Tensor scalar = *defom::io::find_tensor(sd, "scalar");
  EXPECT_EQ(scalar.dim(), 0);
  EXPECT_FLOAT_EQ(scalar.item<float>(), 3.25f);
  EXPECT_EQ(defom::io::find_tensor(sd, "scalar_long")->item<int64_t>(), -9);
  EXPECT_EQ(defom::io::find_tensor(sd, "empty")->sizes().vec(), std::vector<int64_t>{0});
  EXPECT_EQ(defom::io::find_tensor(sd, "empty_2d")->sizes().vec(), (std::vector<int64_t>{0, 3}));
  EXPECT_EQ(defom::io::find_tensor(sd, "empty_view")->numel(), 0);
}

TEST_F(CheckpointTest, PlainValues) {
  const PyValue v = defom::io::load_pickle_file(fixture("values.pth"));
  const auto& ints = v.find("ints")->items();
  const std::vector<int64_t> want = {0,  1,         255,        256,       65535,    65536,
                                     -1, INT32_MIN, 2147483648, INT64_MAX, INT64_MIN};
  ASSERT_EQ(ints.size(), want.size());
  for (size_t i = 0; i < want.size(); ++i) EXPECT_EQ(ints[i].to_int(), want[i]) << i;
  const auto& floats = v.find("floats")->items();
  EXPECT_EQ(floats[0].to_float(), 0.5);
  EXPECT_EQ(floats[1].to_float(), -1.0e300);
  EXPECT_EQ(floats[2].to_float(), 1.0e-300);
  EXPECT_TRUE(std::isinf(floats[3].to_float()));
  EXPECT_TRUE(v.find("none")->is_none());
  EXPECT_TRUE(v.find("flags")->items()[0].to_bool());
  EXPECT_FALSE(v.find("flags")->items()[1].to_bool());
  EXPECT_EQ(v.find("text")->to_string(), "h\xc3\xa9llo \xe2\x9c\x93");
  const PyValue* nested = v.find("nested");
  ASSERT_NE(nested, nullptr);
  const auto& tuples = nested->find(int64_t{1})->find("a")->items();
  ASSERT_EQ(tuples.size(), 5u);
  for (size_t i = 0; i < 5; ++i) EXPECT_EQ(tuples[i].items().size(), i);
  EXPECT_EQ(nested->find(int64_t{-5})->size(), 0u);
  EXPECT_EQ(nested->find("missing"), nullptr);
  EXPECT_TRUE(torch::equal(v.find("tensor")->to_tensor(), torch::tensor({1.5f, -2.5f})));
  EXPECT_THROW(v.find("text")->to_int(), CheckpointError);
  EXPECT_STREQ(v.find("flags")->type_name(), "tuple");
  // The dict keys come back in file order.
  std::vector<std::string> keys;
  for (const auto& kv : v.dict_items()) keys.push_back(kv.first.to_string());
  EXPECT_EQ(keys, (std::vector<std::string>{"ints", "floats", "none", "flags", "text", "nested",
                                            "tensor"}));
}

TEST_F(CheckpointTest, Protocol4) {
  const StateDict sd = defom::io::read_tensor_file(fixture("protocol4.pth"));
  ASSERT_EQ(sd.size(), 2u);
  EXPECT_TRUE(torch::equal(sd[0].second, torch::arange(6, torch::kFloat).reshape({2, 3})));
}

TEST_F(CheckpointTest, LegacyFormatRefusedWithHowToConvert) {
  expect_error([] { defom::io::load_state_dict(fixture("legacy.pth")); }, fixture("legacy.pth"),
               "torch.save(torch.load(f), f2)");
}

TEST_F(CheckpointTest, MaliciousGlobalsRefused) {
  expect_error([] { defom::io::load_state_dict(fixture("malicious_reduce.pth")); },
               fixture("malicious_reduce.pth"),
               "refusing to load global 'posix.system' (only tensors and containers are allowed");
  expect_error([] { defom::io::load_pickle_file(fixture("malicious_eval.pth")); },
               fixture("malicious_eval.pth"), "refusing to load global 'builtins.eval'");
  // Anything else too, including torch functions that are not on the list.
  for (const auto& [m, n] :
       std::vector<std::pair<std::string, std::string>>{{"os", "system"},
                                                        {"torch", "load"},
                                                        {"torch._utils", "_rebuild_tensor"},
                                                        {"torch", "device"},
                                                        {"collections", "defaultdict"},
                                                        {"__torch__.Net", "Net"}}) {
    Pk p;
    p.global(m, n).op(')').op('R');
    load_tensor_pickle(p.stop(), "refusing to load global '" + m + "." + n + "'");
  }
}

// ------------------------------------------------------------------------------------------
// Golden files: plain dicts of float32 tensors, also readable by torch::pickle_load.

TEST_F(CheckpointTest, GoldenFilesMatchPickleLoad) {
  DEFOM_REQUIRE_GOLDEN();
  const std::string golden = defom::testing::golden_dir();
  int files = 0;
  for (const auto& entry : fs::directory_iterator(golden)) {
    if (entry.path().extension() != ".pt") continue;
    const std::string path = entry.path().string();
    SCOPED_TRACE(path);
    const StateDict sd = defom::io::read_tensor_file(path);
    const std::string bytes = read_bytes(path);
    const c10::IValue ref = torch::pickle_load(std::vector<char>(bytes.begin(), bytes.end()));
    ASSERT_TRUE(ref.isGenericDict());
    const auto dict = ref.toGenericDict();
    ASSERT_EQ(dict.size(), sd.size());
    size_t i = 0;
    for (const auto& kv : dict) {
      EXPECT_EQ(kv.key().toStringRef(), sd[i].first);
      const at::Tensor want = kv.value().toTensor();
      EXPECT_EQ(sd[i].second.scalar_type(), at::kFloat);
      EXPECT_TRUE(torch::equal(sd[i].second, want)) << sd[i].first;
      ++i;
    }
    ++files;
  }
  EXPECT_GE(files, 1);
  const StateDict corr = defom::io::read_tensor_file(golden + "/corr_levels2.pt");
  const at::Tensor* fmap1 = defom::io::find_tensor(corr, "fmap1");
  ASSERT_NE(fmap1, nullptr);
  EXPECT_EQ(fmap1->sizes().vec(), (std::vector<int64_t>{2, 32, 12, 40}));
}

// ------------------------------------------------------------------------------------------
// Writing

TEST_F(CheckpointTest, SaveStateDictRoundTrip) {
  const at::Tensor big = torch::arange(60, torch::kFloat).reshape({6, 10});
  StateDict sd = {
      {"a.weight", torch::randn({3, 4})},
      {"a.bias", torch::randn({4}, torch::kDouble)},
      {"half", torch::randn({5}).to(torch::kHalf)},
      {"bf", torch::randn({2, 2}).to(torch::kBFloat16)},
      {"count", torch::tensor(int64_t{12})},
      {"mask", torch::tensor({true, false, true})},
      {"empty", torch::empty({0, 7})},
      {"view_t", big.t()},   // non-contiguous
      {"view_row", big[3]},  // offset into a storage
      {"grad", torch::ones({2}, torch::requires_grad())},
  };
  const std::string path = tmp("sub/dir/out.pth");  // parent folders are created
  defom::io::save_state_dict(path, sd);
  const StateDict back = defom::io::load_state_dict(path);
  ASSERT_EQ(back.size(), sd.size());
  for (size_t i = 0; i < sd.size(); ++i) {
    EXPECT_EQ(back[i].first, sd[i].first);
    EXPECT_EQ(back[i].second.scalar_type(), sd[i].second.scalar_type());
    EXPECT_TRUE(torch::equal(back[i].second, sd[i].second.detach())) << sd[i].first;
  }
  // Views are stored compactly, not with their whole storage.
  EXPECT_LT(fs::file_size(path), 4096u);
  // LibTorch's own reader agrees.
  const std::string bytes = read_bytes(path);
  const auto ref =
      torch::pickle_load(std::vector<char>(bytes.begin(), bytes.end())).toGenericDict();
  EXPECT_TRUE(torch::equal(ref.at("view_t").toTensor(), big.t()));
  // No temporary file is left behind; saving again replaces the file.
  defom::io::save_state_dict(path, {{"only", torch::zeros({1})}});
  EXPECT_EQ(defom::io::read_tensor_file(path).size(), 1u);
  int files = 0;
  for (const auto& e : fs::directory_iterator(fs::path(path).parent_path())) {
    (void)e;
    ++files;
  }
  EXPECT_EQ(files, 1);
}

TEST_F(CheckpointTest, SaveErrorsNameThePath) {
  const std::string path = tmp("bad.pth");
  expect_error(
      [&] {
        defom::io::save_state_dict(path, {{"a", at::Tensor()}});
      },
      path, "undefined tensor");
  expect_error(
      [&] {
        defom::io::save_state_dict(path, {{"a", torch::ones(1)}, {"a", torch::ones(1)}});
      },
      path, "duplicate key 'a'");
  EXPECT_FALSE(fs::exists(path));
  write_bytes(tmp("file"), "x");
  const std::string blocked = tmp("file") + "/x.pth";  // parent is a regular file
  expect_error([&] { defom::io::save_state_dict(blocked, {{"a", torch::ones(1)}}); }, blocked, "");
}

TEST_F(CheckpointTest, SavePickleGenericValues) {
  c10::impl::GenericDict d(c10::StringType::get(), c10::AnyType::get());
  d.insert("step", int64_t{123456789012});
  d.insert("lr", 2.5e-4);
  d.insert("name", std::string("adamw"));
  d.insert("flag", true);
  d.insert("ints", c10::List<int64_t>({1, 2, 3}));
  d.insert("floats", c10::List<double>({0.5, 0.25}));
  d.insert("pair", c10::ivalue::Tuple::create({c10::IValue(1), c10::IValue("x")}));
  d.insert("tensors", c10::List<at::Tensor>({torch::ones({2}), torch::zeros({1, 1})}));
  c10::Dict<std::string, at::Tensor> inner;
  inner.insert("exp_avg", torch::full({3}, 7.0f));
  d.insert("state", inner);
  const std::string path = tmp("generic.pt");
  defom::io::save_pickle(path, d);
  const PyValue v = defom::io::load_pickle_file(path);
  EXPECT_EQ(v.find("step")->to_int(), 123456789012);
  EXPECT_DOUBLE_EQ(v.find("lr")->to_float(), 2.5e-4);
  EXPECT_EQ(v.find("name")->to_string(), "adamw");
  EXPECT_TRUE(v.find("flag")->to_bool());
  EXPECT_EQ(v.find("ints")->items().at(2).to_int(), 3);
  EXPECT_DOUBLE_EQ(v.find("floats")->items().at(1).to_float(), 0.25);
  EXPECT_EQ(v.find("pair")->items().at(1).to_string(), "x");
  EXPECT_TRUE(torch::equal(v.find("tensors")->items().at(0).to_tensor(), torch::ones({2})));
  EXPECT_TRUE(torch::equal(v.find("state")->find("exp_avg")->to_tensor(), torch::full({3}, 7.0f)));
}

}  // namespace
