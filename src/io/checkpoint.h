// Safe reading (and writing) of PyTorch `torch.save` files without Python.
//
// A `torch.save` file (PyTorch >= 1.6) is a zip archive holding `<archive>/data.pkl` (a
// pickle, protocol 2 by default), one `<archive>/data/<key>` record per tensor storage and
// `<archive>/version`. LibTorch's own `torch::pickle_load` cannot read an
// `collections.OrderedDict` (what `Module.state_dict()` returns), so this module carries a
// small pickle interpreter of its own. Its parts: PyValue (io/pickle_value.cpp), the allow-listed
// interpreter (io/unpickler.cpp), the zip container reader and writer (io/torch_zip.cpp), and
// the state-dict functions below (io/checkpoint.cpp).
//
// Loading never executes code: the interpreter knows the handful of globals a state dict or a
// training checkpoint needs (collections.OrderedDict, torch._utils._rebuild_tensor_v2 /
// _rebuild_parameter, the torch.*Storage types, and the identity helpers of
// torch.jit._pickle that LibTorch's pickler emits) and refuses every other global by name.
// Hostile or damaged files are refused with a CheckpointError whose message starts with the
// file path: nothing is allocated beyond what the file's own byte count implies (claimed
// sizes are checked against the zip records before anything is read), and every length,
// index, offset and stride is checked.
//
// Tensors come back on the CPU with the recorded dtype, shape and values, contiguous, each
// owning its memory (views that shared one storage in Python become independent tensors);
// `requires_grad` is not restored. Legacy (non-zip) files are refused with a message that
// says how to convert them.
#pragma once

#include <ATen/core/Tensor.h>
#include <ATen/core/ivalue.h>

#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace defom::io {

// Every failure of this module; what() starts with the file path.
class CheckpointError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// One value of the unpickled object tree. Copies are cheap (containers, strings and tensors
// are shared, as in Python).
class PyValue {
 public:
  enum class Kind { None, Bool, Int, Float, String, List, Tuple, Dict, Tensor };
  using Items = std::vector<PyValue>;
  // Dict entries in insertion order; keys are String or Int values.
  using DictItems = std::vector<std::pair<PyValue, PyValue>>;

  PyValue() = default;  // None
  static PyValue boolean(bool v);
  static PyValue integer(int64_t v);
  static PyValue floating(double v);
  static PyValue string(std::string v);
  static PyValue tensor(at::Tensor v);

  Kind kind() const { return kind_; }
  // Python's name of the kind: "None", "bool", "int", "float", "str", "list", "tuple", "dict",
  // "Tensor".
  const char* type_name() const;
  bool is_none() const { return kind_ == Kind::None; }
  bool is_dict() const { return kind_ == Kind::Dict; }
  bool is_tensor() const { return kind_ == Kind::Tensor; }

  // Accessors; each throws CheckpointError when the kind does not match.
  bool to_bool() const;
  int64_t to_int() const;
  double to_float() const;  // Float, or Int converted
  const std::string& to_string() const;
  const at::Tensor& to_tensor() const;
  const Items& items() const;           // List or Tuple
  const DictItems& dict_items() const;  // Dict
  size_t size() const;                  // List, Tuple or Dict

  // Dict lookup; nullptr when the key is absent (or this is not a dict).
  const PyValue* find(const std::string& key) const;
  const PyValue* find(int64_t key) const;

  struct Node;  // container payload (defined in io/pickle_internal.h)

 private:
  friend class PyValueAccess;
  Kind kind_ = Kind::None;
  int64_t int_ = 0;  // Bool and Int
  double float_ = 0.0;
  std::shared_ptr<const std::string> str_;
  at::Tensor tensor_;
  std::shared_ptr<Node> node_;  // List, Tuple, Dict (and interpreter-internal objects)
};

// Name -> tensor in file order.
using StateDict = std::vector<std::pair<std::string, at::Tensor>>;

// Unpickles the data.pkl of the torch.save file `path` into a value tree.
PyValue load_pickle_file(const std::string& path);

// A model state dict: the file holds a dict name -> tensor, or a dict whose "model" (else
// "state_dict") entry is one (a training checkpoint; other entries are ignored). A leading
// "module." is stripped from every key when all keys carry it (nn.DataParallel). A
// non-tensor entry inside the state dict is an error naming its key.
StateDict load_state_dict(const std::string& path);

// Any torch.save'd dict name -> tensor, as is (no unwrapping, no prefix stripping).
StateDict read_tensor_file(const std::string& path);

// Finds `key` in `sd`; nullptr when absent.
const at::Tensor* find_tensor(const StateDict& sd, const std::string& key);

// Writes `sd` as a torch.save-compatible zip (Python's torch.load returns a dict name ->
// tensor; load_state_dict/read_tensor_file read it back). Tensors are moved to the CPU and
// stored compactly. Keys must be unique. The file is written atomically (temporary file in
// the same directory, then rename); errors name `path`.
void save_state_dict(const std::string& path, const StateDict& sd);

// Writes any IValue LibTorch can pickle (dicts, lists, tuples, strings, numbers, tensors) the
// same way (torch::pickle_save, atomically). load_pickle_file and Python's torch.load read it.
void save_pickle(const std::string& path, const c10::IValue& value);

}  // namespace defom::io
