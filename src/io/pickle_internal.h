// Internal to the torch.save reader and writer (io/pickle_value.cpp, io/unpickler.cpp,
// io/torch_zip.cpp, io/checkpoint.cpp): PyValue's container payload and what the unpickler and
// the zip archive share. Not part of the public interface (io/checkpoint.h).
#pragma once

#include <ATen/core/Tensor.h>
#include <ATen/core/ivalue.h>

#include <cstdint>
#include <memory>
#include <string>
#include <unordered_map>
#include <vector>

#include "io/checkpoint.h"

namespace defom::io {

struct PyValue::Node {
  enum class Internal : uint8_t { kNone, kGlobal, kStorage };
  Internal internal = Internal::kNone;
  PyValue::Items items;     // List, Tuple
  PyValue::DictItems dict;  // Dict
  std::unordered_map<std::string, size_t> str_index;
  std::unordered_map<int64_t, size_t> int_index;
  bool sealed = false;  // stored inside another container: no longer mutable
  bool opaque = false;  // an interpreter-internal object is reachable from here
  int depth = 1;        // 1 + deepest child container
  // Internal::kGlobal
  int global = 0;
  std::string global_name;
  at::ScalarType dtype = at::kFloat;  // storage types
  // Internal::kStorage (also uses dtype)
  std::string storage_key;
  int64_t storage_numel = 0;
};

// Constructs the values PyValue's public interface does not offer.
class PyValueAccess {
 public:
  static PyValue container(PyValue::Kind kind) {
    PyValue v;
    v.kind_ = kind;
    v.node_ = std::make_shared<PyValue::Node>();
    return v;
  }
  static PyValue internal(std::shared_ptr<PyValue::Node> node) {
    PyValue v;  // kind None; never escapes load_pickle_file (see Node::opaque)
    v.node_ = std::move(node);
    return v;
  }
  static PyValue::Node* node(const PyValue& v) { return v.node_.get(); }
};

namespace detail {

// Throws CheckpointError("<path>: <msg>").
[[noreturn]] void fail(const std::string& path, const std::string& msg);
// `s` in quotes for messages: control bytes escaped, cut after 200 characters.
std::string quote(const std::string& s);

inline bool mul_ok(int64_t a, int64_t b, int64_t* out) {
  return !__builtin_mul_overflow(a, b, out);
}
inline bool add_ok(int64_t a, int64_t b, int64_t* out) {
  return !__builtin_add_overflow(a, b, out);
}

// Little-endian unsigned integer of n bytes (zip fields, pickle operands).
inline uint64_t le(const unsigned char* p, int n) {
  uint64_t v = 0;
  for (int i = n - 1; i >= 0; --i) v = (v << 8) | p[i];
  return v;
}

// Where the unpickler's tensors come from: the storage records of the archive.
class StorageSource {
 public:
  virtual ~StorageSource() = default;
  // Rebuilds a tensor: storage `storage` (dtype, key, element count), view geometry.
  virtual at::Tensor rebuild(const PyValue::Node& storage, int64_t offset,
                             const std::vector<int64_t>& sizes,
                             const std::vector<int64_t>& strides) = 0;
};

// An open, checked torch.save zip archive (io/torch_zip.cpp).
class TorchArchive : public StorageSource {
 public:
  // The pickle's bytes (record "data.pkl").
  virtual std::shared_ptr<at::DataPtr> read_pickle(size_t* size) = 0;
};

// Opens the torch.save file `path` and checks its zip structure; CheckpointError otherwise.
std::unique_ptr<TorchArchive> open_torch_archive(const std::string& path);

// Runs the allow-listed pickle interpreter over `data` (io/unpickler.cpp).
PyValue unpickle(const std::string& path, const unsigned char* data, size_t size,
                 StorageSource& storages);

// Pickles `value` with LibTorch's pickler and writes it as a torch.save zip, atomically.
void write_torch_file(const std::string& path, const c10::IValue& value);

}  // namespace detail
}  // namespace defom::io
