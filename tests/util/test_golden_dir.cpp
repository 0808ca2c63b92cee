// The golden-folder skip helper (tests/golden_dir.h): skip without the folder, fail when
// DEFOM_REQUIRE_GOLDEN is set (CI), run with it. CMakeLists.txt also runs a real parity test
// with DEFOM_GOLDEN_DIR pointing nowhere, with and without DEFOM_REQUIRE_GOLDEN.
#include <gtest/gtest.h>
#include <stdlib.h>

#include <string>

#include "golden_dir.h"
#include "test_util.h"

using defom::testing::golden_action;
using defom::testing::GoldenAction;

TEST(GoldenDir, PresentFolderRunsWhateverTheVariable) {
  for (const char* v : {static_cast<const char*>(nullptr), "", "0", "1", "yes"})
    EXPECT_EQ(golden_action(true, v), GoldenAction::kRun) << (v ? v : "(unset)");
}

TEST(GoldenDir, AbsentFolderSkipsUnlessRequired) {
  EXPECT_EQ(golden_action(false, nullptr), GoldenAction::kSkip);
  EXPECT_EQ(golden_action(false, ""), GoldenAction::kSkip);
  EXPECT_EQ(golden_action(false, "0"), GoldenAction::kSkip);
  EXPECT_EQ(golden_action(false, "1"), GoldenAction::kFail);
  EXPECT_EQ(golden_action(false, "yes"), GoldenAction::kFail);
}

TEST(GoldenDir, EnvironmentOverridesTheFolder) {
  const char* old = std::getenv("DEFOM_GOLDEN_DIR");
  const std::string saved = old ? old : "";
  defom::testing::TempDir dir("golden");
  ::setenv("DEFOM_GOLDEN_DIR", dir.str().c_str(), 1);
  EXPECT_EQ(defom::testing::golden_dir(), dir.str());
  EXPECT_EQ(defom::testing::golden_path("numbers.json"), dir.str() + "/numbers.json");
  EXPECT_FALSE(defom::testing::golden_available());
  { std::ofstream(dir.file("FILL.md")) << "marker\n"; }
  EXPECT_TRUE(defom::testing::golden_available());
  if (old) {
    ::setenv("DEFOM_GOLDEN_DIR", saved.c_str(), 1);
  } else {
    ::unsetenv("DEFOM_GOLDEN_DIR");
  }
}
