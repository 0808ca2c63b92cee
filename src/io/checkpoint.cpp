#include "io/checkpoint.h"

#include <caffe2/serialize/inline_container.h>
#include <torch/csrc/jit/serialization/pickle.h>
#include <torch/torch.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <unordered_map>

#include "util/atomic_file.h"

namespace defom::io {

namespace {

constexpr int kMaxDepth = 100;                        // containers nested deeper are refused
constexpr size_t kMaxPickleBytes = size_t{64} << 20;  // data.pkl larger than this is refused
constexpr size_t kMaxDims = 64;                       // tensor rank limit
constexpr uint64_t kCloneSlack = uint64_t{16} << 20;  // see Archive::clone_budget_
constexpr uint64_t kCloneFactor = 4;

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

bool mul_ok(int64_t a, int64_t b, int64_t* out) { return !__builtin_mul_overflow(a, b, out); }
bool add_ok(int64_t a, int64_t b, int64_t* out) { return !__builtin_add_overflow(a, b, out); }

}  // namespace

// ------------------------------------------------------------------------------------------
// PyValue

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

namespace {

// ------------------------------------------------------------------------------------------
// The zip container.
//
// PyTorchStreamReader (miniz) allocates a record's size as written in the zip's central
// directory before it reads it, so before handing the file to it we walk the central
// directory ourselves and check that every record is stored uncompressed (torch.save never
// compresses) and lies inside the file. Afterwards no record can be larger than the file.

struct ZipRecord {
  uint64_t data_offset = 0;
  uint64_t size = 0;
};

uint64_t le(const unsigned char* p, int n) {
  uint64_t v = 0;
  for (int i = n - 1; i >= 0; --i) v = (v << 8) | p[i];
  return v;
}

class ZipIndex {
 public:
  // Reads the central directory of the open file `in` (only during construction).
  ZipIndex(const std::string& path, std::ifstream& in, uint64_t file_size)
      : path_(path), in_(&in), file_size_(file_size) {
    scan();
    in_ = nullptr;
  }
  const std::string& archive() const { return archive_; }
  // Records under "<archive>/", by the name relative to it.
  const std::unordered_map<std::string, ZipRecord>& records() const { return records_; }
  const ZipRecord* find(const std::string& rel) const {
    auto it = records_.find(rel);
    return it == records_.end() ? nullptr : &it->second;
  }

 private:
  std::string read_at(uint64_t off, uint64_t n, const char* what) {
    if (off > file_size_ || n > file_size_ - off) {
      fail(path_, std::string("corrupt zip archive: ") + what + " lies past the end of the file");
    }
    std::string buf(static_cast<size_t>(n), '\0');
    in_->clear();
    in_->seekg(static_cast<std::streamoff>(off));
    in_->read(buf.data(), static_cast<std::streamsize>(n));
    if (!*in_ || static_cast<uint64_t>(in_->gcount()) != n) {
      fail(path_, std::string("read error while reading the zip ") + what);
    }
    return buf;
  }

  void scan() {
    constexpr uint64_t kEocd = 22;
    if (file_size_ < kEocd) {
      fail(path_, "not a complete zip archive (" + std::to_string(file_size_) +
                      " bytes; the file is truncated)");
    }
    const uint64_t tail_len = std::min<uint64_t>(file_size_, kEocd + 0xffff);
    const std::string tail = read_at(file_size_ - tail_len, tail_len, "end record");
    const auto* t = reinterpret_cast<const unsigned char*>(tail.data());
    // The end record and the zip64 records are chosen exactly as miniz (PyTorchStreamReader's
    // zip reader) chooses them, so that what is checked here is what it reads: the last
    // signature with 22 bytes after it, and the zip64 end record whenever a zip64 locator sits
    // right before the end record (whether or not any field is saturated). Before, a valid
    // 32-bit directory could hide the zip64 one miniz used (found by fuzz/fuzz_checkpoint_zip).
    int64_t found = -1;
    for (int64_t i = static_cast<int64_t>(tail_len - kEocd); i >= 0; --i) {
      if (t[i] == 'P' && t[i + 1] == 'K' && t[i + 2] == 5 && t[i + 3] == 6) {
        found = i;
        break;
      }
    }
    if (found < 0) {
      fail(path_,
           "not a complete zip archive (no end-of-central-directory record; the file is "
           "truncated or damaged)");
    }
    const unsigned char* e = t + found;
    const uint64_t eocd_pos = file_size_ - tail_len + static_cast<uint64_t>(found);
    if (static_cast<uint64_t>(found) + kEocd + le(e + 20, 2) > tail_len)
      fail(path_, "corrupt zip archive (the end record's comment runs past the end of the file)");
    if (le(e + 4, 2) != 0 || le(e + 6, 2) != 0)
      fail(path_, "multi-disk zip archives are not supported");
    uint64_t entries = le(e + 10, 2);
    uint64_t cd_size = le(e + 12, 4);
    uint64_t cd_off = le(e + 16, 4);
    bool zip64 = false;
    if (eocd_pos >= 20 + 56) {
      const std::string loc = read_at(eocd_pos - 20, 20, "zip64 locator");
      const auto* l = reinterpret_cast<const unsigned char*>(loc.data());
      if (le(l, 4) == 0x07064b50) {
        const uint64_t rec_off = le(l + 8, 8);
        const std::string rec = read_at(rec_off, 56, "zip64 end record");
        const auto* r = reinterpret_cast<const unsigned char*>(rec.data());
        if (le(r, 4) == 0x06064b50) {
          zip64 = true;
          if (le(l + 16, 4) != 1 || le(r + 16, 4) != 0 || le(r + 20, 4) != 0)
            fail(path_, "multi-disk zip archives are not supported");
          entries = le(r + 32, 8);
          cd_size = le(r + 40, 8);
          cd_off = le(r + 48, 8);
        }
      }
    }
    if (!zip64 && (entries == 0xffff || cd_size == 0xffffffff || cd_off == 0xffffffff)) {
      fail(path_, "corrupt zip64 archive (no valid zip64 end record for the saturated fields)");
    }
    if (cd_off > eocd_pos || cd_size > eocd_pos - cd_off) {
      fail(path_, "corrupt zip archive (central directory lies outside the file; truncated?)");
    }
    if (entries > cd_size / 46) fail(path_, "corrupt zip archive (bad central directory size)");
    const std::string cd = read_at(cd_off, cd_size, "central directory");
    const auto* c = reinterpret_cast<const unsigned char*>(cd.data());
    uint64_t pos = 0;
    std::unordered_map<std::string, bool> seen;
    for (uint64_t k = 0; k < entries; ++k) {
      if (cd_size - pos < 46 || le(c + pos, 4) != 0x02014b50) {
        fail(path_, "corrupt zip archive (bad central directory entry " + std::to_string(k) + ")");
      }
      const unsigned char* h = c + pos;
      const uint64_t flags = le(h + 8, 2), method = le(h + 10, 2);
      uint64_t comp = le(h + 20, 4), uncomp = le(h + 24, 4);
      const uint64_t name_len = le(h + 28, 2), extra_len = le(h + 30, 2),
                     comment_len = le(h + 32, 2);
      uint64_t local = le(h + 42, 4);
      if (cd_size - pos - 46 < name_len + extra_len + comment_len) {
        fail(path_,
             "corrupt zip archive (central directory entry " + std::to_string(k) + " is cut off)");
      }
      const std::string name(reinterpret_cast<const char*>(h + 46), name_len);
      // Zip64 extended information: the 64-bit values of the fields saturated at 0xffffffff.
      const unsigned char* x = h + 46 + name_len;
      for (uint64_t xp = 0; xp + 4 <= extra_len;) {
        const uint64_t id = le(x + xp, 2), len = le(x + xp + 2, 2);
        if (xp + 4 + len > extra_len) break;
        if (id == 1) {
          const unsigned char* f = x + xp + 4;
          uint64_t used = 0;
          auto take = [&](uint64_t* field) {
            if (*field != 0xffffffff) return;
            if (used + 8 > len) fail(path_, "corrupt zip64 extra field for " + quote(name));
            *field = le(f + used, 8);
            used += 8;
          };
          take(&uncomp);
          take(&comp);
          take(&local);
          break;  // miniz uses the first one
        }
        xp += 4 + len;
      }
      pos += 46 + name_len + extra_len + comment_len;

      if (name.empty()) fail(path_, "corrupt zip archive (record with an empty name)");
      if (flags & 1) fail(path_, "zip record " + quote(name) + " is encrypted");
      // torch.save sets only "sizes in a data descriptor" (bit 3) and "UTF-8 names" (bit 11);
      // miniz refuses patch data and the like only when the record is read.
      if (flags & ~uint64_t{0x0808}) {
        fail(path_, "zip record " + quote(name) + " uses unsupported zip features (flags 0x" +
                        c10::str(std::hex, flags) + ")");
      }
      if (method != 0) {
        fail(path_, "zip record " + quote(name) + " is compressed (method " +
                        std::to_string(method) +
                        "); torch.save never compresses, re-save the file with torch.save");
      }
      if (comp != uncomp) fail(path_, "corrupt zip record " + quote(name) + " (size mismatch)");
      // miniz treats an entry whose name ends in '/' or whose DOS attributes say "directory" as
      // a directory and "extracts" it without writing the buffer: the record would come back as
      // uninitialised heap memory (found by fuzz/fuzz_checkpoint_zip).
      if ((name.back() == '/' || (le(h + 38, 4) & 0x10) != 0) && uncomp != 0) {
        fail(path_, "zip record " + quote(name) + " is marked as a directory but holds " +
                        std::to_string(uncomp) + " bytes");
      }
      const std::string lh = read_at(local, 30, "local header");
      const auto* lp = reinterpret_cast<const unsigned char*>(lh.data());
      if (le(lp, 4) != 0x04034b50)
        fail(path_, "corrupt zip record " + quote(name) + " (bad local header)");
      const uint64_t data_off = local + 30 + le(lp + 26, 2) + le(lp + 28, 2);
      if (data_off > file_size_ || uncomp > file_size_ - data_off) {
        fail(path_, "zip record " + quote(name) + " claims " + std::to_string(uncomp) +
                        " bytes, past the end of the file (truncated?)");
      }
      if (k == 0) {
        const auto slash = name.find('/');
        if (slash == std::string::npos) {
          fail(path_, "not a torch.save archive (its first record " + quote(name) +
                          " is not inside a folder)");
        }
        archive_ = name.substr(0, slash);
      }
      // miniz looks names up ignoring case: two names differing only in case are duplicates.
      std::string folded = name;
      for (char& ch : folded) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
      if (seen.count(folded))
        fail(path_, "corrupt zip archive (duplicate record " + quote(name) + ")");
      seen[folded] = true;
      const std::string prefix = archive_ + "/";
      if (name.compare(0, prefix.size(), prefix) == 0) {
        records_[name.substr(prefix.size())] = ZipRecord{data_off, uncomp};
      }
    }
  }

  std::string path_;
  std::ifstream* in_;
  uint64_t file_size_;
  std::string archive_;
  std::unordered_map<std::string, ZipRecord> records_;
};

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
// The archive: zip index, LibTorch's reader, storage records, tensor rebuilding.

class Archive {
 public:
  explicit Archive(const std::string& path) : path_(path) {
    std::error_code ec;
    if (std::filesystem::is_directory(path, ec)) fail(path, "is a directory, not a file");
    std::ifstream in(path, std::ios::binary);
    if (!in) fail(path, std::string("cannot open: ") + std::strerror(errno));
    in.seekg(0, std::ios::end);
    const auto end = in.tellg();
    if (end < 0) fail(path, "cannot determine the file size");
    file_size_ = static_cast<uint64_t>(end);
    if (file_size_ == 0) fail(path, "the file is empty");
    unsigned char magic[4] = {0, 0, 0, 0};
    in.seekg(0);
    in.read(reinterpret_cast<char*>(magic), std::min<uint64_t>(4, file_size_));
    if (magic[0] == 0x80) {
      fail(path,
           "this is a legacy (non-zip) torch.save file, which is not supported; convert it "
           "in Python with `torch.save(torch.load(f), f2)` (PyTorch >= 1.6 writes the zip "
           "format)");
    }
    if (!(magic[0] == 'P' && magic[1] == 'K')) {
      fail(path,
           "not a torch.save file (neither a zip archive nor a legacy pickle); if it is an old "
           "PyTorch file, convert it in Python with `torch.save(torch.load(f), f2)`");
    }
    index_ = std::make_unique<ZipIndex>(path, in, file_size_);
    check_version_record(in);
    clone_budget_ = kCloneFactor * file_size_ + kCloneSlack;
    try {
      reader_ = std::make_unique<caffe2::serialize::PyTorchStreamReader>(path);
    } catch (const c10::Error& e) {
      fail(path, std::string("cannot read the zip archive: ") + e.what_without_backtrace());
    } catch (const std::exception& e) {
      fail(path, std::string("cannot read the zip archive: ") + e.what());
    }
    if (const ZipRecord* bo = index_->find("byteorder")) {
      if (bo->size > 16) fail(path, "bad byteorder record");
      auto data = read_record("byteorder");
      const std::string order(static_cast<const char*>(data->get()), bo->size);
      if (order != "little") {
        fail(path, "the tensors were saved in " + quote(order) +
                       " byte order; only little-endian files are supported");
      }
    }
  }

  // The pickle's bytes (record "data.pkl").
  std::shared_ptr<at::DataPtr> read_pickle(size_t* size) {
    const ZipRecord* r = index_->find("data.pkl");
    if (r == nullptr) {
      std::string hint;
      for (const auto& kv : index_->records()) {
        if (kv.first.size() >= 8 && kv.first.compare(kv.first.size() - 8, 8, "data.pkl") == 0) {
          hint = " (it has " + quote(index_->archive() + "/" + kv.first) + ")";
          break;
        }
      }
      fail(path_,
           "not a torch.save archive: no record " + quote(index_->archive() + "/data.pkl") + hint);
    }
    if (r->size > kMaxPickleBytes) {
      fail(path_, "data.pkl is " + std::to_string(r->size) + " bytes, more than the " +
                      std::to_string(kMaxPickleBytes) + " this loader accepts");
    }
    *size = r->size;
    return read_record("data.pkl");
  }

  // Rebuilds a tensor: storage `storage` (dtype, key, element count), view geometry.
  at::Tensor rebuild(const PyValue::Node& storage, int64_t offset,
                     const std::vector<int64_t>& sizes, const std::vector<int64_t>& strides) {
    const std::string rec = "data/" + storage.storage_key;
    const std::string what = "tensor on storage " + quote(rec);
    const at::ScalarType dtype = storage.dtype;
    const int64_t esize = static_cast<int64_t>(c10::elementSize(dtype));
    const ZipRecord* r = index_->find(rec);
    if (r == nullptr) {
      fail(path_, "the pickle references storage record " + quote(index_->archive() + "/" + rec) +
                      ", which does not exist");
    }
    int64_t bytes = 0;
    if (storage.storage_numel < 0 || !mul_ok(storage.storage_numel, esize, &bytes) ||
        static_cast<uint64_t>(bytes) > r->size) {
      fail(path_, "storage " + quote(rec) + " claims " + std::to_string(storage.storage_numel) +
                      " elements of " + c10::toString(dtype) + " but its record holds only " +
                      std::to_string(r->size) + " bytes");
    }
    if (sizes.size() != strides.size()) {
      fail(path_, what + ": " + std::to_string(sizes.size()) + " sizes but " +
                      std::to_string(strides.size()) + " strides");
    }
    if (sizes.size() > kMaxDims) fail(path_, what + ": too many dimensions");
    if (offset < 0) fail(path_, what + ": negative storage offset " + std::to_string(offset));
    int64_t numel = 1;
    for (size_t d = 0; d < sizes.size(); ++d) {
      if (sizes[d] < 0) fail(path_, what + ": negative size " + std::to_string(sizes[d]));
      if (strides[d] < 0) fail(path_, what + ": negative stride " + std::to_string(strides[d]));
      if (!mul_ok(numel, sizes[d], &numel)) fail(path_, what + ": element count overflows");
    }
    if (numel == 0) return at::empty(sizes, at::TensorOptions().dtype(dtype));
    // Highest element index the view touches, plus one, must fit in the storage.
    int64_t extent = offset;
    for (size_t d = 0; d < sizes.size(); ++d) {
      int64_t span = 0;
      if (!mul_ok(sizes[d] - 1, strides[d], &span) || !add_ok(extent, span, &extent)) {
        fail(path_, what + ": offset and strides overflow");
      }
    }
    if (extent >= storage.storage_numel) {
      fail(path_, what + ": offset " + std::to_string(offset) + " with the recorded sizes and " +
                      "strides reaches element " + std::to_string(extent) +
                      ", past the end of the storage (" + std::to_string(storage.storage_numel) +
                      " elements)");
    }
    Cached& cached = storage_bytes(rec);
    const bool is_bool = dtype == at::kBool;
    auto keep = cached.data;
    at::Tensor base = torch::from_blob(
        keep->get(), {storage.storage_numel}, [keep](void*) {},
        at::TensorOptions().dtype(is_bool ? at::kByte : dtype));
    at::Tensor view = base.as_strided(sizes, strides, offset);
    if (!is_bool && !cached.lent && offset == 0 && numel == storage.storage_numel &&
        view.is_contiguous()) {
      cached.lent = true;  // the tensor covers its whole storage: hand out the record itself
      return view;
    }
    int64_t out_bytes = 0;
    if (!mul_ok(numel, esize, &out_bytes) ||
        static_cast<uint64_t>(out_bytes) > clone_budget_ - cloned_) {
      fail(path_, what + ": the tensors' views overlap so much that loading them would take " +
                      "more than " + std::to_string(kCloneFactor) +
                      "x the file size of memory; refusing");
    }
    cloned_ += static_cast<uint64_t>(out_bytes);
    if (is_bool) return view.ne(0).contiguous();
    return view.clone(at::MemoryFormat::Contiguous);
  }

 private:
  struct Cached {
    std::shared_ptr<at::DataPtr> data;
    bool lent = false;
  };

  // Checks what PyTorchStreamReader's constructor checks after it has opened the zip: when
  // that constructor throws, its destructor never runs and LibTorch 1.13 leaks the zip state
  // (found by fuzz/fuzz_checkpoint_zip). The message is clearer here, too.
  void check_version_record(std::ifstream& in) {
    if (index_->archive().empty()) fail(path_, "not a torch.save archive (the zip is empty)");
    const char* name = ".data/version";  // preferred by PyTorchStreamReader when present
    const ZipRecord* v = index_->find(name);
    if (v == nullptr) v = index_->find(name = "version");
    if (v == nullptr) {
      fail(path_, "not a torch.save archive: no record " + quote(index_->archive() + "/version"));
    }
    if (v->size > 32) fail(path_, "bad record " + quote(name) + " (not a version number)");
    std::string text(static_cast<size_t>(v->size), '\0');
    in.clear();
    in.seekg(static_cast<std::streamoff>(v->data_offset));
    in.read(text.data(), static_cast<std::streamsize>(text.size()));
    if (!in) fail(path_, std::string("read error while reading the record '") + name + "'");
    const size_t first = text.find_first_not_of(" \t\r\n");
    const size_t last = text.find_last_not_of(" \t\r\n");
    const std::string digits =
        first == std::string::npos ? "" : text.substr(first, last - first + 1);
    uint64_t version = 0;
    bool ok = !digits.empty() && digits.size() <= 6;
    for (char c : digits) {
      ok = ok && c >= '0' && c <= '9';
      version = version * 10 + static_cast<uint64_t>(c - '0');
    }
    if (!ok)
      fail(path_, "bad record " + quote(name) + ": " + quote(text) + " is not a version number");
    if (version < caffe2::serialize::kMinSupportedFileFormatVersion ||
        version > caffe2::serialize::kMaxSupportedFileFormatVersion) {
      fail(path_, "unsupported torch.save format version " + std::to_string(version) +
                      " (this LibTorch reads versions " +
                      std::to_string(caffe2::serialize::kMinSupportedFileFormatVersion) + " to " +
                      std::to_string(caffe2::serialize::kMaxSupportedFileFormatVersion) + ")");
    }
  }

  std::shared_ptr<at::DataPtr> read_record(const std::string& rel) {
    const ZipRecord* r = index_->find(rel);
    std::tuple<at::DataPtr, size_t> got;
    try {
      got = reader_->getRecord(rel);
    } catch (const c10::Error& e) {
      fail(path_, "cannot read record " + quote(rel) + ": " + e.what_without_backtrace());
    } catch (const std::exception& e) {
      fail(path_, "cannot read record " + quote(rel) + ": " + e.what());
    }
    if (r == nullptr || std::get<1>(got) != r->size) {
      fail(path_, "record " + quote(rel) + " has an unexpected size");
    }
    return std::make_shared<at::DataPtr>(std::move(std::get<0>(got)));
  }

  Cached& storage_bytes(const std::string& rec) {
    auto it = storages_.find(rec);
    if (it != storages_.end()) return it->second;
    Cached c;
    c.data = read_record(rec);
    return storages_.emplace(rec, std::move(c)).first->second;
  }

  const std::string& path_;
  uint64_t file_size_ = 0;
  // Tensors that cannot use their record directly are cloned; overlapping views (stride 0,
  // many views of one storage) could otherwise turn a small file into a huge allocation.
  uint64_t clone_budget_ = 0;
  uint64_t cloned_ = 0;
  std::unique_ptr<ZipIndex> index_;
  std::unique_ptr<caffe2::serialize::PyTorchStreamReader> reader_;
  std::unordered_map<std::string, Cached> storages_;
};

// ------------------------------------------------------------------------------------------
// The pickle interpreter.

using Node = PyValue::Node;
using Kind = PyValue::Kind;

class Unpickler {
 public:
  Unpickler(const std::string& path, const unsigned char* data, size_t size, Archive& archive)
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
  Archive& archive_;
  std::vector<PyValue> stack_;
  std::vector<size_t> marks_;
  std::unordered_map<uint64_t, PyValue> memo_;
};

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

void write_bytes_atomic(const std::string& path, const std::vector<char>& bytes) {
  try {
    util::write_file_atomic(path, [&](const std::string& tmp) {
      std::FILE* f = std::fopen(tmp.c_str(), "wb");
      if (f == nullptr) {
        throw CheckpointError(path + ": cannot create '" + tmp + "': " + std::strerror(errno));
      }
      const size_t written = bytes.empty() ? 0 : std::fwrite(bytes.data(), 1, bytes.size(), f);
      int err = written == bytes.size() ? 0 : errno;
      if (std::fclose(f) != 0 && err == 0) err = errno;
      if (written != bytes.size() || err != 0) {
        throw CheckpointError(path + ": write failed: " + std::strerror(err != 0 ? err : EIO));
      }
    });
  } catch (const CheckpointError&) {
    throw;
  } catch (const std::exception& e) {
    const std::string msg = e.what();
    throw CheckpointError(msg.compare(0, path.size(), path) == 0 ? msg : path + ": " + msg);
  }
}

std::vector<char> pickle_or_fail(const std::string& path, const c10::IValue& value) {
  try {
    return torch::pickle_save(value);
  } catch (const c10::Error& e) {
    fail(path, std::string("cannot serialise: ") + e.what_without_backtrace());
  }
}

}  // namespace

// ------------------------------------------------------------------------------------------
// Public functions

PyValue load_pickle_file(const std::string& path) {
  Archive archive(path);
  size_t size = 0;
  std::shared_ptr<at::DataPtr> pickle = archive.read_pickle(&size);
  Unpickler u(path, static_cast<const unsigned char*>(pickle->get()), size, archive);
  try {
    return u.run();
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
  write_bytes_atomic(path, pickle_or_fail(path, c10::IValue(dict)));
}

void save_pickle(const std::string& path, const c10::IValue& value) {
  write_bytes_atomic(path, pickle_or_fail(path, value));
}

}  // namespace defom::io
