// A training process killed (SIGKILL) while it writes latest.pth never loses the previous
// checkpoint: latest.pth always loads, completely, with the project's loaders, and a run resumes
// from it. The binary is the real defom_train (built beside the tests: DEFOM_BINARY_DIR) on a
// tiny synthetic Scene Flow tree; every step saves latest.pth (~130 MB for the baseline model:
// weights + AdamW state).
//
// The kill lands before the rename by construction, not by luck: the test polls the run folder
// for the temporary file that util::write_file_atomic creates (latest.tmp.<pid>.<seq>.pth) and,
// when one appears, stops the process (SIGSTOP) and looks at the frozen folder. A temporary still
// there has not been renamed, and cannot be any more: SIGKILL (delivered to the stopped process)
// lands inside its write. When the stop came after the rename (the test was slow to see the
// file), the process goes on (SIGCONT) and the test aims at its next save. How late a stop lands
// changes how many saves that takes, never what is checked.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <regex>
#include <string>
#include <thread>
#include <vector>

#include "synth/synth.h"
#include "io/checkpoint.h"
#include "io/config.h"
#include "models/defom_stereo.h"
#include "models/weights.h"
#include "process_test_util.h"
#include "test_util.h"

using namespace defom;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

const std::string kTrainBinary = std::string(DEFOM_BINARY_DIR) + "/defom_train";

// Starts defom_train with `args` (one thread), its output appended to `log`. Returns the
// child's pid.
pid_t spawn_train(const std::vector<std::string>& args, const std::string& log) {
  std::vector<std::string> argv = {kTrainBinary};
  argv.insert(argv.end(), args.begin(), args.end());
  return defom::testing::start_process(argv, {"OMP_NUM_THREADS=1"}, {log, "", true});
}

// The temporary latest.pth of process `pid` in `dir`, or "" when there is none.
std::string find_latest_temp(const fs::path& dir, pid_t pid) {
  const std::string prefix = "latest.tmp." + std::to_string(pid) + ".";
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (name.rfind(prefix, 0) == 0) return it->path().string();
  }
  return "";
}

// True (and status set) once the child has exited.
bool exited(pid_t pid, int* status) { return ::waitpid(pid, status, WNOHANG) == pid; }

// Stops the child (SIGSTOP) and returns once every thread of it is stopped; false (status set) if
// it exited instead.
bool stop(pid_t pid, int* status) {
  ::kill(pid, SIGSTOP);
  while (true) {
    const pid_t r = ::waitpid(pid, status, WUNTRACED);
    if (r == pid) return WIFSTOPPED(*status);
    if (r < 0 && errno != EINTR) return false;
  }
}

// The file `path` is (device, inode, size, modification time): unchanged when these are.
struct FileId {
  dev_t dev = 0;
  ino_t ino = 0;
  off_t size = -1;
  int64_t mtime_ns = -1;
  bool operator==(const FileId& o) const {
    return dev == o.dev && ino == o.ino && size == o.size && mtime_ns == o.mtime_ns;
  }
};
FileId file_id(const std::string& path) {
  struct stat st {};
  FileId id;
  if (::stat(path.c_str(), &st) != 0) return id;
  id.dev = st.st_dev;
  id.ino = st.st_ino;
  id.size = st.st_size;
  id.mtime_ns = int64_t{st.st_mtim.tv_sec} * 1000000000 + st.st_mtim.tv_nsec;
  return id;
}

// The last step defom_train logged ("step <n>/<total>"), 0 if none. The trainer logs a step
// (flushed) before it saves latest.pth.
int64_t last_logged_step(const std::string& log) {
  static const std::regex step(R"(step ([0-9]+)/[0-9]+)");
  int64_t last = 0;
  for (std::sregex_iterator it(log.begin(), log.end(), step), end; it != end; ++it)
    last = std::stoll((*it)[1].str());
  return last;
}

}  // namespace

TEST(KillDuringCheckpoint, PreviousLatestCheckpointSurvivesAndResumes) {
  if (!fs::exists(kTrainBinary)) GTEST_SKIP() << kTrainBinary << " is not built";
  defom::testing::TempDir tmp("kill_ckpt");
  const auto t0 = Clock::now();

  synth::SynthOptions so;
  so.out = tmp.file("SceneFlow");
  so.train = 3;
  so.test = 1;
  so.height = 96;
  so.width = 128;
  so.threads = 1;
  synth::generate_synthetic(so);

  // The paper's baseline variant (no DAv2 weights needed), one iteration per step, latest.pth
  // saved after every step.
  const std::string cfg_path = tmp.file("kill.yaml");
  std::ofstream(cfg_path) << "model:\n"
                          << "  use_defom_context: false\n  use_defom_feature: false\n"
                          << "  depth_init: false\n  scale_update: false\n"
                          << "train:\n  name: kill\n  batch_size: 1\n  num_steps: 100000\n"
                          << "  image_size: [64, 96]\n  train_iters: 1\n  scale_iters: 0\n"
                          << "  num_workers: 0\n  save_latest_ckpt_freq: 1\n"
                          << "  save_ckpt_freq: 100000\n  log_freq: 1\n  val_freq: 100000\n"
                          << "  checkpoint_dir: " << tmp.file("checkpoints") << "\n"
                          << "  log_dir: " << tmp.file("runs") << "\n"
                          << "eval:\n  scale_iters: 0\n"
                          << "data:\n  roots:\n    sceneflow: " << so.out << "\n";
  const fs::path run_dir = fs::path(tmp.file("checkpoints")) / "kill";
  const std::string latest = (run_dir / "latest.pth").string();
  const std::string log = tmp.file("train.log");
  auto log_text = [&] { return "defom_train output:\n" + defom::testing::slurp(log); };

  Config model_cfg;
  model_cfg.model.use_defom_context = model_cfg.model.use_defom_feature = false;
  model_cfg.model.depth_init = model_cfg.model.scale_update = false;

  int64_t last_step = 0;  // step recorded in latest.pth after the previous kill
  int cut_short = 0;      // kills that left a partial temporary (the others: a complete one)
  int late_stops = 0;     // stops that came after the rename (the process went on)
  std::string stale;      // the temporary the previous kill left behind
  // A hang guard for the whole test (it takes under a minute), well under ctest's 900 s.
  const auto give_up = Clock::now() + std::chrono::minutes(10);
  constexpr int kRounds = 3;
  for (int round = 0; round < kRounds; ++round) {
    SCOPED_TRACE("round " + std::to_string(round));
    std::vector<std::string> args = {"--config", cfg_path, "--no-validation", "--threads", "1"};
    if (round > 0) args.push_back("--resume");
    const pid_t pid = spawn_train(args, log);
    ASSERT_GT(pid, 0);
    // Let one save of latest.pth complete (so there is a checkpoint to lose, and a resumed run
    // moves on), then kill inside a later one.
    int status = 0;
    std::string temp;      // the temporary the kill landed in
    std::string previous;  // a temporary of this process seen and let finish
    FileId frozen;         // latest.pth while the process was stopped for the kill
    int64_t killed_step = 0;
    bool saved = false, killed = false;
    while (!killed) {
      if (Clock::now() > give_up) {
        ::kill(pid, SIGKILL);
        ::waitpid(pid, &status, 0);
        FAIL() << "hang guard: no kill inside a checkpoint write after 10 minutes\n" << log_text();
      }
      if (exited(pid, &status)) FAIL() << "defom_train exited early\n" << log_text();
      const std::string found = find_latest_temp(run_dir, pid);
      // A temporary of this process gone (or followed by the next one) was renamed over
      // latest.pth: a failed write ends the run.
      if (!previous.empty() && found != previous) saved = true;
      if (found.empty() || found == previous) {
        std::this_thread::sleep_for(std::chrono::microseconds(200));
        continue;
      }
      // The resumed run started by removing the dead writer's temporary.
      if (!stale.empty()) {
        EXPECT_FALSE(fs::exists(stale)) << stale << " survived the restart";
        EXPECT_NE(defom::testing::slurp(log).find(fs::path(stale).filename().string()),
                  std::string::npos)
            << log_text();
        stale.clear();
      }
      if (!saved) {
        previous = found;  // the first save of this process: let it finish
        continue;
      }
      if (!stop(pid, &status)) FAIL() << "defom_train exited early\n" << log_text();
      if (!fs::exists(found)) {
        ++late_stops;  // renamed before the stop: aim at the next save
        previous = found;
        ::kill(pid, SIGCONT);
        continue;
      }
      // Frozen before the rename: what latest.pth is now, it must stay.
      temp = found;
      frozen = file_id(latest);
      killed_step = last_logged_step(defom::testing::slurp(log));
      ::kill(pid, SIGKILL);
      killed = true;
    }
    ASSERT_EQ(::waitpid(pid, &status, 0), pid);
    ASSERT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL) << log_text();
    // The kill changed nothing under the final name, and left the temporary behind.
    EXPECT_TRUE(file_id(latest) == frozen) << latest << " changed after the kill";
    ASSERT_TRUE(fs::exists(temp)) << log_text();

    // latest.pth is the previous, complete checkpoint: the whole training state loads ...
    ASSERT_TRUE(fs::is_regular_file(latest)) << log_text();
    io::PyValue state;
    ASSERT_NO_THROW(state = io::load_pickle_file(latest)) << log_text();
    ASSERT_TRUE(state.is_dict());
    for (const char* key : {"model", "optimizer", "step", "rng_cpu", "config"})
      EXPECT_NE(state.find(key), nullptr) << key;
    const int64_t step = state.find("step")->to_int();
    // The save that was killed was that of the last logged step; latest.pth holds the one
    // before, which this process wrote (a resumed run moved on).
    EXPECT_EQ(step, killed_step - 1) << log_text();
    EXPECT_GT(step, last_step);
    last_step = step;
    // ... and the weights go into the model strictly (every key, every shape).
    models::DEFOMStereo model(model_cfg.model);
    models::LoadReport r;
    ASSERT_NO_THROW(r = models::load_checkpoint(model, latest, /*strict=*/true));
    EXPECT_GT(r.loaded, 0u);
    // What the kill left under the temporary name is not a loadable checkpoint when it is cut
    // short: exactly what must never replace latest.pth.
    if (fs::file_size(temp) < fs::file_size(latest)) {
      ++cut_short;
      EXPECT_THROW(io::load_pickle_file(temp), io::CheckpointError);
    }
    // The next start must remove it (checked above); the last one is removed here.
    stale = temp;
  }
  std::error_code ec;
  if (!stale.empty()) fs::remove(stale, ec);
  // The resumed runs continued from the surviving checkpoint.
  EXPECT_NE(defom::testing::slurp(log).find("resumed " + latest), std::string::npos) << log_text();
  const double secs = std::chrono::duration<double>(Clock::now() - t0).count();
  std::cout << "kill test: " << kRounds << " kills before the rename (" << cut_short
            << " cut a write short), " << late_stops
            << " stops after a rename, last surviving step " << last_step << ", " << secs << " s\n";
}
