// Where the golden tensors of the reference live (../shared/golden beside the checkout) and what
// a test that needs them does without them: the one skip helper of the suite (torch-free).
//
// Every such test starts with DEFOM_REQUIRE_GOLDEN(). Without the folder it skips with a
// message, so that a clone without ../shared/golden still builds and tests; with the environment
// variable DEFOM_REQUIRE_GOLDEN set (to anything but "" or "0"; .ci/run sets it) it fails
// instead, so that CI cannot go green with the parity tests silently skipped.
// DEFOM_GOLDEN_DIR in the environment overrides the folder the build found.
#pragma once

#include <gtest/gtest.h>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <string>

namespace defom::testing {

inline std::string golden_dir() {
  const char* env = std::getenv("DEFOM_GOLDEN_DIR");
  return env != nullptr && *env != '\0' ? std::string(env) : std::string(DEFOM_GOLDEN_DIR);
}

inline std::string golden_path(const std::string& name) { return golden_dir() + "/" + name; }

// FILL.md marks the folder (every golden set ships with it).
inline bool golden_available() { return std::filesystem::exists(golden_path("FILL.md")); }

enum class GoldenAction { kRun, kSkip, kFail };

// The decision of DEFOM_REQUIRE_GOLDEN(): `require` is the value of the environment variable
// DEFOM_REQUIRE_GOLDEN (null when unset).
inline GoldenAction golden_action(bool available, const char* require) {
  if (available) return GoldenAction::kRun;
  const bool required = require != nullptr && *require != '\0' && std::strcmp(require, "0") != 0;
  return required ? GoldenAction::kFail : GoldenAction::kSkip;
}

inline GoldenAction golden_action() {
  return golden_action(golden_available(), std::getenv("DEFOM_REQUIRE_GOLDEN"));
}

}  // namespace defom::testing

#define DEFOM_REQUIRE_GOLDEN()                                                                     \
  do {                                                                                             \
    const ::defom::testing::GoldenAction defom_golden_action_ = ::defom::testing::golden_action(); \
    if (defom_golden_action_ == ::defom::testing::GoldenAction::kFail) {                           \
      GTEST_FAIL() << "golden folder " << ::defom::testing::golden_dir()                           \
                   << " not found and DEFOM_REQUIRE_GOLDEN is set: the parity tests must run";     \
    } else if (defom_golden_action_ == ::defom::testing::GoldenAction::kSkip) {                    \
      GTEST_SKIP() << "golden folder " << ::defom::testing::golden_dir()                           \
                   << " not found (it ships beside the checkout as ../shared/golden); "            \
                      "skipping parity test";                                                      \
    }                                                                                              \
  } while (0)
