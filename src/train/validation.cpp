#include "train/validation.h"

#include <chrono>
#include <cstdlib>
#include <string>
#include <thread>

#include "eval/evaluate.h"
#include "infer/predictor.h"
#include "train/distributed.h"
#include "util/clock.h"

namespace defom::train {

namespace {

// Test hook: DEFOM_TEST_VALIDATION_DELAY_S=<seconds> adds that much time to each image of a
// sharded validation, so that tests/train/test_distributed.cpp can make a validation outlast
// dist.timeout_s without a naturally long one. Unset (as outside tests): no delay.
double test_validation_delay_s() {
  const char* v = std::getenv("DEFOM_TEST_VALIDATION_DELAY_S");
  return v ? std::atof(v) : 0.0;
}

// Validation sharded over the ranks: each evaluates every world-th image, and the numbers are
// summed through the store-gated all-reduce whose wait is bounded by progress, not by the
// validation's length (a Things validation outlasts the 30-minute collective timeout on CPUs).
eval::Shard validation_shard(Distributed& dist, int64_t step) {
  const std::string tag = "validation/" + std::to_string(step);
  eval::Shard shard;
  shard.rank = dist.rank();
  shard.count = dist.world_size();
  shard.progress = [&dist, tag, delay_s = test_validation_delay_s()] {
    if (delay_s > 0) std::this_thread::sleep_for(std::chrono::duration<double>(delay_s));
    dist.work_progress(tag);
  };
  shard.all_reduce_sum = [&dist, tag](std::vector<double>& v) {
    v = dist.work_sum(tag, v, "validation");
  };
  return shard;
}

}  // namespace

ValidationResult validate_model(models::DEFOMStereo& model, const Config& cfg,
                                const data::StereoDataset& set, const eval::Protocol& protocol,
                                Distributed* dist, int64_t step, std::ostream& log) {
  model->eval();
  infer::Predictor predictor(model, cfg.eval.valid_iters, cfg.eval.scale_iters);
  eval::EvaluateOptions eo;
  eo.log = &log;
  eo.per_image_lines = false;
  if (dist) eo.shard = validation_shard(*dist, step);
  const double t0 = util::monotonic_seconds();
  ValidationResult r;
  r.summary = eval::evaluate_dataset(predictor, set, protocol, eo).accumulator.summary();
  r.seconds = util::monotonic_seconds() - t0;
  return r;
}

}  // namespace defom::train
