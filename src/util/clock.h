// Seconds on the monotonic clock, for timing intervals (benchmarks).
#pragma once

#include <chrono>

namespace defom::util {

inline double monotonic_seconds() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

}  // namespace defom::util
