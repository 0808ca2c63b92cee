#include "util/huge_pages.h"

#include <unistd.h>

#include <cstdlib>
#include <fstream>
#include <iterator>

namespace defom::util {

namespace {

constexpr const char* kTunable = "glibc.malloc.hugetlb";

std::string tunables() {
  const char* t = std::getenv("GLIBC_TUNABLES");
  return t ? t : "";
}

bool kernel_offers_huge_pages() {
  std::ifstream f("/sys/kernel/mm/transparent_hugepage/enabled");
  const std::string s((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  return !s.empty() && s.find("[never]") == std::string::npos;
}

std::string executable_name() {
  char buf[4096];
  const ssize_t n = readlink("/proc/self/exe", buf, sizeof(buf) - 1);
  if (n <= 0) return "";
  const std::string path(buf, static_cast<size_t>(n));
  return path.substr(path.find_last_of('/') + 1);
}

}  // namespace

void reexec_with_transparent_huge_pages(const std::string& program, char** argv) {
  const std::string t = tunables();
  if (t.find(kTunable) != std::string::npos || system_malloc_requested() ||
      !kernel_offers_huge_pages() || executable_name() != program) {
    return;
  }
  const std::string value = (t.empty() ? "" : t + ":") + kTunable + "=1";
  if (setenv("GLIBC_TUNABLES", value.c_str(), 1) != 0) return;
  execv("/proc/self/exe", argv);
  // Not run again: go on with 4 KB pages (the variable, now set, stops any retry).
}

bool system_malloc_requested() { return std::getenv("DEFOM_SYSTEM_MALLOC") != nullptr; }

bool heap_uses_transparent_huge_pages() {
  return tunables().find(std::string(kTunable) + "=1") != std::string::npos;
}

}  // namespace defom::util
