// The resume point of a run (latest.pth): weights, AdamW's state in PyTorch's layout, the global
// step, the loader's position and the CPU generator's state, with the resolved config. Plain
// torch.save files (io/checkpoint.h), written atomically.
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <string>

#include "io/config.h"
#include "models/defom_stereo.h"

namespace defom::train {

struct TrainPosition {
  int64_t step = 0;   // global steps done
  int64_t epoch = 0;  // the loader's next batch: (epoch, batch)
  int64_t batch = 0;
};

void save_train_state(const std::string& path, const models::DEFOMStereo& model,
                      torch::optim::AdamW& opt, const TrainPosition& position, const Config& cfg);

// All or nothing: every part of the file is read and checked before the model, the optimizer
// or the generator change, so a refused file (io::CheckpointError naming it and the problem)
// leaves them as they were.
TrainPosition load_train_state(const std::string& path, models::DEFOMStereo& model,
                               torch::optim::AdamW& opt);

}  // namespace defom::train
