// Training validation every train.val_freq steps: the model in eval mode through a Predictor of
// eval.valid_iters / eval.scale_iters, on the validation set with its protocol; in a distributed
// run each rank scores its shard and the numbers are summed (eval::Shard), so every rank gets the
// whole set's summary.
#pragma once

#include <cstdint>
#include <ostream>

#include "eval/metrics.h"
#include "io/config.h"
#include "models/defom_stereo.h"

namespace defom::data {
class StereoDataset;
}

namespace defom::train {

class Distributed;

struct ValidationResult {
  eval::DatasetSummary summary;
  double seconds = 0;
};

// Leaves the model in eval mode (the caller restores its training mode). `dist` may be null.
ValidationResult validate_model(models::DEFOMStereo& model, const Config& cfg,
                                const data::StereoDataset& set, const eval::Protocol& protocol,
                                Distributed* dist, int64_t step, std::ostream& log);

}  // namespace defom::train
