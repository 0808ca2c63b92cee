// Shared helpers of the libFuzzer harnesses: a private scratch directory for the readers that
// take a path, and the seed-corpus hook.
//
// Seeds: every harness writes its own seed files with the project's writers when started with
// DEFOM_FUZZ_WRITE_SEEDS=<dir> (scripts/fuzz.sh --seeds), so the committed corpus under
// fuzz/corpus/<harness>/ is reproducible and never copied from real data sets.
#pragma once

#include <unistd.h>

#include <cctype>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iostream>
#include <string>

namespace defom::fuzz {

// A directory of this process only (in /dev/shm when available: the per-input file writes then
// stay in memory), removed at exit.
inline const std::string& scratch_dir() {
  static const std::string dir = [] {
    namespace fs = std::filesystem;
    std::error_code ec;
    const fs::path base =
        fs::is_directory("/dev/shm", ec) ? fs::path("/dev/shm") : fs::temp_directory_path();
    const fs::path d = base / ("defom_fuzz_" + std::to_string(::getpid()));
    fs::create_directories(d);
    static struct Cleanup {
      fs::path p;
      ~Cleanup() {
        std::error_code e;
        fs::remove_all(p, e);
      }
    } cleanup{d};
    return d.string();
  }();
  return dir;
}

inline std::string scratch_file(const std::string& name) { return scratch_dir() + "/" + name; }

// Writes bytes to path (plain write: the reader under test is the point, not atomicity).
inline void put_file(const std::string& path, const uint8_t* data, size_t size) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
  if (!out) {
    std::cerr << "fuzz: cannot write " << path << "\n";
    std::abort();
  }
}
inline void put_file(const std::string& path, const std::string& bytes) {
  put_file(path, reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size());
}

// True when `data` starts with the signature of a format io::imread_safe accepts (PNG, JPEG,
// OpenEXR); see fuzz_dataset_decode.cpp for why a harness needs it.
inline bool known_image_magic(const uint8_t* data, size_t size) {
  const std::string head(reinterpret_cast<const char*>(data), size < 8 ? size : 8);
  auto starts = [&](const char* magic, size_t n) { return head.compare(0, n, magic, n) == 0; };
  return starts("\x89PNG\r\n\x1a\n", 8) || starts("\xff\xd8\xff", 3) || starts("v/1\x01", 4);
}

// A failed invariant: abort so that libFuzzer records the input as a crash.
#define DEFOM_FUZZ_CHECK(cond, msg)                                        \
  do {                                                                     \
    if (!(cond)) {                                                         \
      std::cerr << "fuzz check failed: " #cond ": " << (msg) << std::endl; \
      std::abort();                                                        \
    }                                                                      \
  } while (0)

// When DEFOM_FUZZ_WRITE_SEEDS is set: creates that directory, calls write(dir) and exits.
inline void maybe_write_seeds(const std::function<void(const std::string& dir)>& write) {
  const char* dir = std::getenv("DEFOM_FUZZ_WRITE_SEEDS");
  if (dir == nullptr || *dir == '\0') return;
  std::filesystem::create_directories(dir);
  write(dir);
  std::exit(0);
}

}  // namespace defom::fuzz
