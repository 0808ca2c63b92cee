// A training process killed (SIGKILL) while it writes latest.pth never loses the previous
// checkpoint: latest.pth always loads, completely, with the project's loaders, and a run resumes
// from it. The binary is the real defom_train (built beside the tests: DEFOM_BINARY_DIR) on a
// tiny synthetic Scene Flow tree; every step saves latest.pth (~130 MB for the baseline model:
// weights + AdamW state), so each save takes long enough to be hit reliably.
//
// The kill is aimed: the test polls the run folder for the temporary file that
// util::write_file_atomic creates (latest.tmp.<pid>.<seq>.pth) and kills as soon as it appears.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <string>
#include <thread>
#include <vector>

#include "data/synth.h"
#include "io/checkpoint.h"
#include "io/config.h"
#include "models/defom_stereo.h"
#include "models/weights.h"
#include "test_util.h"

using namespace defom;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

const std::string kTrainBinary = std::string(DEFOM_BINARY_DIR) + "/defom_train";

// Starts defom_train with `args`, its output appended to `log`. Returns the child's pid.
pid_t spawn_train(const std::vector<std::string>& args, const std::string& log) {
  const pid_t pid = ::fork();
  if (pid != 0) return pid;
  const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
  if (fd >= 0) {
    ::dup2(fd, 1);
    ::dup2(fd, 2);
  }
  ::setenv("OMP_NUM_THREADS", "1", 1);
  std::vector<char*> argv;
  argv.push_back(const_cast<char*>(kTrainBinary.c_str()));
  for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  ::execv(kTrainBinary.c_str(), argv.data());
  ::_exit(127);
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

}  // namespace

TEST(KillDuringCheckpoint, PreviousLatestCheckpointSurvivesAndResumes) {
  if (!fs::exists(kTrainBinary)) GTEST_SKIP() << kTrainBinary << " is not built";
  defom::testing::TempDir tmp("kill_ckpt");
  const auto t0 = Clock::now();

  data::SynthOptions so;
  so.out = tmp.file("SceneFlow");
  so.train = 3;
  so.test = 1;
  so.height = 96;
  so.width = 128;
  so.threads = 1;
  data::generate_synthetic(so);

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
  int mid_write_kills = 0;
  std::string stale;  // the temporary the previous kill left behind, if any
  constexpr int kRounds = 3;
  for (int round = 0; round < kRounds; ++round) {
    std::vector<std::string> args = {"--config", cfg_path, "--no-validation", "--threads", "1"};
    if (round > 0) args.push_back("--resume");
    const pid_t pid = spawn_train(args, log);
    ASSERT_GT(pid, 0);
    // Let one save of latest.pth complete (so there is a checkpoint to lose, and a resumed run
    // moves on), then kill inside the next one.
    int status = 0;
    std::string temp;
    bool need_previous_save = true;
    const auto deadline = Clock::now() + std::chrono::seconds(60);
    while (Clock::now() < deadline) {
      if (exited(pid, &status))
        FAIL() << "defom_train exited early (round " << round << ")\n" << log_text();
      temp = find_latest_temp(run_dir, pid);
      if (!temp.empty()) {
        // The resumed run started by removing the dead writer's temporary.
        if (!stale.empty()) {
          EXPECT_FALSE(fs::exists(stale)) << stale << " survived the restart";
          EXPECT_NE(defom::testing::slurp(log).find(fs::path(stale).filename().string()),
                    std::string::npos)
              << log_text();
          stale.clear();
        }
        if (!need_previous_save) {
          ::kill(pid, SIGKILL);
          break;
        }
        // The first save of this process: let it finish, then aim for the next one.
        while (fs::exists(temp) && !exited(pid, &status)) {
          std::this_thread::sleep_for(std::chrono::microseconds(200));
        }
        need_previous_save = false;
      }
      std::this_thread::sleep_for(std::chrono::microseconds(200));
    }
    if (temp.empty() || need_previous_save) {
      ::kill(pid, SIGKILL);
      ::waitpid(pid, &status, 0);
      FAIL() << "no checkpoint write seen within 60 s (round " << round << ")\n" << log_text();
    }
    ASSERT_EQ(::waitpid(pid, &status, 0), pid);
    ASSERT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL) << log_text();
    // The partial file is still there when the kill landed before the rename.
    const bool mid_write = fs::exists(temp);
    if (mid_write) ++mid_write_kills;

    // latest.pth is the previous, complete checkpoint: the whole training state loads ...
    ASSERT_TRUE(fs::is_regular_file(latest)) << log_text();
    io::PyValue state;
    ASSERT_NO_THROW(state = io::load_pickle_file(latest)) << log_text();
    ASSERT_TRUE(state.is_dict());
    for (const char* key : {"model", "optimizer", "step", "rng_cpu", "config"})
      EXPECT_NE(state.find(key), nullptr) << key;
    const int64_t step = state.find("step")->to_int();
    // One completed save per round: step 1, then 2 after the first resume, and so on.
    EXPECT_EQ(step, last_step + 1) << "round " << round;
    last_step = step;
    // ... and the weights go into the model strictly (every key, every shape).
    models::DEFOMStereo model(model_cfg.model);
    models::LoadReport r;
    ASSERT_NO_THROW(r = models::load_checkpoint(model, latest, /*strict=*/true));
    EXPECT_GT(r.loaded, 0u);
    // What the kill left under the temporary name is not a loadable checkpoint when it is cut
    // short: exactly what must never replace latest.pth.
    if (mid_write && fs::file_size(temp) < fs::file_size(latest)) {
      EXPECT_THROW(io::load_pickle_file(temp), io::CheckpointError);
    }
    // The next start must remove it (checked above); the last one is removed here.
    if (mid_write) stale = temp;
  }
  std::error_code ec;
  if (!stale.empty()) fs::remove(stale, ec);
  EXPECT_GE(mid_write_kills, 1) << "no kill landed inside a checkpoint write";
  // The resumed runs continued from the surviving checkpoint.
  EXPECT_NE(defom::testing::slurp(log).find("resumed " + latest), std::string::npos) << log_text();
  const double secs = std::chrono::duration<double>(Clock::now() - t0).count();
  std::cout << "kill test: " << kRounds << " kills (" << mid_write_kills
            << " inside a checkpoint write), last surviving step " << last_step << ", " << secs
            << " s\n";
}
