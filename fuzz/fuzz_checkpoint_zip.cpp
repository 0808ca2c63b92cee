// Fuzzes the checkpoint reader (io/checkpoint.h) on whole files: the zip container (our
// central-directory walk before LibTorch's PyTorchStreamReader sees the file) and, through it,
// the pickle. Seeds are torch.save files written by io::save_state_dict / io::save_pickle.
#include "checkpoint_fuzz_util.h"

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  defom::fuzz::maybe_write_seeds(defom::fuzz::write_checkpoint_seeds);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string path = defom::fuzz::scratch_file("in.pth");
  defom::fuzz::put_file(path, data, size);
  defom::fuzz::load_every_way(path);
  return 0;
}
