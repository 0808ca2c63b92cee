// Internal to the metrics (eval/metrics.cpp, eval/protocols.cpp, eval/metrics_report.cpp).
#pragma once

#include <cstdio>
#include <string>

namespace defom::eval::detail {

// printf of one double (the reference's "%f" lines, table cells).
inline std::string printf_string(const char* fmt, double v) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), fmt, v);
  return buf;
}

}  // namespace defom::eval::detail
