#include "train/train_state.h"

#include <memory>
#include <mutex>
#include <utility>
#include <vector>

#include "io/checkpoint.h"
#include "models/weights.h"

namespace defom::train {

namespace {

std::string state_key(const torch::Tensor& p) {
  return c10::guts::to_string(p.unsafeGetTensorImpl());
}

}  // namespace

void save_train_state(const std::string& path, const models::DEFOMStereo& model,
                      torch::optim::AdamW& opt, const TrainPosition& position, const Config& cfg) {
  using c10::impl::GenericDict;
  using c10::impl::GenericList;
  GenericDict root(c10::StringType::get(), c10::AnyType::get());
  GenericDict weights(c10::StringType::get(), c10::TensorType::get());
  for (const auto& [k, v] : models::state_dict(*model)) weights.insert(k, v.detach().cpu());
  root.insert("model", weights);
  // AdamW state in PyTorch's layout (state[i] = {step, exp_avg, exp_avg_sq}), with the
  // parameter names so a resume can check it matches the model.
  GenericDict state(c10::IntType::get(), c10::AnyType::get());
  GenericList names(c10::StringType::get());
  const auto params = model->unique_named_parameters(/*trainable_only=*/true);
  for (size_t i = 0; i < params.size(); ++i) {
    names.push_back(params[i].first);
    auto it = opt.state().find(state_key(params[i].second));
    if (it == opt.state().end()) continue;
    auto& s = static_cast<torch::optim::AdamWParamState&>(*it->second);
    GenericDict entry(c10::StringType::get(), c10::AnyType::get());
    entry.insert("step", static_cast<int64_t>(s.step()));
    entry.insert("exp_avg", s.exp_avg().cpu());
    entry.insert("exp_avg_sq", s.exp_avg_sq().cpu());
    state.insert(static_cast<int64_t>(i), entry);
  }
  GenericDict optimizer(c10::StringType::get(), c10::AnyType::get());
  optimizer.insert("state", state);
  optimizer.insert("param_names", names);
  root.insert("optimizer", optimizer);
  root.insert("step", position.step);
  root.insert("epoch", position.epoch);
  root.insert("batch", position.batch);
  auto gen = at::detail::getDefaultCPUGenerator();
  {
    std::lock_guard<std::mutex> lock(gen.mutex());
    root.insert("rng_cpu", gen.get_state());
  }
  root.insert("config", to_yaml(cfg));
  io::save_pickle(path, root);
}

TrainPosition load_train_state(const std::string& path, models::DEFOMStereo& model,
                               torch::optim::AdamW& opt) {
  const io::StateDict sd = io::load_state_dict(path);
  models::check_state_dict(*model, sd, /*strict=*/true, path);
  const auto root = io::load_pickle_file(path);
  auto need = [&](const io::PyValue* v, const std::string& what) -> const io::PyValue& {
    if (!v) throw io::CheckpointError(path + ": not a defom_train checkpoint (no '" + what + "')");
    return *v;
  };
  const int64_t step = need(root.find("step"), "step").to_int();
  const int64_t epoch = need(root.find("epoch"), "epoch").to_int();
  const int64_t batch = need(root.find("batch"), "batch").to_int();
  const auto& optimizer = need(root.find("optimizer"), "optimizer");
  const auto& names = need(optimizer.find("param_names"), "optimizer.param_names");
  const auto params = model->unique_named_parameters(/*trainable_only=*/true);
  if (names.size() != params.size()) {
    throw io::CheckpointError(path + ": optimizer state covers " + std::to_string(names.size()) +
                              " parameters, the model has " + std::to_string(params.size()) +
                              " trainable ones");
  }
  for (size_t i = 0; i < params.size(); ++i) {
    if (names.items()[i].to_string() != params[i].first) {
      throw io::CheckpointError(path + ": optimizer parameter " + std::to_string(i) + " is " +
                                names.items()[i].to_string() + ", the model's is " +
                                params[i].first);
    }
  }
  const auto& state = need(optimizer.find("state"), "optimizer.state");
  std::vector<std::pair<size_t, std::unique_ptr<torch::optim::AdamWParamState>>> states;
  for (const auto& [key, entry] : state.dict_items()) {
    const int64_t i = key.to_int();
    if (i < 0 || i >= static_cast<int64_t>(params.size())) {
      throw io::CheckpointError(path + ": optimizer state index " + std::to_string(i) +
                                " out of range");
    }
    const auto& p = params[static_cast<size_t>(i)].second;
    auto s = std::make_unique<torch::optim::AdamWParamState>();
    s->step(need(entry.find("step"), "step").to_int());
    auto m = need(entry.find("exp_avg"), "exp_avg").to_tensor();
    auto v = need(entry.find("exp_avg_sq"), "exp_avg_sq").to_tensor();
    if (m.sizes() != p.sizes() || v.sizes() != p.sizes()) {
      throw io::CheckpointError(path + ": optimizer state of " +
                                params[static_cast<size_t>(i)].first + " has the wrong shape");
    }
    s->exp_avg(m.to(p.device()).clone());
    s->exp_avg_sq(v.to(p.device()).clone());
    states.emplace_back(static_cast<size_t>(i), std::move(s));
  }
  if (const auto* rng = root.find("rng_cpu")) {
    auto gen = at::detail::getDefaultCPUGenerator();
    std::lock_guard<std::mutex> lock(gen.mutex());
    try {
      gen.set_state(rng->to_tensor());  // checks the state before taking it
    } catch (const std::exception& e) {
      throw io::CheckpointError(path + ": rng_cpu is not a CPU generator state (" + e.what() + ")");
    }
  }
  // Checked: from here nothing throws for the file's content.
  models::load_state_dict(*model, sd, /*strict=*/true, path);
  for (auto& [i, s] : states) opt.state()[state_key(params[i].second)] = std::move(s);
  return {step, epoch, batch};
}

}  // namespace defom::train
