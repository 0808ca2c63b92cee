#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <regex>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "test_util.h"
#include "util/atomic_file.h"

namespace fs = std::filesystem;
using defom::testing::slurp;
using defom::testing::TempDir;
using defom::util::atomic_temp_path;
using defom::util::write_file_atomic;

namespace {

// All names in `dir` (recursively), relative to it.
std::vector<std::string> listing(const fs::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    names.push_back(fs::relative(e.path(), dir).string());
  }
  std::sort(names.begin(), names.end());
  return names;
}

bool has_temp_files(const fs::path& dir) {
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    if (e.path().filename().string().find(".tmp.") != std::string::npos) return true;
  }
  return false;
}

}  // namespace

TEST(AtomicFile, WritesBytesAndLeavesNoTempFile) {
  TempDir dir("atomic");
  const std::string target = dir.file("out.bin");
  std::string bytes = "hello";
  bytes += '\0';
  bytes += "world\n";
  write_file_atomic(target, bytes);
  EXPECT_EQ(slurp(target), bytes);
  EXPECT_EQ(listing(dir.path()), std::vector<std::string>{"out.bin"});
}

TEST(AtomicFile, WritesEmptyFile) {
  TempDir dir("atomic");
  const std::string target = dir.file("empty");
  write_file_atomic(target, std::string());
  EXPECT_TRUE(fs::is_regular_file(target));
  EXPECT_EQ(fs::file_size(target), 0u);
  EXPECT_FALSE(has_temp_files(dir.path()));
}

TEST(AtomicFile, OverwritesExistingFile) {
  TempDir dir("atomic");
  const std::string target = dir.file("out.txt");
  write_file_atomic(target, std::string("first version, rather long"));
  write_file_atomic(target, std::string("second"));
  EXPECT_EQ(slurp(target), "second");
  EXPECT_EQ(listing(dir.path()), std::vector<std::string>{"out.txt"});
}

TEST(AtomicFile, CreatesParentDirectories) {
  TempDir dir("atomic");
  const std::string target = dir.file("a/b/c/out.txt");
  write_file_atomic(target, std::string("x"));
  EXPECT_EQ(slurp(target), "x");
  EXPECT_FALSE(has_temp_files(dir.path()));
}

TEST(AtomicFile, TempPathKeepsExtensionAndDirectory) {
  const std::string pid = std::to_string(::getpid());
  const std::string a = atomic_temp_path("/some/dir/out.png");
  const std::string b = atomic_temp_path("/some/dir/out.png");
  EXPECT_NE(a, b);
  EXPECT_TRUE(std::regex_match(a, std::regex("/some/dir/out\\.tmp\\." + pid + "\\.[0-9]+\\.png")))
      << a;
  EXPECT_EQ(fs::path(a).parent_path(), fs::path("/some/dir"));
  EXPECT_TRUE(
      std::regex_match(atomic_temp_path("noext"), std::regex("noext\\.tmp\\." + pid + "\\.[0-9]+")))
      << atomic_temp_path("noext");
  EXPECT_TRUE(std::regex_match(atomic_temp_path("d/x.tar.gz"),
                               std::regex("d/x\\.tar\\.tmp\\." + pid + "\\.[0-9]+\\.gz")));
}

TEST(AtomicFile, CallbackWithImwriteUsesExtension) {
  TempDir dir("atomic");
  const std::string target = dir.file("img.png");
  cv::Mat img(4, 5, CV_8UC3, cv::Scalar(1, 2, 3));
  write_file_atomic(target, [&](const std::string& tmp) {
    EXPECT_EQ(fs::path(tmp).extension(), ".png");
    EXPECT_EQ(fs::path(tmp).parent_path(), dir.path());
    ASSERT_TRUE(cv::imwrite(tmp, img));
  });
  cv::Mat back = cv::imread(target, cv::IMREAD_UNCHANGED);
  ASSERT_FALSE(back.empty());
  EXPECT_EQ(cv::norm(back, img, cv::NORM_INF), 0.0);
  EXPECT_EQ(listing(dir.path()), std::vector<std::string>{"img.png"});
}

TEST(AtomicFile, ExistingFileSurvivesThrowingWriter) {
  TempDir dir("atomic");
  const std::string target = dir.file("keep.txt");
  write_file_atomic(target, std::string("precious"));
  struct WriterFailure : std::runtime_error {
    using std::runtime_error::runtime_error;
  };
  EXPECT_THROW(write_file_atomic(target,
                                 [&](const std::string& tmp) {
                                   std::ofstream(tmp) << "partial garbage";
                                   throw WriterFailure("disk on fire");
                                 }),
               WriterFailure);
  EXPECT_EQ(slurp(target), "precious");
  EXPECT_EQ(listing(dir.path()), std::vector<std::string>{"keep.txt"});
}

TEST(AtomicFile, WriterThatCreatesNothingIsAnError) {
  TempDir dir("atomic");
  const std::string target = dir.file("keep.txt");
  write_file_atomic(target, std::string("precious"));
  try {
    write_file_atomic(target, [](const std::string&) {});
    FAIL() << "expected an exception";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find(target), std::string::npos) << e.what();
  }
  EXPECT_EQ(slurp(target), "precious");
  EXPECT_FALSE(has_temp_files(dir.path()));
}

TEST(AtomicFile, RenameOntoDirectoryFailsCleanly) {
  TempDir dir("atomic");
  const std::string target = dir.file("adir");
  fs::create_directories(fs::path(target) / "inner");
  try {
    write_file_atomic(target, std::string("data"));
    FAIL() << "expected an exception";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find(target), std::string::npos) << e.what();
  }
  EXPECT_TRUE(fs::is_directory(fs::path(target) / "inner"));
  EXPECT_FALSE(has_temp_files(dir.path()));
}

TEST(AtomicFile, ParentIsAFileFailsWithPath) {
  TempDir dir("atomic");
  const std::string blocker = dir.file("blocker");
  write_file_atomic(blocker, std::string("i am a file"));
  const std::string target = dir.file("blocker/sub/out.txt");
  try {
    write_file_atomic(target, std::string("data"));
    FAIL() << "expected an exception";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find(target), std::string::npos) << e.what();
  }
  EXPECT_EQ(slurp(blocker), "i am a file");
  EXPECT_FALSE(has_temp_files(dir.path()));
}

TEST(AtomicFile, RejectsPathsWithoutFileName) {
  EXPECT_THROW(write_file_atomic("", std::string("x")), std::runtime_error);
  TempDir dir("atomic");
  EXPECT_THROW(write_file_atomic(dir.path().string() + "/", std::string("x")), std::runtime_error);
  EXPECT_THROW(write_file_atomic(dir.file(".."), std::string("x")), std::runtime_error);
  EXPECT_FALSE(has_temp_files(dir.path()));
}

TEST(AtomicFile, ConcurrentWritersNeverShowPartialFiles) {
  TempDir dir("atomic");
  const std::string target = dir.file("shared.txt");
  constexpr int kThreads = 4;
  constexpr int kWrites = 50;
  std::vector<std::string> contents;
  for (int t = 0; t < kThreads; ++t) contents.push_back(std::string(10000 + t, char('a' + t)));
  std::atomic<bool> bad{false};
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < kWrites; ++i) {
        write_file_atomic(target, contents[t]);
        const std::string now = slurp(target);
        bool ok = false;
        for (const auto& c : contents) ok = ok || now == c;
        if (!ok) bad = true;
      }
    });
  }
  for (auto& th : threads) th.join();
  EXPECT_FALSE(bad.load());
  EXPECT_EQ(listing(dir.path()), std::vector<std::string>{"shared.txt"});
}

// ---- stale temporaries of killed writers -----------------------------------------------------

namespace {
// The pid of a process that has exited and been reaped (not reused within the test, in practice).
pid_t dead_pid() {
  const pid_t pid = ::fork();
  if (pid == 0) ::_exit(0);
  int status = 0;
  ::waitpid(pid, &status, 0);
  return pid;
}
}  // namespace

TEST(AtomicFile, TempFilePidParsesOnlyTemporaryNames) {
  const std::string mine = fs::path(atomic_temp_path("/x/latest.pth")).filename().string();
  EXPECT_EQ(defom::util::temp_file_pid(mine), static_cast<long>(::getpid()));
  EXPECT_EQ(defom::util::temp_file_pid("latest.tmp.123.4.pth"), 123);
  EXPECT_EQ(defom::util::temp_file_pid("config.tmp.77.0.yaml"), 77);
  EXPECT_EQ(defom::util::temp_file_pid("noext.tmp.5.6"), 5);
  for (const char* other : {"latest.pth", "latest.tmp.pth", "latest.tmp.12.pth", "a.tmp.x.1.pth",
                            "a.tmp.1.2.tar.gz", "1000_run.pth", "tmp.1.2"})
    EXPECT_EQ(defom::util::temp_file_pid(other), -1) << other;
}

TEST(AtomicFile, ProcessAlive) {
  EXPECT_TRUE(defom::util::process_alive(::getpid()));
  EXPECT_TRUE(defom::util::process_alive(1));  // init: another user's, still alive
  EXPECT_FALSE(defom::util::process_alive(dead_pid()));
  EXPECT_FALSE(defom::util::process_alive(0));
  EXPECT_FALSE(defom::util::process_alive(-1));
}

// A killed writer's temporary is removed at the next start; a live process's (this one's, a
// concurrent writer's) and every other file are kept.
TEST(AtomicFile, RemoveStaleTemporariesKeepsLiveProcessesFiles) {
  TempDir dir("atomic");
  const pid_t dead = dead_pid();
  ASSERT_FALSE(defom::util::process_alive(dead));
  const pid_t live = ::getppid();  // alive: it is running this test
  ASSERT_TRUE(defom::util::process_alive(live));
  auto name = [](long pid, int seq, const char* stem, const char* ext) {
    return std::string(stem) + ".tmp." + std::to_string(pid) + "." + std::to_string(seq) + ext;
  };
  const std::vector<std::string> stale = {name(dead, 0, "latest", ".pth"),
                                          name(dead, 3, "config", ".yaml")};
  const std::vector<std::string> kept = {name(live, 1, "latest", ".pth"),
                                         name(::getpid(), 2, "latest", ".pth"),
                                         "latest.pth",
                                         "1000_run.pth",
                                         "notes.txt",
                                         name(dead, 0, "latest", ".tar.gz")};
  for (const auto& f : stale) std::ofstream(dir.file(f)) << "partial";
  for (const auto& f : kept) std::ofstream(dir.file(f)) << "keep";
  fs::create_directories(dir.path() / name(dead, 9, "sub", ""));  // a directory: never removed

  auto removed = defom::util::remove_stale_temporaries(dir.str());
  std::sort(removed.begin(), removed.end());
  std::vector<std::string> want;
  for (const auto& f : stale) want.push_back(dir.file(f));
  std::sort(want.begin(), want.end());
  EXPECT_EQ(removed, want);
  for (const auto& f : stale) EXPECT_FALSE(fs::exists(dir.file(f))) << f;
  for (const auto& f : kept) EXPECT_TRUE(fs::exists(dir.file(f))) << f;
  EXPECT_TRUE(fs::is_directory(dir.path() / name(dead, 9, "sub", "")));
  // Nothing left to remove; a missing directory is not an error.
  EXPECT_TRUE(defom::util::remove_stale_temporaries(dir.str()).empty());
  EXPECT_TRUE(defom::util::remove_stale_temporaries(dir.file("missing")).empty());
}

// Every writer of the project goes through util/atomic_file (temporary + fsync + rename): no
// other source renames files, syncs them, names temporaries, or opens a file for writing other
// than a write_file_atomic temporary. Append-only logs (run_log, tfevents) open for appending.
TEST(AtomicFile, EveryWriterGoesThroughTheHelper) {
  const fs::path root(DEFOM_SOURCE_DIR);
  const std::regex forbidden(
      R"(\brename\s*\(|\bfsync\s*\(|"\.tmp\."|std::ofstream|\bimwrite\s*\(|O_TRUNC)");
  // fopen for writing ("w", "wb", "w+"...) only of the temporary a write_file_atomic callback got.
  const std::regex fopen_write(R"re(fopen\s*\(([^,]*),\s*"w)re");
  int files = 0;
  for (const char* top : {"src", "apps"}) {
    for (const auto& e : fs::recursive_directory_iterator(root / top)) {
      const std::string ext = e.path().extension().string();
      if (!e.is_regular_file() || (ext != ".cpp" && ext != ".h")) continue;
      const std::string rel = fs::relative(e.path(), root).string();
      if (rel.rfind("src/util/atomic_file.", 0) == 0) continue;
      ++files;
      std::istringstream in(slurp(e.path().string()));
      std::string line;
      for (int n = 1; std::getline(in, line); ++n) {
        const auto code = line.substr(0, line.find("//"));
        EXPECT_FALSE(std::regex_search(code, forbidden)) << rel << ":" << n << ": " << line;
        std::smatch m;
        if (std::regex_search(code, m, fopen_write)) {
          EXPECT_NE(m[1].str().find("tmp"), std::string::npos)
              << rel << ":" << n << ": writes a file outside write_file_atomic: " << line;
        }
      }
    }
  }
  EXPECT_GT(files, 50);
}
