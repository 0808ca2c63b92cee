// Fuzzes the pickle interpreter of io/checkpoint.h: the input is data.pkl, wrapped in a valid
// torch.save zip (written with LibTorch's PyTorchStreamWriter) that also holds the storage
// records data/0 .. data/3 of 256 bytes each, so mutations reach tensor rebuilding instead of
// stopping at the container. Seeds: the data.pkl of the checkpoint harness's seed files.
#include <filesystem>
#include <tuple>

#include "checkpoint_fuzz_util.h"

namespace {

void write_seeds(const std::string& dir) {
  const std::string pth_dir = dir + "/.pth";
  defom::fuzz::write_checkpoint_seeds(pth_dir);
  for (const auto& entry : std::filesystem::directory_iterator(pth_dir)) {
    caffe2::serialize::PyTorchStreamReader reader(entry.path().string());
    at::DataPtr pkl;
    size_t n = 0;
    std::tie(pkl, n) = reader.getRecord("data.pkl");
    defom::fuzz::put_file(dir + "/" + entry.path().stem().string() + ".pkl",
                          static_cast<const uint8_t*>(pkl.get()), n);
  }
  std::filesystem::remove_all(pth_dir);
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  defom::fuzz::maybe_write_seeds(write_seeds);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  // Storage bytes: a fixed pattern, so every dtype (bool included) sees varied values.
  static const std::string storage = [] {
    std::string s(256, '\0');
    for (size_t i = 0; i < s.size(); ++i) s[i] = static_cast<char>(i * 37 + 11);
    return s;
  }();
  const std::string path = defom::fuzz::scratch_file("in.pth");
  {
    caffe2::serialize::PyTorchStreamWriter w(path);
    w.writeRecord("data.pkl", data, size);
    for (const char* key : {"data/0", "data/1", "data/2", "data/3"})
      w.writeRecord(key, storage.data(), storage.size());
    w.writeEndOfFile();
  }
  defom::fuzz::load_every_way(path);
  return 0;
}
