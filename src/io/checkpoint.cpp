#include "io/checkpoint.h"

#include <c10/util/Exception.h>
#include <torch/torch.h>

#include <algorithm>
#include <new>

#include "io/pickle_internal.h"

namespace defom::io {

using detail::fail;
using detail::quote;
using Kind = PyValue::Kind;

namespace {

StateDict to_state_dict(const std::string& path, const PyValue& dict, const std::string& where) {
  StateDict sd;
  sd.reserve(dict.size());
  for (const auto& kv : dict.dict_items()) {
    if (kv.first.kind() != Kind::String) {
      fail(path, where + "has the non-string key " + std::to_string(kv.first.to_int()));
    }
    const std::string& key = kv.first.to_string();
    if (!kv.second.is_tensor()) {
      fail(path,
           where + "entry " + quote(key) + " is a " + kv.second.type_name() + ", not a tensor");
    }
    sd.emplace_back(key, kv.second.to_tensor());
  }
  return sd;
}

}  // namespace

// ------------------------------------------------------------------------------------------
// Public functions

PyValue load_pickle_file(const std::string& path) {
  const auto archive = detail::open_torch_archive(path);
  size_t size = 0;
  std::shared_ptr<at::DataPtr> pickle = archive->read_pickle(&size);
  try {
    return detail::unpickle(path, static_cast<const unsigned char*>(pickle->get()), size, *archive);
  } catch (const CheckpointError& e) {
    const std::string msg = e.what();
    if (msg.compare(0, path.size(), path) != 0) fail(path, msg);
    throw;
  } catch (const c10::Error& e) {
    fail(path, std::string("cannot rebuild a tensor: ") + e.what_without_backtrace());
  } catch (const std::bad_alloc&) {
    fail(path, "out of memory while loading");
  }
}

StateDict load_state_dict(const std::string& path) {
  const PyValue root = load_pickle_file(path);
  if (!root.is_dict()) fail(path, std::string("holds a ") + root.type_name() + ", not a dict");
  const PyValue* sd = &root;
  std::string where;
  for (const char* wrapper : {"model", "state_dict"}) {
    const PyValue* inner = root.find(wrapper);
    if (inner != nullptr && inner->is_dict()) {
      sd = inner;
      where = std::string("state dict '") + wrapper + "': ";
      break;
    }
  }
  StateDict out = to_state_dict(path, *sd, where);
  const std::string prefix = "module.";
  const bool all_prefixed =
      !out.empty() && std::all_of(out.begin(), out.end(), [&](const auto& kv) {
        return kv.first.compare(0, prefix.size(), prefix) == 0;
      });
  if (all_prefixed) {
    for (auto& kv : out) kv.first.erase(0, prefix.size());
  }
  return out;
}

StateDict read_tensor_file(const std::string& path) {
  const PyValue root = load_pickle_file(path);
  if (!root.is_dict()) fail(path, std::string("holds a ") + root.type_name() + ", not a dict");
  return to_state_dict(path, root, "");
}

const at::Tensor* find_tensor(const StateDict& sd, const std::string& key) {
  for (const auto& kv : sd) {
    if (kv.first == key) return &kv.second;
  }
  return nullptr;
}

void save_state_dict(const std::string& path, const StateDict& sd) {
  c10::Dict<std::string, at::Tensor> dict;
  for (const auto& [key, tensor] : sd) {
    if (!tensor.defined()) fail(path, "cannot save entry " + quote(key) + ": undefined tensor");
    if (tensor.layout() != at::kStrided) {
      fail(path, "cannot save entry " + quote(key) + ": only dense tensors are supported");
    }
    at::Tensor t = tensor.detach();
    if (!t.device().is_cpu()) t = t.cpu();
    // Store each tensor compactly: a view would otherwise drag its whole storage along.
    const bool compact = t.is_contiguous() && t.storage_offset() == 0 &&
                         t.storage().nbytes() == static_cast<size_t>(t.numel()) * t.element_size();
    if (!compact) t = t.clone(at::MemoryFormat::Contiguous);
    if (!dict.insert(key, t).second) fail(path, "cannot save: duplicate key " + quote(key));
  }
  detail::write_torch_file(path, c10::IValue(dict));
}

void save_pickle(const std::string& path, const c10::IValue& value) {
  detail::write_torch_file(path, value);
}

}  // namespace defom::io
