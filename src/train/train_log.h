// What rank 0 logs of a run: a progress line every train.log_freq steps (the means over them and
// the learning rate), the same scalars in <log_dir>/<name>/train.jsonl and as TensorBoard events
// (train/<scalar>), and each validation (val/epe, val/bad). Other ranks log nothing.
#pragma once

#include <cstdint>
#include <memory>
#include <ostream>

#include "eval/metrics.h"
#include "io/config.h"
#include "train/step.h"
#include "util/run_log.h"
#include "util/tfevents.h"

namespace defom::train {

class TrainLog {
 public:
  TrainLog(const TrainConfig& train, bool main, std::ostream& log, int64_t start_step);

  // The scalars of step `step` (1-based: steps done); written when log_freq steps have gathered
  // and at `end`, the last step of this session. `skipped`: samples the loader skipped so far.
  void step(int64_t step, int64_t end, const StepStats& stats, double lr, int64_t skipped);
  void validation(int64_t step, const eval::DatasetSummary& summary, double seconds);

 private:
  bool main_;
  std::ostream& log_;
  util::RunningMeans means_;
  util::Progress progress_;
  std::unique_ptr<util::EventWriter> events_;
  std::unique_ptr<util::JsonlLog> jsonl_;
};

}  // namespace defom::train
