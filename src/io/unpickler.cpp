// The allow-listed pickle interpreter: the opcodes a state dict or a training checkpoint uses,
// and the handful of globals it needs; every other global is refused by name.
#include <torch/torch.h>

#include <cstring>
#include <limits>
#include <unordered_map>

#include "io/checkpoint.h"
#include "io/pickle_internal.h"

namespace defom::io::detail {

namespace {

constexpr int kMaxDepth = 100;  // containers nested deeper are refused

// ------------------------------------------------------------------------------------------
// Globals the unpickler knows. Everything else is refused by name.

enum Global : int {
  kOrderedDict = 1,
  kRebuildTensorV2,
  kRebuildParameter,
  kStorageType,
  kRestoreTypeTag,  // torch.jit._pickle.restore_type_tag(value, type_str) -> value
  kBuildList,       // torch.jit._pickle.build_{int,double,bool,tensor}list(list) -> list
};

struct StorageType {
  const char* name;
  at::ScalarType dtype;
};
constexpr StorageType kStorageTypes[] = {
    {"FloatStorage", at::kFloat},   {"HalfStorage", at::kHalf}, {"BFloat16Storage", at::kBFloat16},
    {"DoubleStorage", at::kDouble}, {"LongStorage", at::kLong}, {"IntStorage", at::kInt},
    {"ShortStorage", at::kShort},   {"CharStorage", at::kChar}, {"ByteStorage", at::kByte},
    {"BoolStorage", at::kBool},
};

// ------------------------------------------------------------------------------------------
// The pickle interpreter.

using Node = PyValue::Node;
using Kind = PyValue::Kind;

class Unpickler {
 public:
  Unpickler(const std::string& path, const unsigned char* data, size_t size, StorageSource& archive)
      : path_(path), p_(data), n_(size), archive_(archive) {}

  PyValue run() {
    while (true) {
      if (pos_ >= n_) fail_at("the pickle ends without STOP (truncated)");
      op_pos_ = pos_;
      const unsigned char op = p_[pos_++];
      switch (op) {
        case 0x80: {  // PROTO
          const unsigned v = u8();
          if (v > 5) fail_at("unsupported pickle protocol " + std::to_string(v));
          break;
        }
        case 0x95:  // FRAME (protocol 4): a length hint only
          take(8);
          break;
        case '.': {  // STOP
          if (!marks_.empty() || stack_.size() != 1) {
            fail_at("STOP with " + std::to_string(stack_.size()) + " values and " +
                    std::to_string(marks_.size()) + " marks on the stack");
          }
          PyValue result = stack_.back();
          const Node* node = PyValueAccess::node(result);
          if (node != nullptr && (node->internal != Node::Internal::kNone || node->opaque)) {
            fail_at("the pickle's result contains a bare class or storage object");
          }
          return result;
        }
        case '(':  // MARK
          marks_.push_back(stack_.size());
          break;
        case '0':  // POP
          pop();
          break;
        case '1':  // POP_MARK
          pop_mark();
          break;
        case '2':  // DUP
          push(top());
          break;
        case 'N':  // NONE
          push(PyValue());
          break;
        case 0x88:  // NEWTRUE
          push(PyValue::boolean(true));
          break;
        case 0x89:  // NEWFALSE
          push(PyValue::boolean(false));
          break;
        case 'K':  // BININT1
          push(PyValue::integer(u8()));
          break;
        case 'M':  // BININT2
          push(PyValue::integer(static_cast<int64_t>(le(take(2), 2))));
          break;
        case 'J':  // BININT
          push(PyValue::integer(static_cast<int32_t>(static_cast<uint32_t>(le(take(4), 4)))));
          break;
        case 0x8a:  // LONG1
          push(PyValue::integer(long_bytes(u8())));
          break;
        case 0x8b:  // LONG4
          push(PyValue::integer(long_bytes(le(take(4), 4))));
          break;
        case 'G': {  // BINFLOAT (big-endian IEEE double)
          const unsigned char* b = take(8);
          uint64_t bits = 0;
          for (int i = 0; i < 8; ++i) bits = (bits << 8) | b[i];
          double d;
          std::memcpy(&d, &bits, sizeof d);
          push(PyValue::floating(d));
          break;
        }
        case 'X':  // BINUNICODE
          push(PyValue::string(text(le(take(4), 4))));
          break;
        case 0x8c:  // SHORT_BINUNICODE
          push(PyValue::string(text(u8())));
          break;
        case 0x8d:  // BINUNICODE8
          push(PyValue::string(text(le(take(8), 8))));
          break;
        case ']':  // EMPTY_LIST
          push(PyValueAccess::container(Kind::List));
          break;
        case '}':  // EMPTY_DICT
          push(PyValueAccess::container(Kind::Dict));
          break;
        case ')':  // EMPTY_TUPLE
          push(PyValueAccess::container(Kind::Tuple));
          break;
        case 'l':  // LIST
          push(make_sequence(Kind::List, pop_mark()));
          break;
        case 't':  // TUPLE
          push(make_sequence(Kind::Tuple, pop_mark()));
          break;
        case 0x85:    // TUPLE1
        case 0x86:    // TUPLE2
        case 0x87: {  // TUPLE3
          const size_t k = op - 0x84u;
          if (stack_.size() < mark_base() + k) underflow();
          PyValue::Items items(std::make_move_iterator(stack_.end() - k),
                               std::make_move_iterator(stack_.end()));
          stack_.resize(stack_.size() - k);
          push(make_sequence(Kind::Tuple, std::move(items)));
          break;
        }
        case 'd': {  // DICT
          PyValue d = PyValueAccess::container(Kind::Dict);
          set_items(d, pop_mark());
          push(std::move(d));
          break;
        }
        case 'a': {  // APPEND
          PyValue v = pop();
          append(top(), {std::move(v)});
          break;
        }
        case 'e': {  // APPENDS
          PyValue::Items items = pop_mark();
          append(top(), std::move(items));
          break;
        }
        case 's': {  // SETITEM
          PyValue v = pop();
          PyValue k = pop();
          set_items(top(), {std::move(k), std::move(v)});
          break;
        }
        case 'u': {  // SETITEMS
          PyValue::Items items = pop_mark();
          set_items(top(), std::move(items));
          break;
        }
        case 'q':  // BINPUT
          memo_[u8()] = top();
          break;
        case 'r':  // LONG_BINPUT
          memo_[le(take(4), 4)] = top();
          break;
        case 0x94: {  // MEMOIZE
          const uint64_t index = memo_.size();
          memo_[index] = top();
          break;
        }
        case 'h':  // BINGET
          push(memo_get(u8()));
          break;
        case 'j':  // LONG_BINGET
          push(memo_get(le(take(4), 4)));
          break;
        case 'c': {  // GLOBAL
          std::string module = line();
          std::string name = line();
          push(make_global(module, name));
          break;
        }
        case 0x93: {  // STACK_GLOBAL
          PyValue name = pop();
          PyValue module = pop();
          if (name.kind() != Kind::String || module.kind() != Kind::String) {
            fail_at("STACK_GLOBAL needs two strings");
          }
          push(make_global(module.to_string(), name.to_string()));
          break;
        }
        case 'R': {  // REDUCE
          PyValue args = pop();
          PyValue callable = pop();
          push(call(callable, args));
          break;
        }
        case 0x81: {  // NEWOBJ
          PyValue args = pop();
          PyValue cls = pop();
          const Node* c = PyValueAccess::node(cls);
          if (c == nullptr || c->internal != Node::Internal::kGlobal || c->global != kOrderedDict ||
              args.kind() != Kind::Tuple || !args.items().empty()) {
            fail_at("NEWOBJ is only supported for collections.OrderedDict()");
          }
          push(PyValueAccess::container(Kind::Dict));
          break;
        }
        case 'b':  // BUILD
          build();
          break;
        case 'Q':  // BINPERSID
          push(persistent_load(pop()));
          break;
        default: {
          char buf[64];
          std::snprintf(buf, sizeof buf, "unsupported pickle opcode 0x%02x", op);
          fail_at(buf);
        }
      }
    }
  }

 private:
  [[noreturn]] void fail_at(const std::string& msg) const {
    fail(path_, msg + " (data.pkl offset " + std::to_string(op_pos_) + ")");
  }
  [[noreturn]] void underflow() const { fail_at("pickle stack underflow"); }

  const unsigned char* take(uint64_t k) {
    if (k > n_ - pos_) {
      fail_at("the pickle is truncated (an operand needs " + std::to_string(k) + " bytes, " +
              std::to_string(n_ - pos_) + " left)");
    }
    const unsigned char* p = p_ + pos_;
    pos_ += static_cast<size_t>(k);
    return p;
  }
  unsigned u8() { return *take(1); }
  std::string text(uint64_t k) {
    const unsigned char* p = take(k);
    return std::string(reinterpret_cast<const char*>(p), static_cast<size_t>(k));
  }
  std::string line() {
    size_t end = pos_;
    while (end < n_ && end - pos_ < 256 && p_[end] != '\n') ++end;
    if (end >= n_ || p_[end] != '\n') fail_at("bad GLOBAL operand");
    std::string s(reinterpret_cast<const char*>(p_ + pos_), end - pos_);
    pos_ = end + 1;
    return s;
  }
  int64_t long_bytes(uint64_t k) {
    if (k > 8) fail_at("integer of " + std::to_string(k) + " bytes does not fit in 64 bits");
    const unsigned char* b = take(k);
    if (k == 0) return 0;
    uint64_t v = le(b, static_cast<int>(k));
    if (k < 8 && (b[k - 1] & 0x80)) v |= ~uint64_t{0} << (8 * k);  // sign-extend
    return static_cast<int64_t>(v);
  }

  size_t mark_base() const { return marks_.empty() ? 0 : marks_.back(); }
  void push(PyValue v) { stack_.push_back(std::move(v)); }
  PyValue pop() {
    if (stack_.size() <= mark_base()) underflow();
    PyValue v = std::move(stack_.back());
    stack_.pop_back();
    return v;
  }
  PyValue& top() {
    if (stack_.size() <= mark_base()) underflow();
    return stack_.back();
  }
  PyValue::Items pop_mark() {
    if (marks_.empty()) fail_at("pickle opcode needs a MARK, but there is none");
    const size_t base = marks_.back();
    marks_.pop_back();
    PyValue::Items items(std::make_move_iterator(stack_.begin() + static_cast<ptrdiff_t>(base)),
                         std::make_move_iterator(stack_.end()));
    stack_.resize(base);
    return items;
  }
  PyValue memo_get(uint64_t i) {
    auto it = memo_.find(i);
    if (it == memo_.end()) fail_at("memo index " + std::to_string(i) + " out of range");
    return it->second;
  }

  // Records `child` as stored inside `parent`: seals it (so no cycles or later mutation can
  // change depths) and propagates depth and opacity.
  void adopt(Node& parent, const PyValue& child) {
    Node* c = PyValueAccess::node(child);
    if (c == nullptr) return;
    c->sealed = true;
    if (c->internal != Node::Internal::kNone) {
      parent.opaque = true;
      return;
    }
    parent.opaque = parent.opaque || c->opaque;
    parent.depth = std::max(parent.depth, c->depth + 1);
    if (parent.depth > kMaxDepth) {
      fail_at("containers nested more than " + std::to_string(kMaxDepth) + " deep");
    }
  }
  void check_mutable(const Node& n) const {
    if (n.sealed) {
      fail_at(
          "the pickle modifies a container after storing it elsewhere (or in itself); "
          "torch.save never does that");
    }
  }

  PyValue make_sequence(Kind kind, PyValue::Items items) {
    PyValue v = PyValueAccess::container(kind);
    Node& n = *PyValueAccess::node(v);
    for (const PyValue& it : items) adopt(n, it);
    n.items = std::move(items);
    return v;
  }

  void append(PyValue& target, PyValue::Items items) {
    if (target.kind() != Kind::List) fail_at(std::string("APPEND to a ") + target.type_name());
    Node& n = *PyValueAccess::node(target);
    for (const PyValue& it : items) adopt(n, it);
    check_mutable(n);
    for (PyValue& it : items) n.items.push_back(std::move(it));
  }

  void set_items(PyValue& target, PyValue::Items kv) {
    if (target.kind() != Kind::Dict) fail_at(std::string("SETITEM on a ") + target.type_name());
    if (kv.size() % 2 != 0) fail_at("SETITEMS with an odd number of values");
    Node& n = *PyValueAccess::node(target);
    for (const PyValue& it : kv) adopt(n, it);
    check_mutable(n);
    for (size_t i = 0; i < kv.size(); i += 2) {
      PyValue& key = kv[i];
      size_t* slot = nullptr;
      size_t fresh = n.dict.size();
      if (key.kind() == Kind::String) {
        slot = &n.str_index.emplace(key.to_string(), fresh).first->second;
      } else if (key.kind() == Kind::Int) {
        slot = &n.int_index.emplace(key.to_int(), fresh).first->second;
      } else {
        fail_at(std::string("unsupported dict key of type ") + key.type_name());
      }
      if (*slot == fresh) {
        n.dict.emplace_back(std::move(key), std::move(kv[i + 1]));
      } else {
        n.dict[*slot].second = std::move(kv[i + 1]);
      }
    }
  }

  PyValue make_global(const std::string& module, const std::string& name) {
    auto node = std::make_shared<Node>();
    node->internal = Node::Internal::kGlobal;
    node->global_name = module + "." + name;
    if (module == "collections" && name == "OrderedDict") {
      node->global = kOrderedDict;
    } else if (module == "torch._utils" && name == "_rebuild_tensor_v2") {
      node->global = kRebuildTensorV2;
    } else if (module == "torch._utils" && name == "_rebuild_parameter") {
      node->global = kRebuildParameter;
    } else if (module == "torch.jit._pickle" && name == "restore_type_tag") {
      node->global = kRestoreTypeTag;
    } else if (module == "torch.jit._pickle" &&
               (name == "build_intlist" || name == "build_doublelist" || name == "build_boollist" ||
                name == "build_tensorlist")) {
      node->global = kBuildList;
    } else if (module == "torch") {
      for (const StorageType& st : kStorageTypes) {
        if (name == st.name) {
          node->global = kStorageType;
          node->dtype = st.dtype;
        }
      }
    }
    if (node->global == 0) {
      std::string hint;
      if (module.compare(0, 9, "__torch__") == 0) {
        hint = "; this looks like a TorchScript module (torch.jit.save), not a torch.save file";
      }
      fail_at("refusing to load global " + quote(node->global_name) +
              " (only tensors and containers are allowed" + hint + ")");
    }
    return PyValueAccess::internal(std::move(node));
  }

  PyValue persistent_load(const PyValue& pid) {
    // ('storage', torch.<T>Storage, key, location, numel)
    if (pid.kind() != Kind::Tuple || pid.items().size() != 5) {
      fail_at("unsupported persistent id (expected a 5-tuple describing a storage)");
    }
    const PyValue::Items& it = pid.items();
    const Node* type = PyValueAccess::node(it[1]);
    if (it[0].kind() != Kind::String || it[0].to_string() != "storage" || type == nullptr ||
        type->internal != Node::Internal::kGlobal || type->global != kStorageType ||
        (it[2].kind() != Kind::String && it[2].kind() != Kind::Int) ||
        it[3].kind() != Kind::String || it[4].kind() != Kind::Int) {
      fail_at("malformed storage reference");
    }
    std::string key =
        it[2].kind() == Kind::Int ? std::to_string(it[2].to_int()) : it[2].to_string();
    if (key.empty() || key.size() > 64 ||
        key.find_first_of(std::string("/\\\0", 3)) != std::string::npos) {
      fail_at("bad storage key " + quote(key));
    }
    if (it[4].to_int() < 0) fail_at("negative storage size " + std::to_string(it[4].to_int()));
    auto node = std::make_shared<Node>();
    node->internal = Node::Internal::kStorage;
    node->dtype = type->dtype;
    node->storage_key = std::move(key);
    node->storage_numel = it[4].to_int();
    return PyValueAccess::internal(std::move(node));
  }

  std::vector<int64_t> int_tuple(const PyValue& v, const char* what) {
    if (v.kind() != Kind::Tuple) fail_at(std::string("tensor ") + what + " is not a tuple");
    std::vector<int64_t> out;
    for (const PyValue& x : v.items()) {
      if (x.kind() != Kind::Int) fail_at(std::string("tensor ") + what + " holds a non-integer");
      out.push_back(x.to_int());
    }
    return out;
  }

  static bool empty_or_none(const PyValue& v) {
    return v.is_none() || ((v.kind() == Kind::Dict || v.kind() == Kind::Tuple) && v.size() == 0);
  }

  PyValue call(const PyValue& callable, const PyValue& args) {
    const Node* g = PyValueAccess::node(callable);
    if (g == nullptr || g->internal != Node::Internal::kGlobal) {
      fail_at(std::string("REDUCE on a ") + callable.type_name() + ", which is not callable");
    }
    if (args.kind() != Kind::Tuple) fail_at("REDUCE arguments are not a tuple");
    const PyValue::Items& a = args.items();
    switch (g->global) {
      case kOrderedDict:
        if (!a.empty()) fail_at("collections.OrderedDict with arguments is not supported");
        return PyValueAccess::container(Kind::Dict);
      case kRebuildTensorV2: {
        // (storage, storage_offset, size, stride, requires_grad, backward_hooks[, metadata])
        if (a.size() != 6 && a.size() != 7) fail_at("_rebuild_tensor_v2 expects 6 or 7 arguments");
        const Node* st = PyValueAccess::node(a[0]);
        if (st == nullptr || st->internal != Node::Internal::kStorage) {
          fail_at("_rebuild_tensor_v2: first argument is not a storage");
        }
        if (a[1].kind() != Kind::Int || a[4].kind() != Kind::Bool) {
          fail_at("_rebuild_tensor_v2: bad arguments");
        }
        if (a[5].kind() != Kind::Dict && !a[5].is_none()) {
          fail_at("_rebuild_tensor_v2: bad backward hooks");
        }
        if (a.size() == 7 && a[6].kind() != Kind::Dict && !a[6].is_none()) {
          fail_at("_rebuild_tensor_v2: bad metadata");
        }
        return PyValue::tensor(archive_.rebuild(*st, a[1].to_int(), int_tuple(a[2], "size"),
                                                int_tuple(a[3], "stride")));
      }
      case kRebuildParameter:
        // (data, requires_grad, backward_hooks)
        if (a.size() != 3 || !a[0].is_tensor() || a[1].kind() != Kind::Bool ||
            (a[2].kind() != Kind::Dict && !a[2].is_none())) {
          fail_at("_rebuild_parameter: bad arguments");
        }
        return a[0];
      case kRestoreTypeTag:
        if (a.size() != 2 || a[1].kind() != Kind::String)
          fail_at("restore_type_tag: bad arguments");
        return a[0];
      case kBuildList:
        if (a.size() != 1 || a[0].kind() != Kind::List) fail_at("build_*list: bad arguments");
        return a[0];
      default:
        fail_at("refusing to call " + quote(g->global_name));
    }
  }

  void build() {
    PyValue state = pop();
    PyValue& target = top();
    // Module.state_dict() returns an OrderedDict carrying a `_metadata` attribute (plain data:
    // module versions), restored through BUILD; it is accepted and dropped. Nothing else may
    // carry object state.
    if (target.kind() == Kind::Dict && (state.is_none() || state.kind() == Kind::Dict)) {
      adopt(*PyValueAccess::node(target), state);  // depth and opacity checks only
      return;
    }
    if (target.is_tensor() && empty_or_none(state)) return;
    fail_at(std::string("BUILD with a ") + state.type_name() + " state on a " + target.type_name() +
            " (object state is not supported)");
  }

  const std::string& path_;
  const unsigned char* p_;
  size_t n_;
  size_t pos_ = 0;
  size_t op_pos_ = 0;
  StorageSource& archive_;
  std::vector<PyValue> stack_;
  std::vector<size_t> marks_;
  std::unordered_map<uint64_t, PyValue> memo_;
};

}  // namespace

PyValue unpickle(const std::string& path, const unsigned char* data, size_t size,
                 StorageSource& storages) {
  return Unpickler(path, data, size, storages).run();
}

}  // namespace defom::io::detail
