// Helpers of the distributed tests: a free loopback port and two ranks of one process joined by
// Gloo (tests/train/test_distributed.cpp, test_sync_batchnorm.cpp).
#pragma once

#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <exception>
#include <functional>
#include <string>
#include <thread>
#include <vector>

#include "train/distributed.h"

namespace defom::testing {

// A TCP port free right now (bound to port 0 and released).
inline int free_port() {
  const int s = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof(a);
  if (s < 0 || ::bind(s, reinterpret_cast<sockaddr*>(&a), sizeof(a)) != 0 ||
      ::getsockname(s, reinterpret_cast<sockaddr*>(&a), &len) != 0) {
    if (s >= 0) ::close(s);
    return 29500 + static_cast<int>(::getpid() % 1000);
  }
  const int port = ntohs(a.sin_port);
  ::close(s);
  return port;
}

// Runs body(rank, group) on two ranks: threads of this process joined by Gloo over loopback
// (`adjust`, when given, changes the options first). Returns each rank's error message ("" when
// it finished).
inline std::vector<std::string> run_two_ranks(
    const std::function<void(int, train::Distributed&)>& body,
    const std::function<void(train::DistOptions&)>& adjust = {}) {
  const int port = free_port();
  std::vector<std::string> errors(2);
  auto run = [&](int rank) {
    try {
      train::DistOptions o;
      o.rank = rank;
      o.world_size = 2;
      o.master_port = port;
      o.timeout_s = 60;
      if (adjust) adjust(o);
      train::Distributed d(o);
      body(rank, d);
      d.barrier();
    } catch (const std::exception& e) {
      errors[rank] = e.what();
    }
  };
  std::thread t1(run, 1);
  run(0);
  t1.join();
  return errors;
}

}  // namespace defom::testing
