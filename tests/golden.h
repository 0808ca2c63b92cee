// Reading ../shared/golden (tensors recorded from the authors' PyTorch code). Tests that need
// it call DEFOM_REQUIRE_GOLDEN() first (golden_dir.h: skip without the folder, fail in CI).
#pragma once

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <string>

#include "golden_dir.h"
#include "io/checkpoint.h"
#include "io/config.h"

namespace defom::testing {

inline nlohmann::ordered_json golden_json(const std::string& name) {
  std::ifstream in(golden_path(name));
  return nlohmann::ordered_json::parse(in);
}

inline std::map<std::string, torch::Tensor> golden_tensors(const std::string& name) {
  std::map<std::string, torch::Tensor> out;
  for (auto& [k, v] : defom::io::read_tensor_file(golden_path(name))) out[k] = v;
  return out;
}

// max |a - b| / max(max |b|, floor): error relative to the reference tensor's scale.
inline double rel_error(const torch::Tensor& a, const torch::Tensor& b, double floor = 1e-6) {
  auto diff = (a.to(torch::kFloat64) - b.to(torch::kFloat64)).abs().max().item<double>();
  auto scale = b.to(torch::kFloat64).abs().max().item<double>();
  return diff / std::max(scale, floor);
}

inline double max_abs_error(const torch::Tensor& a, const torch::Tensor& b) {
  return (a.to(torch::kFloat64) - b.to(torch::kFloat64)).abs().max().item<double>();
}

// The model arguments a golden step file records (model.*, drop_path_rate), as a ModelConfig.
inline ModelConfig golden_model_config(const nlohmann::ordered_json& j) {
  const auto& mj = j.at("model");
  ModelConfig cfg;
  cfg.dinov2_encoder = mj.at("dinov2_encoder");
  cfg.idepth_scale = mj.at("idepth_scale");
  cfg.corr_levels = mj.at("corr_levels");
  cfg.corr_radius = mj.at("corr_radius");
  cfg.drop_path_rate = j.at("drop_path_rate");
  return cfg;
}

}  // namespace defom::testing
