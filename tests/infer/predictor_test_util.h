// The small deterministic model of the inference and evaluation tests: the RAFT-Stereo baseline
// (no DAv2 parts, no scale update) with the FILL.md weights, two delta iterations.
#pragma once

#include <memory>

#include "infer/predictor.h"
#include "io/config.h"

namespace defom::testing {

// A configuration of `model` run for `iters` test-mode iterations, `scale_iters` of them scale
// updates (eval.valid_iters, eval.scale_iters: what a Predictor reads).
inline Config predictor_config(const ModelConfig& model, int iters, int scale_iters) {
  Config c;
  c.model = model;
  c.eval.valid_iters = iters;
  c.eval.scale_iters = scale_iters;
  return c;
}

inline std::unique_ptr<infer::Predictor> tiny_baseline_predictor() {
  ModelConfig m;
  m.use_defom_context = m.use_defom_feature = m.depth_init = m.scale_update = false;
  infer::PredictorOptions po;
  po.fill_deterministic = true;
  return std::make_unique<infer::Predictor>(predictor_config(m, 2, 0), po);
}

}  // namespace defom::testing
