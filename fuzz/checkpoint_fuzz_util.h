// Shared by the two checkpoint harnesses: the seed files (written with the project's own
// writers) and the checks run on every input.
#pragma once

#include <caffe2/serialize/inline_container.h>
#include <torch/torch.h>

#include <string>

#include "fuzz_util.h"
#include "io/checkpoint.h"

namespace defom::fuzz {

// Small torch.save files: a plain state dict, a training checkpoint (nested dicts, lists,
// ints, strings, a scalar, an empty tensor, several dtypes) and views of one storage. Storage
// keys are 0..3 and each storage is at most 256 bytes, which is what the pickle harness
// provides around its input.
inline void write_checkpoint_seeds(const std::string& dir) {
  torch::manual_seed(0);
  io::save_state_dict(dir + "/state_dict.pth",
                      {{"conv.weight", torch::randn({2, 3})},
                       {"conv.bias", torch::arange(2, torch::kFloat)},
                       {"bn.num_batches_tracked", torch::tensor(int64_t{3})}});
  c10::impl::GenericDict model(c10::StringType::get(), c10::TensorType::get());
  model.insert("module.w", torch::randn({4, 4}).to(torch::kDouble));
  model.insert("module.mask", torch::tensor({true, false, true}));
  model.insert("module.empty", torch::empty({0, 3}));
  c10::impl::GenericDict root(c10::StringType::get(), c10::AnyType::get());
  root.insert("model", model);
  root.insert("step", int64_t{1234});
  root.insert("lr", 2.5e-4);
  root.insert("names", c10::List<std::string>({"a", "b.c"}));
  root.insert("config", std::string("train:\n  lr: 0.0002\n"));
  io::save_pickle(dir + "/training.pth", root);
  // A tensor and a transposed view of it: one storage, two strides.
  const torch::Tensor base = torch::arange(12, torch::kFloat).reshape({3, 4});
  c10::impl::GenericDict views(c10::StringType::get(), c10::TensorType::get());
  views.insert("a", base);
  views.insert("t", base.t());
  views.insert("h", torch::ones({2, 2}, torch::kHalf));
  io::save_pickle(dir + "/views.pth", views);
}

// Loads `path` every way the project does. Only CheckpointError may escape the loader, and
// its message must start with the path.
inline void load_every_way(const std::string& path) {
  static const bool verbose = std::getenv("DEFOM_FUZZ_VERBOSE") != nullptr;
  auto expect_named = [&](const io::CheckpointError& e) {
    const std::string msg = e.what();
    if (verbose) std::cerr << "CheckpointError: " << msg << "\n";
    DEFOM_FUZZ_CHECK(msg.rfind(path, 0) == 0, msg);
  };
  io::PyValue root;
  try {
    root = io::load_pickle_file(path);
  } catch (const io::CheckpointError& e) {
    expect_named(e);
    return;
  }
  for (auto* load : {&io::load_state_dict, &io::read_tensor_file}) {
    try {
      const io::StateDict sd = load(path);
      for (const auto& kv : sd) {
        DEFOM_FUZZ_CHECK(kv.second.defined() && kv.second.device().is_cpu(), kv.first);
        DEFOM_FUZZ_CHECK(kv.second.is_contiguous(), kv.first);
        // Touch every byte: a tensor must own (or share) memory that really holds its data.
        if (kv.second.numel() > 0) (void)kv.second.sum().item<double>();
      }
    } catch (const io::CheckpointError& e) {
      expect_named(e);
    }
  }
}

}  // namespace defom::fuzz
