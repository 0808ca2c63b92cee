// The small deterministic model of the inference and evaluation tests: the RAFT-Stereo baseline
// (no DAv2 parts, no scale update) with the FILL.md weights, two delta iterations.
#pragma once

#include <memory>

#include "infer/predictor.h"
#include "io/config.h"

namespace defom::testing {

inline std::unique_ptr<infer::Predictor> tiny_baseline_predictor() {
  ModelConfig m;
  m.use_defom_context = m.use_defom_feature = m.depth_init = m.scale_update = false;
  infer::PredictorOptions po;
  po.fill_deterministic = true;
  po.iters = 2;
  po.scale_iters = 0;
  return std::make_unique<infer::Predictor>(m, po);
}

}  // namespace defom::testing
