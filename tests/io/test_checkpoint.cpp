// Tests of the torch.save reader/writer (src/io/checkpoint.h).
//
// Fixtures: tests/data/checkpoints (scripts/make_checkpoint_fixtures.py; expected.json says
// what each file holds). Hostile files are made here: by editing bytes of a fixture, or by
// writing an archive with LibTorch's PyTorchStreamWriter around a hand-assembled pickle.
#include <caffe2/serialize/inline_container.h>
#include <gtest/gtest.h>
#include <torch/torch.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <vector>

#include "golden_dir.h"
#include "io/checkpoint.h"

namespace fs = std::filesystem;
using defom::io::CheckpointError;
using defom::io::PyValue;
using defom::io::StateDict;

namespace {

const std::string kFixtures = std::string(DEFOM_SOURCE_DIR) + "/tests/data/checkpoints";
std::string fixture(const std::string& name) { return kFixtures + "/" + name; }

std::string read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

void write_bytes(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

std::string dtype_name(at::ScalarType t) {
  switch (t) {
    case at::kFloat:
      return "float32";
    case at::kHalf:
      return "float16";
    case at::kBFloat16:
      return "bfloat16";
    case at::kDouble:
      return "float64";
    case at::kLong:
      return "int64";
    case at::kInt:
      return "int32";
    case at::kShort:
      return "int16";
    case at::kChar:
      return "int8";
    case at::kByte:
      return "uint8";
    case at::kBool:
      return "bool";
    default:
      return "other";
  }
}

// Runs `f`, expects a CheckpointError whose message starts with `path` and contains `needle`.
template <typename F>
void expect_error(F&& f, const std::string& path, const std::string& needle) {
  try {
    f();
    ADD_FAILURE() << "no error; expected one containing '" << needle << "'";
  } catch (const CheckpointError& e) {
    const std::string msg = e.what();
    EXPECT_EQ(msg.rfind(path, 0), 0u) << msg;
    EXPECT_NE(msg.find(needle), std::string::npos) << "message: " << msg;
  } catch (const std::exception& e) {
    ADD_FAILURE() << "wrong exception type: " << e.what();
  }
}

// ---- A tiny pickle assembler for hostile inputs.
struct Pk {
  std::string b = std::string("\x80\x02", 2);
  Pk& op(char c) {
    b += c;
    return *this;
  }
  Pk& raw(const std::string& s) {
    b += s;
    return *this;
  }
  Pk& le(uint64_t v, int n) {
    for (int i = 0; i < n; ++i) b += static_cast<char>((v >> (8 * i)) & 0xff);
    return *this;
  }
  Pk& str(const std::string& s) {
    op('X').le(s.size(), 4);
    return raw(s);
  }
  Pk& num(int64_t v) {
    if (v >= 0 && v < 256) return op('K').le(static_cast<uint64_t>(v), 1);
    if (v >= INT32_MIN && v <= INT32_MAX) return op('J').le(static_cast<uint32_t>(v), 4);
    return op('\x8a').le(8, 1).le(static_cast<uint64_t>(v), 8);
  }
  Pk& global(const std::string& module, const std::string& name) {
    return op('c').raw(module + "\n" + name + "\n");
  }
  Pk& ints(const std::vector<int64_t>& v) {
    op('(');
    for (int64_t x : v) num(x);
    return op('t');
  }
  // Pushes _rebuild_tensor_v2(storage(type, key, numel), offset, sizes, strides, False, {}).
  Pk& tensor(int64_t numel, int64_t offset, const std::vector<int64_t>& sizes,
             const std::vector<int64_t>& strides, const std::string& type = "FloatStorage",
             const std::string& key = "0", const std::string& location = "cpu") {
    global("torch._utils", "_rebuild_tensor_v2").op('(');
    op('(').str("storage").global("torch", type).str(key).str(location).num(numel).op('t').op('Q');
    num(offset).ints(sizes).ints(strides).op('\x89');
    global("collections", "OrderedDict").op(')').op('R');
    return op('t').op('R');
  }
  std::string stop() const { return b + "."; }
};

// {'w': tensor(...)}
std::string tensor_dict_pickle(int64_t numel, int64_t offset, const std::vector<int64_t>& sizes,
                               const std::vector<int64_t>& strides,
                               const std::string& type = "FloatStorage",
                               const std::string& key = "0") {
  Pk p;
  p.op('}').str("w").tensor(numel, offset, sizes, strides, type, key).op('s');
  return p.stop();
}

// Writes a torch.save-style zip: `pickle` as data.pkl plus the given records.
void write_archive(const std::string& path, const std::string& pickle,
                   const std::map<std::string, std::string>& records = {}, bool with_pickle = true,
                   bool compress = false) {
  caffe2::serialize::PyTorchStreamWriter w(path);
  if (with_pickle) w.writeRecord("data.pkl", pickle.data(), pickle.size(), compress);
  for (const auto& [name, bytes] : records) {
    w.writeRecord(name, bytes.data(), bytes.size(), compress);
  }
  w.writeEndOfFile();
}

std::string floats_bytes(std::vector<float> v) {
  return std::string(reinterpret_cast<const char*>(v.data()), v.size() * sizeof(float));
}

class CheckpointTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("defom_test_checkpoint_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string tmp(const std::string& name) const { return (dir_ / name).string(); }

  // Writes {'w': tensor} with a 4-float storage record and loads it.
  void load_tensor_pickle(const std::string& pickle, const std::string& needle,
                          const std::string& record = floats_bytes({1, 2, 3, 4})) {
    const std::string path = tmp("t.pth");
    write_archive(path, pickle, {{"data/0", record}});
    expect_error([&] { defom::io::load_pickle_file(path); }, path, needle);
  }

  fs::path dir_;
};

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

// ------------------------------------------------------------------------------------------
// Hostile and damaged files

TEST_F(CheckpointTest, TruncatedFilesAtEveryLength) {
  for (const char* name : {"state_dict.pth", "values.pth", "views.pth"}) {
    const std::string bytes = read_bytes(fixture(name));
    ASSERT_GT(bytes.size(), 500u);
    const std::string path = tmp(name);
    for (size_t len = 0; len < bytes.size(); ++len) {
      write_bytes(path, bytes.substr(0, len));
      try {
        defom::io::load_pickle_file(path);
        ADD_FAILURE() << name << " cut at " << len << " loaded";
      } catch (const CheckpointError& e) {
        ASSERT_EQ(std::string(e.what()).rfind(path, 0), 0u) << e.what();
      } catch (const std::exception& e) {
        FAIL() << name << " cut at " << len << ": wrong exception: " << e.what();
      }
    }
  }
  // A cut data.pkl inside an otherwise valid archive.
  const std::string pickle = tensor_dict_pickle(4, 0, {4}, {1});
  const std::string path = tmp("cut_pickle.pth");
  for (size_t len = 0; len < pickle.size(); ++len) {
    write_archive(path, pickle.substr(0, len), {{"data/0", floats_bytes({1, 2, 3, 4})}});
    EXPECT_THROW(defom::io::load_pickle_file(path), CheckpointError) << len;
  }
}

TEST_F(CheckpointTest, RandomCorruptionNeverCrashes) {
  // Flip bytes of a real data.pkl (the archive is rewritten so the CRCs stay valid).
  caffe2::serialize::PyTorchStreamReader reader(fixture("training.pth"));
  auto [data, size] = reader.getRecord("data.pkl");
  const std::string pickle(static_cast<const char*>(data.get()), size);
  std::map<std::string, std::string> records;
  for (const std::string& name : reader.getAllRecords()) {
    if (name.rfind("data/", 0) == 0) {
      auto [d, n] = reader.getRecord(name);
      records[name] = std::string(static_cast<const char*>(d.get()), n);
    }
  }
  std::mt19937 rng(1234);
  const std::string path = tmp("fuzz.pth");
  int loaded = 0;
  const int rounds = 2000;
  for (int round = 0; round < rounds; ++round) {
    std::string p = pickle;
    const int edits = 1 + static_cast<int>(rng() % 4);
    for (int f = 0; f < edits; ++f) {
      const size_t at = rng() % p.size();
      switch (rng() % 4) {
        case 0:  // overwrite a byte
          p[at] = static_cast<char>(rng() & 0xff);
          break;
        case 1:  // insert a byte
          p.insert(p.begin() + static_cast<std::ptrdiff_t>(at), static_cast<char>(rng() & 0xff));
          break;
        case 2:  // delete a few bytes
          p.erase(at, 1 + rng() % 8);
          break;
        default:  // duplicate a chunk
          p.insert(at, p.substr(rng() % p.size(), 1 + rng() % 32));
      }
      if (p.empty()) p = ".";
    }
    write_archive(path, p, records);
    try {
      defom::io::load_pickle_file(path);
      ++loaded;
    } catch (const CheckpointError& e) {
      ASSERT_EQ(std::string(e.what()).rfind(path, 0), 0u) << e.what();
    } catch (const std::exception& e) {
      FAIL() << "round " << round << ": wrong exception: " << e.what();
    }
  }
  EXPECT_LT(loaded, rounds);
}

TEST_F(CheckpointTest, NotAZipOrEmptyOrMissing) {
  const std::string empty = tmp("empty.pth");
  write_bytes(empty, "");
  expect_error([&] { defom::io::load_pickle_file(empty); }, empty, "empty");
  const std::string text = tmp("text.pth");
  write_bytes(text, "hello, this is not a checkpoint at all\n");
  expect_error([&] { defom::io::load_pickle_file(text); }, text, "not a torch.save file");
  const std::string missing = tmp("missing.pth");
  expect_error([&] { defom::io::load_pickle_file(missing); }, missing, "cannot open");
  expect_error([&] { defom::io::load_pickle_file(dir_.string()); }, dir_.string(), "a directory");
}

TEST_F(CheckpointTest, ZipWithoutDataPkl) {
  const std::string path = tmp("nodata.pth");
  write_archive(path, "", {{"other.txt", "x"}}, /*with_pickle=*/false);
  expect_error([&] { defom::io::load_pickle_file(path); }, path, "no record");
}

TEST_F(CheckpointTest, CompressedRecordRefused) {
  const std::string path = tmp("deflate.pth");
  write_archive(path, tensor_dict_pickle(1024, 0, {1024}, {1}),
                {{"data/0", std::string(4096, '\0')}}, true, /*compress=*/true);
  expect_error([&] { defom::io::load_pickle_file(path); }, path, "is compressed");
}

TEST_F(CheckpointTest, ZipRecordClaimingHugeSize) {
  // Patch the central directory so data/0 claims ~4 GB (the file is 3 KB).
  std::string bytes = read_bytes(fixture("state_dict.pth"));
  const std::string name = "state_dict/data/0";
  size_t at = std::string::npos;
  for (size_t pos = bytes.find("PK\x01\x02"); pos != std::string::npos;
       pos = bytes.find("PK\x01\x02", pos + 1)) {
    if (bytes.compare(pos + 46, name.size(), name) == 0 &&
        static_cast<unsigned char>(bytes[pos + 28]) == name.size()) {
      at = pos;
    }
  }
  ASSERT_NE(at, std::string::npos);
  for (int f : {20, 24}) std::memcpy(&bytes[at + f], "\xf0\xff\xff\xff", 4);
  const std::string path = tmp("huge_record.pth");
  write_bytes(path, bytes);
  expect_error([&] { defom::io::load_pickle_file(path); }, path, "past the end of the file");
}

TEST_F(CheckpointTest, BigEndianRefused) {
  const std::string path = tmp("be.pth");
  write_archive(path, tensor_dict_pickle(4, 0, {4}, {1}),
                {{"data/0", floats_bytes({1, 2, 3, 4})}, {"byteorder", "big"}});
  expect_error([&] { defom::io::load_pickle_file(path); }, path, "byte order");
  // ... while "little" (what PyTorch 2.x writes) is fine.
  write_archive(path, tensor_dict_pickle(4, 0, {4}, {1}),
                {{"data/0", floats_bytes({1, 2, 3, 4})}, {"byteorder", "little"}});
  EXPECT_EQ(defom::io::read_tensor_file(path).at(0).second[3].item<float>(), 4.0f);
}

TEST_F(CheckpointTest, HandBuiltTensorPickleLoads) {
  // The assembler itself is right: a valid one loads, with offset and strides applied.
  const std::string path = tmp("ok.pth");
  write_archive(path, tensor_dict_pickle(4, 1, {2}, {2}), {{"data/0", floats_bytes({1, 2, 3, 4})}});
  const StateDict sd = defom::io::read_tensor_file(path);
  EXPECT_TRUE(torch::equal(sd.at(0).second, torch::tensor({2.0f, 4.0f})));
}

TEST_F(CheckpointTest, CudaLocationAndPyTorch2Records) {
  // Tensors saved from a GPU say 'cuda:0'; they load on the CPU. PyTorch 2.x adds
  // .data/serialization_id and byteorder records.
  Pk p;
  p.op('}').str("w").tensor(4, 0, {2, 2}, {2, 1}, "FloatStorage", "0", "cuda:0").op('s');
  const std::string path = tmp("cuda.pth");
  write_archive(path, p.stop(),
                {{"data/0", floats_bytes({1, 2, 3, 4})},
                 {".data/serialization_id", "1234567890"},
                 {"byteorder", "little"}});
  const StateDict sd = defom::io::load_state_dict(path);
  ASSERT_EQ(sd.size(), 1u);
  EXPECT_TRUE(sd[0].second.device().is_cpu());
  EXPECT_TRUE(torch::equal(sd[0].second, torch::tensor({1.0f, 2.0f, 3.0f, 4.0f}).reshape({2, 2})));
  EXPECT_TRUE(PyValue().is_none());
}

TEST_F(CheckpointTest, MissingStorageRecord) {
  load_tensor_pickle(tensor_dict_pickle(4, 0, {4}, {1}, "FloatStorage", "7"),
                     "storage record 't/data/7', which does not exist");
  load_tensor_pickle(tensor_dict_pickle(4, 0, {4}, {1}, "FloatStorage", "../0"), "bad storage key");
}

TEST_F(CheckpointTest, StorageSizeClaims) {
  // More elements than the record holds (4 floats = 16 bytes).
  load_tensor_pickle(tensor_dict_pickle(5, 0, {5}, {1}), "claims 5 elements");
  load_tensor_pickle(tensor_dict_pickle(3, 0, {3}, {1}, "DoubleStorage"), "claims 3 elements");
  // Element count * element size overflows int64.
  load_tensor_pickle(tensor_dict_pickle(int64_t{1} << 62, 0, {4}, {1}), "claims");
  load_tensor_pickle(tensor_dict_pickle(INT64_MAX, 0, {4}, {1}, "DoubleStorage"), "claims");
  load_tensor_pickle(tensor_dict_pickle(-1, 0, {4}, {1}), "negative storage size");
}

TEST_F(CheckpointTest, FortyGigabyteClaimsRefusedWithoutAllocating) {
  const auto start = std::chrono::steady_clock::now();
  // A storage of 10^10 floats on a 16-byte record.
  load_tensor_pickle(tensor_dict_pickle(10'000'000'000, 0, {10'000'000'000}, {1}),
                     "claims 10000000000 elements");
  // A tensor of 10^10 floats on a 4-float storage.
  load_tensor_pickle(tensor_dict_pickle(4, 0, {100'000, 100'000}, {100'000, 1}),
                     "past the end of the storage");
  // 10^10 floats on one element through a zero stride: legal geometry, but the copy would be
  // 40 GB from a tiny file.
  load_tensor_pickle(tensor_dict_pickle(4, 0, {100'000, 100'000}, {0, 0}), "4x the file size");
  // Many overlapping views of one storage add up the same way.
  {
    Pk p;
    p.op('}').op('(');
    for (int i = 0; i < 40; ++i)
      p.str("k" + std::to_string(i)).tensor(1 << 18, 0, {1 << 16, 4}, {0, 1});
    p.op('u');
    load_tensor_pickle(p.stop(), "4x the file size", std::string(1 << 20, '\0'));
  }
  const double secs =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  EXPECT_LT(secs, 10.0);
}

TEST_F(CheckpointTest, BadGeometry) {
  load_tensor_pickle(tensor_dict_pickle(4, 2, {3}, {1}), "past the end of the storage");
  load_tensor_pickle(tensor_dict_pickle(4, 0, {2, 2}, {3, 1}), "past the end of the storage");
  load_tensor_pickle(tensor_dict_pickle(4, 4, {1}, {1}), "past the end of the storage");
  load_tensor_pickle(tensor_dict_pickle(4, 0, {-1}, {1}), "negative size");
  load_tensor_pickle(tensor_dict_pickle(4, 0, {2}, {-1}), "negative stride");
  load_tensor_pickle(tensor_dict_pickle(4, -1, {2}, {1}), "negative storage offset");
  load_tensor_pickle(tensor_dict_pickle(4, 0, {2, 2}, {1}), "2 sizes but 1 strides");
  load_tensor_pickle(tensor_dict_pickle(4, 0, {INT64_MAX, 2}, {1, 1}), "element count overflows");
  load_tensor_pickle(tensor_dict_pickle(4, 0, {3}, {INT64_MAX}), "overflow");
  load_tensor_pickle(tensor_dict_pickle(4, INT64_MAX, {2}, {1}), "overflow");
  load_tensor_pickle(
      tensor_dict_pickle(4, 0, std::vector<int64_t>(65, 1), std::vector<int64_t>(65, 1)),
      "too many dimensions");
  load_tensor_pickle(tensor_dict_pickle(4, 0, {4}, {1}, "ComplexFloatStorage"),
                     "refusing to load global 'torch.ComplexFloatStorage'");
}

TEST_F(CheckpointTest, DeepNesting) {
  auto nested = [](int depth) {
    Pk p;
    for (int i = 0; i < depth; ++i) p.op(']');
    for (int i = 1; i < depth; ++i) p.op('a');
    return p.stop();
  };
  const std::string path = tmp("deep.pth");
  write_archive(path, nested(50));
  EXPECT_EQ(defom::io::load_pickle_file(path).size(), 1u);
  write_archive(path, nested(100000));
  expect_error([&] { defom::io::load_pickle_file(path); }, path, "nested more than 100 deep");
  // Tuples nest the same way; a very long run of MARKs is harmless but must end properly.
  Pk t;
  for (int i = 0; i < 200; ++i) t.op('\x85');
  write_archive(path, Pk().op(')').raw(t.b.substr(2)).stop());
  expect_error([&] { defom::io::load_pickle_file(path); }, path, "nested more than 100 deep");
  write_archive(path, Pk().raw(std::string(100000, '(')).op('N').stop());
  expect_error([&] { defom::io::load_pickle_file(path); }, path, "marks on the stack");
}

TEST_F(CheckpointTest, StackAndMemoErrors) {
  const std::string path = tmp("bad.pth");
  auto check = [&](const std::string& pickle, const std::string& needle) {
    write_archive(path, pickle);
    expect_error([&] { defom::io::load_pickle_file(path); }, path, needle);
  };
  check(Pk().op('a').stop(), "stack underflow");                  // APPEND on nothing
  check(Pk().op('N').op('\x86').stop(), "stack underflow");       // TUPLE2 of one
  check(Pk().op(']').op('(').op('a').stop(), "stack underflow");  // pop below a MARK
  check(Pk().op('}').op('u').stop(), "needs a MARK");             // SETITEMS, no MARK
  check(Pk().op('0').stop(), "stack underflow");                  // POP
  check(Pk().stop(), "STOP with 0 values");                       // empty result
  check(Pk().op('N').op('N').stop(), "STOP with 2 values");
  check(Pk().op('h').le(5, 1).stop(), "memo index 5 out of range");
  check(Pk().op('N').op('q').le(1, 1).op('j').le(0xffffffff, 4).stop(), "memo index 4294967295");
  check(Pk().op('\xff').stop(), "unsupported pickle opcode 0xff");
  check(Pk().op('i').stop(), "unsupported pickle opcode 0x69");      // INST
  check(Pk().raw("I1\n").stop(), "unsupported pickle opcode 0x49");  // text INT
  check(Pk().op('N').b, "ends without STOP");
  check(Pk().op('X').le(0xfffffff0, 4).stop(), "truncated");  // 4 GB string claim
  check(Pk().op('\x8a').le(9, 1).raw(std::string(9, '\x01')).stop(), "does not fit in 64 bits");
  check(Pk().op('c').raw("os system").stop(), "bad GLOBAL operand");
  check(std::string("\x80\x09N.", 4), "unsupported pickle protocol 9");
  // A list appended into itself (a cycle) and mutation after storing.
  check(Pk().op(']').op('q').le(0, 1).op('h').le(0, 1).op('a').stop(), "in itself");
  check(Pk().op(']').op('q').le(0, 1).op('\x85').op('h').le(0, 1).op('N').op('a').op('0').stop(),
        "after storing it elsewhere");
  // Non-callables, bad REDUCE arguments.
  check(Pk().op('N').op(')').op('R').stop(), "not callable");
  check(Pk().global("torch", "FloatStorage").op(')').op('R').stop(), "refusing to call");
  check(Pk().global("collections", "OrderedDict").op('N').op('R').stop(), "not a tuple");
  check(Pk().global("torch._utils", "_rebuild_tensor_v2").op(')').op('R').stop(), "6 or 7");
  // A bare class as the result.
  check(Pk().global("collections", "OrderedDict").stop(), "bare class");
  check(Pk().op(']').global("collections", "OrderedDict").op('a').stop(), "bare class");
  // Unsupported dict keys, BUILD with object state.
  check(Pk().op('}').op('N').op('N').op('s').stop(), "unsupported dict key of type None");
  check(Pk().op(']').op('}').op('b').stop(), "BUILD with a dict state on a list");
  check(Pk().op('}').op('K').le(1, 1).op('b').stop(), "BUILD with a int state on a dict");
  check(Pk().op('N').op('Q').stop(), "persistent id");
}

TEST_F(CheckpointTest, BuildOnTensorWithState) {
  Pk p;
  p.op('}').str("w").tensor(4, 0, {4}, {1}).op('}').str("x").num(1).op('s').op('b').op('s');
  load_tensor_pickle(p.stop(), "BUILD with a dict state on a Tensor");
  Pk ok;
  ok.op('}').str("w").tensor(4, 0, {4}, {1}).op('}').op('b').op('s');
  const std::string path = tmp("ok.pth");
  write_archive(path, ok.stop(), {{"data/0", floats_bytes({1, 2, 3, 4})}});
  EXPECT_EQ(defom::io::read_tensor_file(path).size(), 1u);
}

TEST_F(CheckpointTest, StateDictEntriesMustBeTensors) {
  const std::string path = tmp("mixed.pth");
  Pk p;
  p.op('}').op('(').str("w").tensor(4, 0, {4}, {1}).str("x").num(3).op('u');
  write_archive(path, p.stop(), {{"data/0", floats_bytes({1, 2, 3, 4})}});
  expect_error([&] { defom::io::load_state_dict(path); }, path, "entry 'x' is a int, not a tensor");
  Pk q;
  q.op('}').num(3).tensor(4, 0, {4}, {1}).op('s');
  write_archive(path, q.stop(), {{"data/0", floats_bytes({1, 2, 3, 4})}});
  expect_error([&] { defom::io::read_tensor_file(path); }, path, "non-string key 3");
  write_archive(path, Pk().op(']').stop());
  expect_error([&] { defom::io::load_state_dict(path); }, path, "holds a list, not a dict");
  // {'model': {...bad...}} names the wrapper.
  Pk r;
  r.op('}').str("model").op('}').str("w").op('N').op('s').op('s');
  write_archive(path, r.stop());
  expect_error([&] { defom::io::load_state_dict(path); }, path,
               "state dict 'model': entry 'w' is a None, not a tensor");
}

}  // namespace
