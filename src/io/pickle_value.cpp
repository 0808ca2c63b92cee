// PyValue, the unpickled object tree, and the messages the loader's parts share.
#include <cstdio>
#include <string>

#include "io/checkpoint.h"
#include "io/pickle_internal.h"

namespace defom::io {

namespace detail {

[[noreturn]] void fail(const std::string& path, const std::string& msg) {
  throw CheckpointError(path + ": " + msg);
}

std::string quote(const std::string& s) {
  std::string out = "'";
  for (char c : s.substr(0, 200)) {
    const auto u = static_cast<unsigned char>(c);
    if (u < 0x20 || u == 0x7f) {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\x%02x", u);
      out += buf;
    } else {
      out += c;
    }
  }
  if (s.size() > 200) out += "...";
  return out + "'";
}

}  // namespace detail

PyValue PyValue::boolean(bool v) {
  PyValue p;
  p.kind_ = Kind::Bool;
  p.int_ = v ? 1 : 0;
  return p;
}
PyValue PyValue::integer(int64_t v) {
  PyValue p;
  p.kind_ = Kind::Int;
  p.int_ = v;
  return p;
}
PyValue PyValue::floating(double v) {
  PyValue p;
  p.kind_ = Kind::Float;
  p.float_ = v;
  return p;
}
PyValue PyValue::string(std::string v) {
  PyValue p;
  p.kind_ = Kind::String;
  p.str_ = std::make_shared<const std::string>(std::move(v));
  return p;
}
PyValue PyValue::tensor(at::Tensor v) {
  PyValue p;
  p.kind_ = Kind::Tensor;
  p.tensor_ = std::move(v);
  return p;
}

const char* PyValue::type_name() const {
  switch (kind_) {
    case Kind::None:
      return "None";
    case Kind::Bool:
      return "bool";
    case Kind::Int:
      return "int";
    case Kind::Float:
      return "float";
    case Kind::String:
      return "str";
    case Kind::List:
      return "list";
    case Kind::Tuple:
      return "tuple";
    case Kind::Dict:
      return "dict";
    case Kind::Tensor:
      return "Tensor";
  }
  return "?";
}

namespace {
[[noreturn]] void wrong_kind(const PyValue& v, const char* wanted) {
  throw CheckpointError(std::string("PyValue: expected ") + wanted + ", got " + v.type_name());
}
}  // namespace

bool PyValue::to_bool() const {
  if (kind_ != Kind::Bool) wrong_kind(*this, "bool");
  return int_ != 0;
}
int64_t PyValue::to_int() const {
  if (kind_ != Kind::Int) wrong_kind(*this, "int");
  return int_;
}
double PyValue::to_float() const {
  if (kind_ == Kind::Int) return static_cast<double>(int_);
  if (kind_ != Kind::Float) wrong_kind(*this, "float");
  return float_;
}
const std::string& PyValue::to_string() const {
  if (kind_ != Kind::String) wrong_kind(*this, "str");
  return *str_;
}
const at::Tensor& PyValue::to_tensor() const {
  if (kind_ != Kind::Tensor) wrong_kind(*this, "Tensor");
  return tensor_;
}
const PyValue::Items& PyValue::items() const {
  if (kind_ != Kind::List && kind_ != Kind::Tuple) wrong_kind(*this, "list or tuple");
  return node_->items;
}
const PyValue::DictItems& PyValue::dict_items() const {
  if (kind_ != Kind::Dict) wrong_kind(*this, "dict");
  return node_->dict;
}
size_t PyValue::size() const {
  if (kind_ == Kind::Dict) return node_->dict.size();
  return items().size();
}
const PyValue* PyValue::find(const std::string& key) const {
  if (kind_ != Kind::Dict) return nullptr;
  auto it = node_->str_index.find(key);
  return it == node_->str_index.end() ? nullptr : &node_->dict[it->second].second;
}
const PyValue* PyValue::find(int64_t key) const {
  if (kind_ != Kind::Dict) return nullptr;
  auto it = node_->int_index.find(key);
  return it == node_->int_index.end() ? nullptr : &node_->dict[it->second].second;
}

}  // namespace defom::io
