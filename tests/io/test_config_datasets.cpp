// io/dataset_registry.h: one row per dataset name, the configuration's known names derived
// from it, and every row that evaluates or submits has what eval/ needs
// (tests/eval/test_submission.cpp checks the protocols and formats against it).
#include <gtest/gtest.h>

#include <set>
#include <string>

#include "io/config.h"
#include "io/dataset_registry.h"

using namespace defom;

TEST(DatasetRegistry, RowsAreUniqueAndTheConfigurationsNamesComeFromThem) {
  std::set<std::string> names, train, eval;
  for (const DatasetInfo& d : dataset_registry()) {
    EXPECT_TRUE(names.insert(d.name).second) << d.name << " twice";
    EXPECT_NE(std::string(d.root_key), "") << d.name;
    EXPECT_NE(std::string(d.folder), "") << d.name;
    EXPECT_TRUE(d.trains || d.evaluates) << d.name << " neither trains nor evaluates";
    if (*d.submission) {
      EXPECT_TRUE(d.evaluates) << d.name << " submits but is not evaluated";
    }
    if (d.trains) train.insert(d.name);
    if (d.evaluates) eval.insert(d.name);
    EXPECT_EQ(find_dataset(d.name), &d);
  }
  EXPECT_EQ(find_dataset("flyingthings"), nullptr);
  EXPECT_EQ(std::set<std::string>(known_train_datasets().begin(), known_train_datasets().end()),
            train);
  EXPECT_EQ(std::set<std::string>(known_eval_datasets().begin(), known_eval_datasets().end()),
            eval);
  // The reference's names: its fetch_dataset's and evaluate_stereo.py's.
  for (const char* n : {"sceneflow", "kitti15", "middlebury_2014", "tartan_air", "vkitti2"})
    EXPECT_TRUE(train.count(n)) << n;
  for (const char* n : {"things", "kitti12", "kitti15", "eth3d", "middlebury", "middlebury_Q"})
    EXPECT_TRUE(eval.count(n)) << n;
}
