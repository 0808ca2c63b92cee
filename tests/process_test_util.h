// Child processes for the tests that run the real binaries (tests/apps/, the distributed and
// checkpoint-kill tests): start one with an argument vector (no shell) and extra environment
// entries, its output to files, and wait for it under a hang guard. One implementation, so that
// every such test starts, redirects and reaps its children the same way.
#pragma once

#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <string>
#include <thread>
#include <vector>

extern char** environ;

namespace defom::testing {

// This process's environment with the "K=V" entries of `extra` added (replacing any K already set).
inline std::vector<std::string> environment_with(const std::vector<std::string>& extra) {
  std::vector<std::string> env;
  for (char** e = environ; *e; ++e) {
    const std::string s(*e);
    bool replaced = false;
    for (const auto& x : extra) replaced |= s.substr(0, s.find('=')) == x.substr(0, x.find('='));
    if (!replaced) env.push_back(s);
  }
  env.insert(env.end(), extra.begin(), extra.end());
  return env;
}

// Where a child's output goes: stdout to `out`, stderr to `err` ("" = the same file as stdout),
// appended when `append` (else truncated); stdin is /dev/null. It runs in `cwd` ("" = this
// process's working directory).
struct ChildOutput {
  std::string out;
  std::string err = {};
  bool append = false;
  std::string cwd = {};
};

// Starts `argv` (argv[0] a path: no PATH search) with environment_with(env). Returns the child's
// pid, or -1 with `*error` set when it could not be started.
inline pid_t start_process(const std::vector<std::string>& argv,
                           const std::vector<std::string>& env, const ChildOutput& output,
                           std::string* error = nullptr) {
  const std::vector<std::string> envs = environment_with(env);
  std::vector<char*> av, ep;
  for (const auto& a : argv) av.push_back(const_cast<char*>(a.c_str()));
  av.push_back(nullptr);
  for (const auto& e : envs) ep.push_back(const_cast<char*>(e.c_str()));
  ep.push_back(nullptr);
  const int mode = O_WRONLY | O_CREAT | (output.append ? O_APPEND : O_TRUNC);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addopen(&fa, 0, "/dev/null", O_RDONLY, 0);
  posix_spawn_file_actions_addopen(&fa, 1, output.out.c_str(), mode, 0644);
  if (output.err.empty())
    posix_spawn_file_actions_adddup2(&fa, 1, 2);
  else
    posix_spawn_file_actions_addopen(&fa, 2, output.err.c_str(), mode, 0644);
  if (!output.cwd.empty()) posix_spawn_file_actions_addchdir_np(&fa, output.cwd.c_str());
  pid_t pid = -1;
  const int rc =
      argv.empty() ? EINVAL : posix_spawn(&pid, av[0], &fa, nullptr, av.data(), ep.data());
  posix_spawn_file_actions_destroy(&fa);
  if (rc != 0) {
    if (error)
      *error = "posix_spawn of " + (argv.empty() ? std::string("nothing") : argv[0]) +
               " failed: error " + std::to_string(rc);
    return -1;
  }
  return pid;
}

// Exit status of a waitpid status word: the exit code, or 128 + the signal that killed it.
inline int exit_status(int status) {
  if (WIFEXITED(status)) return WEXITSTATUS(status);
  if (WIFSIGNALED(status)) return 128 + WTERMSIG(status);
  return -2;
}

// Waits for child `pid` and returns its exit_status(); kills it and returns -1 when it is still
// running after `guard_s` (a guard against a hung child only: no test decides by the time).
inline int wait_process(pid_t pid, double guard_s) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(guard_s);
  int status = 0;
  while (true) {
    const pid_t w = ::waitpid(pid, &status, WNOHANG);
    if (w == pid) return exit_status(status);
    if (w < 0 && errno != EINTR) return -2;  // not our child, or already reaped
    if (std::chrono::steady_clock::now() > deadline) {
      ::kill(pid, SIGKILL);
      ::waitpid(pid, &status, 0);
      return -1;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
}

}  // namespace defom::testing
