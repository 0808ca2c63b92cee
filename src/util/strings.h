// Small string helpers shared by the parsers (calibration files, sweep grids) and the file
// layouts (dataset readers, submissions). Torch-free.
#pragma once

#include <string>

namespace defom::util {

// `s` without leading and trailing spaces, tabs, carriage returns and newlines.
inline std::string trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r\n");
  if (b == std::string::npos) return "";
  return s.substr(b, s.find_last_not_of(" \t\r\n") - b + 1);
}

// `dir`/`name` with one slash between them; `name` alone when `dir` is empty.
inline std::string join_path(const std::string& dir, const std::string& name) {
  if (dir.empty()) return name;
  if (dir.back() == '/') return dir + name;
  return dir + "/" + name;
}

}  // namespace defom::util
