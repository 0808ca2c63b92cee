// The torch.save zip container: the central directory checked before LibTorch's reader sees
// it, the storage records, tensor rebuilding, and the atomic writer.
#include <caffe2/serialize/inline_container.h>
#include <torch/csrc/jit/serialization/pickle.h>
#include <torch/torch.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <unordered_map>

#include "io/checkpoint.h"
#include "io/pickle_internal.h"
#include "util/atomic_file.h"
#include "util/strings.h"

namespace defom::io::detail {

namespace {

constexpr size_t kMaxPickleBytes = size_t{64} << 20;  // data.pkl larger than this is refused
constexpr size_t kMaxDims = 64;                       // tensor rank limit
constexpr uint64_t kCloneSlack = uint64_t{16} << 20;  // see Archive::clone_budget_
constexpr uint64_t kCloneFactor = 4;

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
// The archive: zip index, LibTorch's reader, storage records, tensor rebuilding.

class Archive final : public TorchArchive {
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
  std::shared_ptr<at::DataPtr> read_pickle(size_t* size) override {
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
                     const std::vector<int64_t>& sizes,
                     const std::vector<int64_t>& strides) override {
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
    const std::string digits = util::trim(text);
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

std::unique_ptr<TorchArchive> open_torch_archive(const std::string& path) {
  return std::make_unique<Archive>(path);
}

void write_torch_file(const std::string& path, const c10::IValue& value) {
  write_bytes_atomic(path, pickle_or_fail(path, value));
}

}  // namespace defom::io::detail
