// Helpers of the torch.save reader/writer tests (test_checkpoint*.cpp): the fixtures, byte
// edits, the expected CheckpointError, a tiny pickle assembler for hostile inputs and the fixture
// with a scratch folder.
#pragma once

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
#include "test_util.h"

namespace defom::testing::checkpoint {

namespace fs = std::filesystem;
using defom::io::CheckpointError;
using defom::io::PyValue;
using defom::io::StateDict;

inline const std::string kFixtures = std::string(DEFOM_SOURCE_DIR) + "/tests/data/checkpoints";
inline std::string fixture(const std::string& name) { return kFixtures + "/" + name; }

inline std::string read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

inline void write_bytes(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

inline std::string dtype_name(at::ScalarType t) {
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
inline void expect_error(F&& f, const std::string& path, const std::string& needle) {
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
inline std::string tensor_dict_pickle(int64_t numel, int64_t offset,
                                      const std::vector<int64_t>& sizes,
                                      const std::vector<int64_t>& strides,
                                      const std::string& type = "FloatStorage",
                                      const std::string& key = "0") {
  Pk p;
  p.op('}').str("w").tensor(numel, offset, sizes, strides, type, key).op('s');
  return p.stop();
}

// Writes a torch.save-style zip: `pickle` as data.pkl plus the given records.
inline void write_archive(const std::string& path, const std::string& pickle,
                          const std::map<std::string, std::string>& records = {},
                          bool with_pickle = true, bool compress = false) {
  caffe2::serialize::PyTorchStreamWriter w(path);
  if (with_pickle) w.writeRecord("data.pkl", pickle.data(), pickle.size(), compress);
  for (const auto& [name, bytes] : records) {
    w.writeRecord(name, bytes.data(), bytes.size(), compress);
  }
  w.writeEndOfFile();
}

inline std::string floats_bytes(std::vector<float> v) {
  return std::string(reinterpret_cast<const char*>(v.data()), v.size() * sizeof(float));
}

class CheckpointTest : public ::testing::Test {
 protected:
  std::string tmp(const std::string& name) const { return dir_.file(name); }

  // Writes {'w': tensor} with a 4-float storage record and loads it.
  void load_tensor_pickle(const std::string& pickle, const std::string& needle,
                          const std::string& record = floats_bytes({1, 2, 3, 4})) {
    const std::string path = tmp("t.pth");
    write_archive(path, pickle, {{"data/0", record}});
    expect_error([&] { defom::io::load_pickle_file(path); }, path, needle);
  }

  defom::testing::TempDir dir_{"checkpoint"};
};

}  // namespace defom::testing::checkpoint
