// The layering rule of docs/ARCHITECTURE.md, checked on every #include of src/: a file includes
// its own folder and folders of lower layers only, so no folder includes a higher one and no two
// folders include each other.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <map>
#include <regex>
#include <string>

namespace fs = std::filesystem;

namespace {

// The layers, lowest first; folders of one layer do not include each other.
const std::map<std::string, int>& layers() {
  static const std::map<std::string, int> l = {
      {"util", 0}, {"io", 1},    {"geometry", 2}, {"viz", 2},   {"models", 3},
      {"data", 3}, {"synth", 3}, {"infer", 4}, {"eval", 5}, {"train", 6}, {"run", 7}};
  return l;
}

}  // namespace

TEST(Layering, EveryIncludeRunsToTheSameFolderOrALowerLayer) {
  const fs::path src = fs::path(DEFOM_SOURCE_DIR) / "src";
  const std::regex include_re("^\\s*#\\s*include\\s+\"([a-z_]+)/[^\"]+\"");
  int files = 0, includes = 0;
  for (const auto& entry : fs::recursive_directory_iterator(src)) {
    if (!entry.is_regular_file()) continue;
    const std::string ext = entry.path().extension().string();
    if (ext != ".h" && ext != ".cpp") continue;
    const std::string folder = fs::relative(entry.path(), src).begin()->string();
    ASSERT_TRUE(layers().count(folder)) << "src/" << folder << "/ has no layer in this test and "
                                        << "docs/ARCHITECTURE.md: add it to both";
    ++files;
    std::ifstream in(entry.path());
    std::string line;
    int number = 0;
    while (std::getline(in, line)) {
      ++number;
      std::smatch m;
      if (!std::regex_search(line, m, include_re)) continue;
      const std::string target = m[1];
      if (!layers().count(target)) continue;  // a system or library header ("CLI/", ...)
      ++includes;
      if (target == folder) continue;
      EXPECT_LT(layers().at(target), layers().at(folder))
          << fs::relative(entry.path(), src).string() << ":" << number << " includes " << target
          << "/ (layer " << layers().at(target) << ") from " << folder << "/ (layer "
          << layers().at(folder) << ")";
    }
  }
  EXPECT_GT(files, 100);
  EXPECT_GT(includes, 250);
}
