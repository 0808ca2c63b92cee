#include "util/atomic_file.h"

#include <fcntl.h>
#include <signal.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <regex>
#include <stdexcept>
#include <system_error>

namespace defom::util {

namespace fs = std::filesystem;

namespace {

std::atomic<unsigned long long> g_seq{0};

void remove_quietly(const std::string& p) {
  std::error_code ec;
  fs::remove(p, ec);
}

// fsync of `path` (a file or a directory) opened read-only. Returns 0 or the errno.
int sync_path(const std::string& path, bool directory) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC | (directory ? O_DIRECTORY : 0));
  if (fd < 0) return errno;
  int err = ::fsync(fd) == 0 ? 0 : errno;
  // Some file systems cannot sync a directory (EINVAL): nothing more can be done there.
  if (directory && err == EINVAL) err = 0;
  if (::close(fd) != 0 && err == 0) err = errno;
  return err;
}

}  // namespace

std::string atomic_temp_path(const std::string& path) {
  const fs::path target(path);
  const fs::path name = target.filename();
  if (path.empty() || name.empty() || name == "." || name == "..") {
    throw std::runtime_error("'" + path + "': not a file path");
  }
  const std::string tmp_name = name.stem().string() + ".tmp." + std::to_string(::getpid()) + "." +
                               std::to_string(g_seq.fetch_add(1)) + name.extension().string();
  return (target.parent_path() / tmp_name).string();
}

void write_file_atomic(const std::string& path,
                       const std::function<void(const std::string& tmp_path)>& writer) {
  const std::string tmp = atomic_temp_path(path);  // validates `path`
  const fs::path parent = fs::path(path).parent_path();
  if (!parent.empty()) {
    std::error_code ec;
    fs::create_directories(parent, ec);
    if (ec) {
      throw std::runtime_error(path + ": cannot create directory '" + parent.string() +
                               "': " + ec.message());
    }
  }
  try {
    writer(tmp);
  } catch (...) {
    remove_quietly(tmp);
    throw;
  }
  std::error_code ec;
  if (!fs::is_regular_file(tmp, ec)) {
    remove_quietly(tmp);
    throw std::runtime_error(path + ": write failed: the writer did not create '" + tmp + "'");
  }
  // The data reaches the disk before the name points at it.
  if (const int err = sync_path(tmp, false); err != 0) {
    remove_quietly(tmp);
    throw std::runtime_error(path + ": cannot sync '" + tmp + "': " + std::strerror(err));
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    const int err = errno;
    remove_quietly(tmp);
    throw std::runtime_error(path + ": cannot rename '" + tmp + "' over it: " + std::strerror(err));
  }
  // And the rename itself (the directory entry) is durable.
  const std::string dir = parent.empty() ? std::string(".") : parent.string();
  if (const int err = sync_path(dir, true); err != 0) {
    throw std::runtime_error(path + ": written, but its directory '" + dir +
                             "' cannot be synced: " + std::strerror(err));
  }
}

long temp_file_pid(const std::string& file_name) {
  // <stem>.tmp.<pid>.<seq><ext>, <ext> = "" or "." without further dots (path::extension).
  static const std::regex pattern(R"(^.*\.tmp\.([0-9]{1,9})\.[0-9]+(\.[^.]*)?$)");
  std::smatch m;
  if (!std::regex_match(file_name, m, pattern)) return -1;
  return std::stol(m[1].str());
}

bool process_alive(long pid) {
  if (pid <= 0) return false;
  if (::kill(static_cast<pid_t>(pid), 0) == 0) return true;
  return errno == EPERM;  // exists, owned by another user
}

std::vector<std::string> remove_stale_temporaries(const std::string& dir) {
  std::vector<std::string> removed;
  std::error_code ec;
  fs::directory_iterator it(dir, ec);
  if (ec) return removed;
  for (const auto& entry : it) {
    std::error_code type_ec;
    if (!entry.is_regular_file(type_ec)) continue;
    const long pid = temp_file_pid(entry.path().filename().string());
    if (pid <= 0 || pid == static_cast<long>(::getpid()) || process_alive(pid)) continue;
    std::error_code rm_ec;
    if (fs::remove(entry.path(), rm_ec)) removed.push_back(entry.path().string());
  }
  return removed;
}

void write_file_atomic(const std::string& path, const std::string& bytes) {
  write_file_atomic(path, [&](const std::string& tmp) {
    std::FILE* f = std::fopen(tmp.c_str(), "wb");
    if (f == nullptr) {
      const int err = errno;
      throw std::runtime_error(path + ": cannot create '" + tmp + "': " + std::strerror(err));
    }
    const size_t written = bytes.empty() ? 0 : std::fwrite(bytes.data(), 1, bytes.size(), f);
    int err = written == bytes.size() ? 0 : errno;
    if (std::fflush(f) != 0 && err == 0) err = errno;
    if (std::fclose(f) != 0 && err == 0) err = errno;
    if (err != 0 || written != bytes.size()) {
      throw std::runtime_error(path + ": write failed after " + std::to_string(written) + " of " +
                               std::to_string(bytes.size()) +
                               " bytes: " + std::strerror(err != 0 ? err : EIO));
    }
  });
}

}  // namespace defom::util
