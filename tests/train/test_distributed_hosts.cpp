// Two hosts, not two processes on loopback: one defom_train rank in each of two network
// namespaces joined by a veth pair, each namespace with its own interfaces, addresses and ports
// as a second machine has, started with the multi-host commands of docs/training.md
// (`NNODES=2 NODE_RANK=k MASTER_ADDR=<rank 0's address> MASTER_PORT=29500
// scripts/train_dist.sh 1 CONFIG ...`). What breaks across machines and not on loopback is
// which address Gloo listens on: the hostname's address (PyTorch's default) does not exist in
// either namespace. The runs must equal one process with the global batch, as the loopback test
// (test_distributed.cpp) requires.
//
// Making namespaces needs root (CAP_SYS_ADMIN and CAP_NET_ADMIN), which CI has; elsewhere the
// test skips and says why.
#include <gtest/gtest.h>
#include <unistd.h>

#include <string>
#include <vector>

#include "test_util.h"
#include "train/dist_train_test_util.h"

namespace tu = defom::testing;
using namespace defom::testing;

namespace {

// `ip` of iproute2 (scripts/setup.sh installs it), or "" when there is none.
std::string ip_binary() {
  for (const char* p : {"/usr/sbin/ip", "/sbin/ip", "/usr/bin/ip", "/bin/ip"})
    if (::access(p, X_OK) == 0) return p;
  return "";
}

// Runs `ip args...`; returns "" on success, else the command and what it printed.
std::string run_ip(const std::vector<std::string>& args, const std::string& log) {
  std::vector<std::string> argv = {ip_binary()};
  argv.insert(argv.end(), args.begin(), args.end());
  std::string error;
  const pid_t pid = start_process(argv, {}, {log}, &error);
  if (pid < 0) return error;
  if (wait_process(pid, 60) == 0) return "";
  std::string command = "ip";
  for (const auto& a : args) command += " " + a;
  return command + ": " + slurp(log);
}

// Two network namespaces ("hosts") joined by a veth pair: host k has interface ifname[k] with
// address addr[k] on a /24 of its own, and loopback; nothing else. Removed with the object.
class TwoHosts {
 public:
  explicit TwoHosts(const TempDir& dir) : log_(dir.file("ip.log")) {
    const int id = static_cast<int>(::getpid() % 100000);
    const int net = id % 200 + 20;
    for (int k = 0; k < 2; ++k) {
      ns[k] = "defom" + std::to_string(id) + (k ? "b" : "a");
      ifname[k] = "dfm" + std::to_string(id) + (k ? "b" : "a");
      addr[k] = "10.231." + std::to_string(net) + "." + std::to_string(k + 1);
    }
    if (::geteuid() != 0) {
      why_not = "network namespaces need root (this test runs as uid " +
                std::to_string(::geteuid()) + ")";
      return;
    }
    if (ip_binary().empty()) {
      error = "no `ip` binary (iproute2; scripts/setup.sh installs it)";
      return;
    }
    if (const std::string e = run_ip({"netns", "add", ns[0]}, log_); !e.empty()) {
      why_not = "cannot make a network namespace: " + e;
      return;
    }
    made_[0] = true;
    const std::vector<std::vector<std::string>> steps = {
        {"netns", "add", ns[1]},
        {"link", "add", ifname[0], "type", "veth", "peer", "name", ifname[1]},
        {"link", "set", ifname[0], "netns", ns[0]},
        {"link", "set", ifname[1], "netns", ns[1]},
        {"-n", ns[0], "addr", "add", addr[0] + "/24", "dev", ifname[0]},
        {"-n", ns[1], "addr", "add", addr[1] + "/24", "dev", ifname[1]},
        {"-n", ns[0], "link", "set", ifname[0], "up"},
        {"-n", ns[1], "link", "set", ifname[1], "up"},
        {"-n", ns[0], "link", "set", "lo", "up"},
        {"-n", ns[1], "link", "set", "lo", "up"}};
    for (const auto& s : steps) {
      if (const std::string e = run_ip(s, log_); !e.empty()) {
        error = e;
        return;
      }
      made_[1] = true;
    }
  }
  ~TwoHosts() {
    // Deleting a namespace deletes the veth end in it, and with it its peer.
    for (int k = 0; k < 2; ++k)
      if (made_[k]) run_ip({"netns", "delete", ns[k]}, log_);
  }
  TwoHosts(const TwoHosts&) = delete;
  TwoHosts& operator=(const TwoHosts&) = delete;

  // The argument vector that runs `command` on host k (inside its namespace).
  std::vector<std::string> on_host(int k, const std::vector<std::string>& command) const {
    std::vector<std::string> argv = {ip_binary(), "netns", "exec", ns[k]};
    argv.insert(argv.end(), command.begin(), command.end());
    return argv;
  }

  std::string ns[2], ifname[2], addr[2];
  std::string why_not;  // the namespaces cannot be made here: skip
  std::string error;    // making them failed after they could be: fail

 private:
  std::string log_;
  bool made_[2] = {false, false};
};

const std::string kTrainDist = std::string(DEFOM_SOURCE_DIR) + "/scripts/train_dist.sh";

// With GLOO_SOCKET_IFNAME naming each host's interface, or without it (the address that routes
// to MASTER_ADDR).
class TwoHostsTrain : public ::testing::TestWithParam<bool> {};

TEST_P(TwoHostsTrain, OneRankOnEachHostMatchesOneProcessWithTheGlobalBatch) {
  const bool named_interface = GetParam();
  tu::TempDir dir(named_interface ? "dist_hosts_ifname" : "dist_hosts");
  TwoHosts hosts(dir);
  if (!hosts.why_not.empty()) GTEST_SKIP() << hosts.why_not;
  ASSERT_EQ(hosts.error, "");
  sceneflow_tree(dir.file("SceneFlow"));
  const std::string config = write_config(dir, 3);

  Child single = spawn(train_args(config, dir.str(), "single"), {}, dir.file("single.log"));
  ASSERT_GT(single.pid, 0);
  ASSERT_EQ(wait_for(single, kHangGuardS), 0) << slurp(dir.file("single.log"));

  // docs/training.md's commands, one process per host; rank 1 writes into its own folders,
  // which must stay empty.
  Child rank[2];
  for (int k = 0; k < 2; ++k) {
    std::vector<std::string> env = {"NNODES=2", "NODE_RANK=" + std::to_string(k),
                                    "MASTER_ADDR=" + hosts.addr[0], "MASTER_PORT=29500",
                                    "DEFOM_TRAIN=" + kTrain};
    if (named_interface) env.push_back("GLOO_SOCKET_IFNAME=" + hosts.ifname[k]);
    auto args = train_args(config, k == 0 ? dir.str() : dir.file("rank1"), "dist");
    args.erase(args.begin());  // train_dist.sh runs defom_train itself
    std::vector<std::string> command = {kTrainDist, "1", args[1]};
    command.insert(command.end(), args.begin() + 2, args.end());
    rank[k] = spawn(hosts.on_host(k, command), env, dir.file("host" + std::to_string(k) + ".log"));
    ASSERT_GT(rank[k].pid, 0);
  }
  const int c0 = wait_for(rank[0], kHangGuardS), c1 = wait_for(rank[1], kHangGuardS);
  const std::string log0 = slurp(dir.file("host0.log")), log1 = slurp(dir.file("host1.log"));
  ASSERT_EQ(c0, 0) << log0 << "\n--- host 1 ---\n" << log1;
  ASSERT_EQ(c1, 0) << log1 << "\n--- host 0 ---\n" << log0;
  EXPECT_TRUE(Contains(log0, "ranks 0..0 of 2")) << log0;
  EXPECT_TRUE(Contains(log1, "ranks 1..1 of 2")) << log1;
  EXPECT_TRUE(Contains(log0, "distributed: 2 ranks (Gloo on " +
                                 (named_interface ? "interface " + hosts.ifname[0]
                                                  : hosts.addr[0] + " (the address that routes")))
      << log0;
  EXPECT_EQ(count_files(dir.file("rank1")), 0u);

  // The same agreement as on loopback (test_distributed.cpp, and expect_steps_agree for why each
  // bound holds): the per-step metrics, the weights to a small part of the update.
  expect_steps_agree(dir.file("runs/single/train.jsonl"), dir.file("runs/dist/train.jsonl"), 3);
  const WeightsComparison w = compare_weights(dir.file("checkpoints/single/single.pth"),
                                              dir.file("checkpoints/dist/dist.pth"),
                                              dir.file("checkpoints/dist/initial.pth"));
  EXPECT_GT(w.update_norm, 1e-2);
  EXPECT_LT(w.relative, 1e-2);
  EXPECT_LT(w.max_diff, 5 * 2e-4);
}

INSTANTIATE_TEST_SUITE_P(Interface, TwoHostsTrain, ::testing::Values(false, true),
                         [](const ::testing::TestParamInfo<bool>& i) {
                           return i.param ? "GlooSocketIfname" : "RouteToMaster";
                         });

}  // namespace
