#include "models/weights.h"

#include <map>
#include <set>
#include <sstream>

namespace defom::models {

namespace {

std::string shape_str(at::IntArrayRef s) {
  std::ostringstream o;
  o << "[";
  for (size_t i = 0; i < s.size(); ++i) o << (i ? ", " : "") << s[i];
  o << "]";
  return o.str();
}

std::string key_list(const std::vector<std::string>& keys, size_t limit = 12) {
  std::ostringstream o;
  for (size_t i = 0; i < keys.size() && i < limit; ++i) o << "\n    " << keys[i];
  if (keys.size() > limit) o << "\n    ... and " << keys.size() - limit << " more";
  return o.str();
}

// The model's Depth Anything V2, or a CheckpointError naming `path` for a variant without one.
DepthAnythingV2Impl& depth_anything_of(DEFOMStereo& model, const std::string& path) {
  if (!model->defomencoder) {
    throw io::CheckpointError(
        path + ": this model variant uses no Depth Anything V2 (CCE, CFE and DI are off)");
  }
  return *model->defomencoder->depth_anything;
}

// The model keys a Depth Anything V2 source must cover: all that it misses but depth_feat
// (DEFOM's own head, not in DAv2 files), each prefixed with `prefix` for the error message.
std::vector<std::string> missing_dav2_keys(const LoadReport& report, const std::string& prefix) {
  std::vector<std::string> missing;
  for (const auto& k : report.missing) {
    if (k.rfind("depth_feat.", 0) != 0) missing.push_back(prefix + k);
  }
  return missing;
}

}  // namespace

io::StateDict state_dict(const torch::nn::Module& module) {
  io::StateDict sd;
  for (const auto& p : module.named_parameters(true)) sd.emplace_back(p.key(), p.value());
  for (const auto& b : module.named_buffers(true)) sd.emplace_back(b.key(), b.value());
  return sd;
}

namespace {

// The module's tensors by key, and their order (the state dict's).
struct Targets {
  std::map<std::string, torch::Tensor> by_key;
  std::vector<std::string> order;
};

Targets targets_of(const torch::nn::Module& module) {
  Targets t;
  for (const auto& p : module.named_parameters(true)) {
    t.by_key[p.key()] = p.value();
    t.order.push_back(p.key());
  }
  for (const auto& b : module.named_buffers(true)) {
    t.by_key[b.key()] = b.value();
    t.order.push_back(b.key());
  }
  return t;
}

// A value may go into a target of the same kind: floating into floating (any precision: the
// authors' files may be fp16), integral into integral (BatchNorm's num_batches_tracked).
bool dtype_fits(const torch::Tensor& target, const torch::Tensor& value) {
  if (value.is_complex() || value.scalar_type() == torch::kBool) return false;
  if (target.is_floating_point()) return value.is_floating_point();
  return !value.is_floating_point();
}

LoadReport check_against(const Targets& t, const io::StateDict& sd, bool strict,
                         const std::string& origin) {
  LoadReport report;
  std::set<std::string> seen;
  std::vector<std::string> mismatched, wrong_dtype, non_finite;
  for (const auto& [key, value] : sd) {
    auto it = t.by_key.find(key);
    if (it == t.by_key.end()) {
      report.unexpected.push_back(key);
      continue;
    }
    seen.insert(key);
    if (it->second.sizes() != value.sizes()) {
      mismatched.push_back(key + ": checkpoint " + shape_str(value.sizes()) + ", model " +
                           shape_str(it->second.sizes()));
    } else if (!dtype_fits(it->second, value)) {
      wrong_dtype.push_back(key + ": checkpoint " +
                            std::string(c10::toString(value.scalar_type())) + ", model " +
                            std::string(c10::toString(it->second.scalar_type())));
    } else if (value.is_floating_point() && !torch::isfinite(value).all().item<bool>()) {
      non_finite.push_back(key);
    }
  }
  for (const auto& key : t.order) {
    if (!seen.count(key)) report.missing.push_back(key);
  }
  if (!mismatched.empty()) {
    throw io::CheckpointError(origin + ": " + std::to_string(mismatched.size()) +
                              " tensor(s) have the wrong shape (is this checkpoint for another "
                              "model variant or encoder?):" +
                              key_list(mismatched));
  }
  if (!wrong_dtype.empty()) {
    throw io::CheckpointError(origin + ": " + std::to_string(wrong_dtype.size()) +
                              " tensor(s) have the wrong element type:" + key_list(wrong_dtype));
  }
  if (!non_finite.empty()) {
    throw io::CheckpointError(origin + ": " + std::to_string(non_finite.size()) +
                              " tensor(s) contain NaN or infinity:" + key_list(non_finite));
  }
  if (strict && (!report.missing.empty() || !report.unexpected.empty())) {
    std::ostringstream msg;
    msg << origin << ": checkpoint does not match the model";
    if (!report.missing.empty())
      msg << "\n  missing " << report.missing.size() << " key(s):" << key_list(report.missing);
    if (!report.unexpected.empty()) {
      msg << "\n  unexpected " << report.unexpected.size()
          << " key(s):" << key_list(report.unexpected);
    }
    throw io::CheckpointError(msg.str());
  }
  return report;
}

}  // namespace

LoadReport check_state_dict(const torch::nn::Module& module, const io::StateDict& sd, bool strict,
                            const std::string& origin) {
  return check_against(targets_of(module), sd, strict, origin);
}

LoadReport load_state_dict(torch::nn::Module& module, const io::StateDict& sd, bool strict,
                           const std::string& origin) {
  // All-or-nothing: every tensor is checked before the first is copied, so a refused file
  // leaves the model exactly as it was.
  const Targets t = targets_of(module);
  LoadReport report = check_against(t, sd, strict, origin);
  torch::NoGradGuard ng;
  for (const auto& [key, value] : sd) {
    auto it = t.by_key.find(key);
    if (it == t.by_key.end()) continue;
    it->second.copy_(value.to(it->second.scalar_type()));
    ++report.loaded;
  }
  return report;
}

LoadReport load_checkpoint(DEFOMStereo& model, const std::string& path, bool strict) {
  return load_state_dict(*model, io::load_state_dict(path), strict, path);
}

LoadReport load_dav2_from_checkpoint(DEFOMStereo& model, const std::string& path, bool strict) {
  auto& da = depth_anything_of(model, path);
  const std::string prefix = "defomencoder.depth_anything.";
  io::StateDict kept;
  for (auto& [key, value] : io::load_state_dict(path)) {
    if (key.rfind(prefix, 0) == 0 && key.rfind(prefix + "depth_feat.", 0) != 0) {
      kept.emplace_back(key.substr(prefix.size()), value);
    }
  }
  if (kept.empty()) {
    throw io::CheckpointError(path +
                              ": no defomencoder.depth_anything.* weights (a checkpoint of a "
                              "variant without Depth Anything V2?)");
  }
  // Checked before anything is copied (a refused checkpoint leaves the model as it was).
  const auto missing =
      missing_dav2_keys(check_state_dict(da, kept, /*strict=*/false, path), prefix);
  if (strict && !missing.empty()) {
    throw io::CheckpointError(path +
                              ": the checkpoint lacks DAv2 key(s) (a variant without "
                              "depth_head?):" +
                              key_list(missing));
  }
  return load_state_dict(da, kept, /*strict=*/false, path);
}

LoadReport load_dav2_checkpoint(DEFOMStereo& model, const std::string& path) {
  auto& da = depth_anything_of(model, path);
  auto sd = io::load_state_dict(path);
  io::StateDict kept;
  std::vector<std::string> skipped;
  for (auto& [key, value] : sd) {
    if (key.rfind("depth_head.", 0) == 0 && !da.depth_head) {
      skipped.push_back(key);
    } else {
      kept.emplace_back(key, value);
    }
  }
  // Every rule is checked before anything is copied (a refused file changes nothing).
  auto report = check_state_dict(da, kept, /*strict=*/false, path);
  if (!report.unexpected.empty()) {
    throw io::CheckpointError(path + ": not a Depth Anything V2 " + model->cfg.dinov2_encoder +
                              " checkpoint: unexpected key(s):" + key_list(report.unexpected));
  }
  // Strict on what the file covers: DINOv2 and depth_head must be complete; depth_feat is new.
  const auto missing = missing_dav2_keys(report, "");
  if (!missing.empty()) {
    throw io::CheckpointError(path +
                              ": Depth Anything V2 checkpoint lacks key(s):" + key_list(missing));
  }
  report = load_state_dict(da, kept, /*strict=*/false, path);
  report.missing.clear();
  report.unexpected = skipped;  // reported, not an error: this variant has no depth_head
  return report;
}

void save_checkpoint(const DEFOMStereo& model, const std::string& path) {
  io::save_state_dict(path, state_dict(*model));
}

}  // namespace defom::models
