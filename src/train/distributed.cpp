// c10d rendezvous (TCPStore) and Gloo collectives for data-parallel training (see distributed.h).
#include "train/distributed.h"

#include <arpa/inet.h>
#include <netdb.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <torch/torch.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <iostream>
#include <sstream>
#include <thread>
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include "models/sync_batchnorm.h"

namespace defom::train {

namespace {

// The first line of an exception's message (c10::Error without its backtrace).
std::string short_what(const std::exception& e) {
  std::string s;
  if (const auto* ce = dynamic_cast<const c10::Error*>(&e))
    s = ce->what_without_backtrace();
  else
    s = e.what();
  const auto nl = s.find('\n');
  if (nl != std::string::npos) s = s.substr(0, nl);
  return s;
}

// A loopback IP address (127.x or ::1); a name such as localhost is resolved first.
bool is_loopback_address(const std::string& addr) {
  return addr.rfind("127.", 0) == 0 || addr == "::1";
}

// The local address the kernel would send from to reach `host` (a UDP socket connected to it:
// nothing is sent), or "" when `host` does not resolve or no route leads there. On the master
// itself that is MASTER_ADDR.
std::string local_address_towards(const std::string& host) {
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_DGRAM;
  addrinfo* found = nullptr;
  if (::getaddrinfo(host.c_str(), "9", &hints, &found) != 0 || !found) return "";
  std::string address;
  for (addrinfo* a = found; a && address.empty(); a = a->ai_next) {
    const int s = ::socket(a->ai_family, SOCK_DGRAM, 0);
    if (s < 0) continue;
    sockaddr_storage local{};
    socklen_t len = sizeof(local);
    char text[INET6_ADDRSTRLEN] = {};
    if (::connect(s, a->ai_addr, a->ai_addrlen) == 0 &&
        ::getsockname(s, reinterpret_cast<sockaddr*>(&local), &len) == 0) {
      const void* raw =
          local.ss_family == AF_INET
              ? static_cast<const void*>(&reinterpret_cast<sockaddr_in*>(&local)->sin_addr)
              : static_cast<const void*>(&reinterpret_cast<sockaddr_in6*>(&local)->sin6_addr);
      if (::inet_ntop(local.ss_family, raw, text, sizeof text)) address = text;
    }
    ::close(s);
  }
  ::freeaddrinfo(found);
  return address;
}

std::chrono::milliseconds millis(double seconds) {
  return std::chrono::milliseconds(static_cast<int64_t>(seconds * 1000.0));
}

// Consecutive runs of tensors of one dtype and device (one flat buffer each).
std::vector<std::vector<size_t>> groups_by_type(const std::vector<torch::Tensor>& ts,
                                                size_t max_bytes) {
  std::vector<std::vector<size_t>> groups;
  size_t bytes = 0;
  for (size_t i = 0; i < ts.size(); ++i) {
    const size_t nb = static_cast<size_t>(ts[i].numel()) * ts[i].element_size();
    const bool same = !groups.empty() &&
                      ts[groups.back().back()].scalar_type() == ts[i].scalar_type() &&
                      ts[groups.back().back()].device() == ts[i].device();
    if (!same || bytes + nb > max_bytes) {
      groups.emplace_back();
      bytes = 0;
    }
    groups.back().push_back(i);
    bytes += nb;
  }
  return groups;
}

// Gloo collectives run on CPU tensors: a CUDA build without NCCL stages through host memory.
torch::Tensor flat_cpu(const std::vector<torch::Tensor>& ts, const std::vector<size_t>& idx) {
  std::vector<torch::Tensor> views;
  views.reserve(idx.size());
  for (size_t i : idx) views.push_back(ts[i].detach().reshape(-1));
  return torch::cat(views).to(torch::kCPU).contiguous();
}

void unflatten_into(const torch::Tensor& flat, const std::vector<torch::Tensor>& ts,
                    const std::vector<size_t>& idx) {
  int64_t off = 0;
  for (size_t i : idx) {
    const int64_t n = ts[i].numel();
    ts[i].detach().copy_(flat.narrow(0, off, n).view(ts[i].sizes()));
    off += n;
  }
}

}  // namespace

DistOptions dist_options(const DistConfig& dist) {
  DistOptions o;
  o.world_size = dist.world_size;
  o.rank = dist.rank;
  o.local_rank = dist.resolved_local_rank();
  o.local_world_size = dist.resolved_local_world_size();
  o.master_addr = dist.master_addr;
  o.master_port = dist.master_port;
  o.timeout_s = dist.timeout_s;
  return o;
}

struct Distributed::Impl {
  c10::intrusive_ptr<c10d::TCPStore> store;
  c10::intrusive_ptr<c10d::ProcessGroupGloo> pg;

  void run(std::vector<torch::Tensor> t, const c10d::AllreduceOptions& o = {}) {
    pg->allreduce(t, o)->wait();
  }
};

template <class Fn>
void Distributed::guarded(const char* what, Fn&& fn) {
  try {
    fn();
  } catch (const DistributedError&) {
    throw;
  } catch (const std::exception& e) {
    std::ostringstream m;
    m << "rank " << opt_.rank << ": peer lost during " << what;
    if (step_ >= 0) m << " at step " << step_;
    m << ": " << short_what(e) << " (world size " << opt_.world_size << ", timeout "
      << opt_.timeout_s << " s)";
    throw DistributedError(m.str());
  }
}

Distributed::Distributed(const DistOptions& options) : opt_(options), impl_(new Impl) {
  const auto timeout = millis(opt_.timeout_s);
  const std::string where = opt_.master_addr + ":" + std::to_string(opt_.master_port);
  auto fail = [&](const char* stage, const std::exception& e) {
    return DistributedError("rank " + std::to_string(opt_.rank) + ": cannot rendezvous with " +
                            std::to_string(opt_.world_size) + " ranks at " + where + " within " +
                            std::to_string(static_cast<int>(opt_.timeout_s)) + " s (" + stage +
                            ": " + short_what(e) +
                            "); are all ranks started with the same MASTER_ADDR, MASTER_PORT "
                            "and WORLD_SIZE?");
  };
  try {
    // Rank 0 hosts the store and waits for the other world_size - 1 ranks (torchrun's
    // env:// rendezvous).
    c10d::TCPStoreOptions so;
    so.port = static_cast<std::uint16_t>(opt_.master_port);
    so.isServer = opt_.rank == 0;
    so.numWorkers = static_cast<std::size_t>(opt_.world_size);
    so.waitWorkers = true;
    so.timeout = timeout;
    impl_->store = c10::make_intrusive<c10d::TCPStore>(opt_.master_addr, so);
  } catch (const std::exception& e) {
    throw fail("TCPStore", e);
  }
  try {
    auto go = c10d::ProcessGroupGloo::Options::create(timeout);
    // Which address the ranks connect to each other on. PyTorch's default is the address this
    // machine's hostname resolves to, which on a host whose /etc/hosts maps it to 127.0.1.1
    // (Debian's default) or to another network's address makes Gloo listen where the peers
    // cannot reach it. Without GLOO_SOCKET_IFNAME the address is the one that routes to
    // MASTER_ADDR instead: the network every rank shares with the master.
    if (const char* ifname = std::getenv("GLOO_SOCKET_IFNAME"); ifname && *ifname) {
      go->devices.push_back(c10d::ProcessGroupGloo::createDeviceForInterface(ifname));
      endpoint_ = std::string("interface ") + ifname + " (GLOO_SOCKET_IFNAME)";
    } else if (is_loopback_address(opt_.master_addr)) {
      go->devices.push_back(c10d::ProcessGroupGloo::createDeviceForHostname("127.0.0.1"));
      endpoint_ = "127.0.0.1";
    } else if (const std::string local = local_address_towards(opt_.master_addr); !local.empty()) {
      go->devices.push_back(c10d::ProcessGroupGloo::createDeviceForHostname(local));
      endpoint_ = local + " (the address that routes to MASTER_ADDR " + opt_.master_addr + ")";
      // A name that resolves to loopback here (Debian maps the hostname to 127.0.1.1) works
      // while every rank is on this machine; ranks on others cannot reach it.
      if (is_loopback_address(local) && opt_.local_world_size < opt_.world_size) {
        endpoint_ +=
            "; warning: a loopback address, which the ranks on other machines cannot "
            "reach: set MASTER_ADDR to this machine's network address or "
            "GLOO_SOCKET_IFNAME to its interface";
        std::cerr << "rank " << opt_.rank << ": Gloo on " << endpoint_ << "\n";
      }
    } else {
      go->devices.push_back(c10d::ProcessGroupGloo::createDefaultDevice());
      endpoint_ = "the hostname's address (no route to MASTER_ADDR " + opt_.master_addr + ")";
    }
    impl_->pg =
        c10::make_intrusive<c10d::ProcessGroupGloo>(impl_->store, opt_.rank, opt_.world_size, go);
  } catch (const std::exception& e) {
    throw fail("Gloo", e);
  }
}

Distributed::~Distributed() = default;

void Distributed::average_gradients(const std::vector<torch::Tensor>& params, double bucket_mb) {
  if (params.empty()) return;
  guarded("all-reduce", [&] {
    // Which gradients exist anywhere (normally the same on every rank: the graph does not depend
    // on the data; DDP's find_unused_parameters covers the other case).
    auto defined = torch::empty({static_cast<int64_t>(params.size())}, torch::kFloat32);
    float* flag = defined.data_ptr<float>();
    for (size_t i = 0; i < params.size(); ++i) flag[i] = params[i].grad().defined() ? 1.0f : 0.0f;
    impl_->run({defined});
    std::vector<torch::Tensor> grads;  // bucket members, reverse order as DDP's buckets
    for (size_t k = params.size(); k-- > 0;) {
      if (flag[k] == 0.0f) continue;
      const auto& p = params[k];
      if (!p.grad().defined()) p.mutable_grad() = torch::zeros_like(p);
      grads.push_back(p.grad());
    }
    const auto buckets =
        groups_by_type(grads, static_cast<size_t>(std::max(1.0, bucket_mb * 1024 * 1024)));
    std::vector<torch::Tensor> flats;
    std::vector<c10::intrusive_ptr<c10d::Work>> works;
    for (const auto& b : buckets) {
      flats.push_back(flat_cpu(grads, b));
      std::vector<torch::Tensor> one{flats.back()};
      works.push_back(impl_->pg->allreduce(one));  // SUM; buckets in flight together
    }
    for (size_t i = 0; i < buckets.size(); ++i) {
      works[i]->wait();
      flats[i].div_(static_cast<double>(opt_.world_size));
      unflatten_into(flats[i], grads, buckets[i]);
    }
  });
}

void Distributed::broadcast(const std::vector<torch::Tensor>& tensors, int root) {
  if (tensors.empty()) return;
  guarded("broadcast", [&] {
    torch::NoGradGuard ng;
    for (const auto& g : groups_by_type(tensors, static_cast<size_t>(-1))) {
      std::vector<torch::Tensor> one{flat_cpu(tensors, g)};
      c10d::BroadcastOptions o;
      o.rootRank = root;
      impl_->pg->broadcast(one, o)->wait();
      if (opt_.rank != root) unflatten_into(one[0], tensors, g);
    }
  });
}

std::vector<double> Distributed::average(const std::vector<double>& values) {
  std::vector<double> out(values);
  if (values.empty()) return out;
  guarded("all-reduce", [&] {
    auto t = torch::tensor(values, torch::kFloat64);
    impl_->run({t});
    t.div_(static_cast<double>(opt_.world_size));
    for (size_t i = 0; i < out.size(); ++i) out[i] = t[static_cast<int64_t>(i)].item<double>();
  });
  return out;
}

std::vector<int64_t> Distributed::broadcast_ints(const std::vector<int64_t>& values, int root) {
  std::vector<int64_t> out(values);
  if (values.empty()) return out;
  guarded("broadcast", [&] {
    std::vector<torch::Tensor> one{torch::tensor(values, torch::kInt64)};
    c10d::BroadcastOptions o;
    o.rootRank = root;
    impl_->pg->broadcast(one, o)->wait();
    for (size_t i = 0; i < out.size(); ++i)
      out[i] = one[0][static_cast<int64_t>(i)].item<int64_t>();
  });
  return out;
}

void Distributed::barrier() {
  guarded("barrier", [&] { impl_->pg->barrier()->wait(); });
}

void Distributed::all_reduce_sum(torch::Tensor& t) {
  guarded("SyncBatchNorm all-reduce", [&] {
    auto flat = t.detach().to(torch::kCPU).contiguous();
    impl_->run({flat});
    if (!flat.is_same(t)) t.detach().copy_(flat);
  });
}

namespace {

class GlooBatchNormGroup : public models::BatchNormGroup {
 public:
  explicit GlooBatchNormGroup(Distributed& dist) : dist_(dist) {}
  int world_size() const override { return dist_.world_size(); }
  void all_reduce_sum(torch::Tensor& t) override { dist_.all_reduce_sum(t); }

 private:
  Distributed& dist_;
};

}  // namespace

std::shared_ptr<models::BatchNormGroup> Distributed::batch_norm_group() {
  return std::make_shared<GlooBatchNormGroup>(*this);
}

void Distributed::work_progress(const std::string& tag) {
  guarded("progress report", [&] { impl_->store->add(tag + "/progress", 1); });
}

std::vector<double> Distributed::work_sum(const std::string& tag, const std::vector<double>& values,
                                          const std::string& what) {
  std::vector<double> out(values);
  guarded(what.c_str(), [&] {
    // The Gloo group's timeout applies to every collective and cannot be raised per call in
    // this LibTorch, so the ranks meet through the store first, polling, for as long as any
    // rank keeps reporting progress; the all-reduce then starts with every rank present.
    using Clock = std::chrono::steady_clock;
    const std::string done_key = tag + "/done", progress_key = tag + "/progress";
    impl_->store->add(done_key, 1);
    int64_t last = -1, done = 0;
    auto last_change = Clock::now();
    while ((done = impl_->store->add(done_key, 0)) < opt_.world_size) {
      const int64_t progress = impl_->store->add(progress_key, 0) + done;
      if (progress != last) {
        last = progress;
        last_change = Clock::now();
      } else if (std::chrono::duration<double>(Clock::now() - last_change).count() >
                 opt_.timeout_s) {
        std::ostringstream m;
        m << "rank " << opt_.rank << ": no rank made progress in " << what << " for "
          << opt_.timeout_s << " s";
        if (step_ >= 0) m << " at step " << step_;
        m << " (" << done << " of " << opt_.world_size
          << " ranks finished): a rank stalled or died (dist.timeout_s)";
        throw DistributedError(m.str());
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    if (values.empty()) return;
    auto t = torch::tensor(values, torch::kFloat64);
    impl_->run({t});
    const double* p = t.data_ptr<double>();
    std::copy(p, p + out.size(), out.begin());
  });
  return out;
}

}  // namespace defom::train
