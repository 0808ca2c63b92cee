// The datasets defom knows by name: one row each, read by the configuration's checks
// (train.train_datasets, eval.datasets, train.val_dataset), the data layer's roots
// (data.roots.<root_key>, else data.datasets_root/<folder>), evaluation and submissions. Adding a
// dataset is one row here, one reader in data/ (make_dataset dispatches on the name) and a test.
// Users' own data (custom:<name>) needs none of it. Torch-free.
#pragma once

#include <string>
#include <vector>

namespace defom {

struct DatasetInfo {
  const char* name;        // the reference's name (fetch_dataset, evaluate_stereo.py)
  const char* root_key;    // data.roots.<root_key>; the Middlebury sets share one root
  const char* folder;      // default folder under data.datasets_root
  bool trains;             // a train.train_datasets entry
  bool evaluates;          // an eval.datasets entry (its protocol: eval/protocols.cpp)
  const char* submission;  // benchmark submission format (kitti | middlebury | eth3d), or ""
};

// Every row, in the order error messages list them.
const std::vector<DatasetInfo>& dataset_registry();

// The row of `name`, or nullptr.
const DatasetInfo* find_dataset(const std::string& name);

}  // namespace defom
