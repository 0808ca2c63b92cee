#include "models/fill.h"

#include <cmath>
#include <vector>

#include "util/splitmix64.h"

namespace defom::models {

uint64_t fnv1a64(const std::string& key) {
  uint64_t h = 0xcbf29ce484222325ULL;
  for (unsigned char c : key) {
    h ^= c;
    h *= 0x100000001b3ULL;
  }
  return h;
}

namespace {

double unit_uniform(uint64_t x) {
  return static_cast<double>(util::splitmix64(x) >> 11) * 0x1.0p-53;
}

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() &&
         s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

}  // namespace

void fill_tensor(const std::string& key, torch::Tensor& t) {
  if (ends_with(key, "num_batches_tracked") || key == "mean" || key == "std") return;
  TORCH_CHECK(t.scalar_type() == torch::kFloat32, "fill: ", key, " is not float32");
  const std::string last = key.substr(key.find_last_of('.') + 1);
  const int64_t n = t.numel();
  const uint64_t h = fnv1a64(key);
  std::vector<float> values(static_cast<size_t>(n));
  // The FILL.md table; the first matching row wins.
  enum class Rule { RunningMean, RunningVar, Token, FanIn, Weight, Other } rule;
  if (last == "running_mean") {
    rule = Rule::RunningMean;
  } else if (last == "running_var") {
    rule = Rule::RunningVar;
  } else if (last == "pos_embed" || last == "cls_token" || last == "mask_token" ||
             last == "register_tokens") {
    rule = Rule::Token;
  } else if (t.dim() >= 2) {
    rule = Rule::FanIn;
  } else if (last == "weight" || last == "gamma") {
    rule = Rule::Weight;
  } else {
    rule = Rule::Other;
  }
  const double bound = t.dim() >= 2 ? std::sqrt(3.0 / (static_cast<double>(n) / t.size(0))) : 0.0;
  for (int64_t i = 0; i < n; ++i) {
    const double u = unit_uniform(h + static_cast<uint64_t>(i));
    double v = 0.0;
    switch (rule) {
      case Rule::RunningMean:
        v = 0.2 * (u - 0.5);
        break;
      case Rule::RunningVar:
        v = 0.5 + u;
        break;
      case Rule::Token:
        v = 0.02 * (2.0 * u - 1.0);
        break;
      case Rule::FanIn:
        v = (2.0 * u - 1.0) * bound;
        break;
      case Rule::Weight:
        v = 1.0 + 0.1 * (2.0 * u - 1.0);
        break;
      case Rule::Other:
        v = 0.1 * (2.0 * u - 1.0);
        break;
    }
    values[static_cast<size_t>(i)] = static_cast<float>(v);
  }
  torch::NoGradGuard no_grad;
  t.copy_(torch::from_blob(values.data(), t.sizes(), torch::kFloat32));
}

void fill_deterministic(torch::nn::Module& module) {
  // Reference state-dict order is per module: own parameters, own buffers, then children.
  // named_parameters()/named_buffers() list all parameters before all buffers; the order only
  // matters for tensors shared under two keys (ResidualBlock norm3 == downsample.1), where
  // parameters-then-buffers and per-module order agree on which key is written last.
  for (auto& p : module.named_parameters(/*recurse=*/true)) fill_tensor(p.key(), p.value());
  for (auto& b : module.named_buffers(/*recurse=*/true)) fill_tensor(b.key(), b.value());
}

}  // namespace defom::models
