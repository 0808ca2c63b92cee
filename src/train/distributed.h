// Multi-process data-parallel training on LibTorch's c10d: a c10d::TCPStore at the master for
// the rendezvous and a c10d::ProcessGroupGloo for the collectives (the reference runs
// DistributedDataParallel; its launcher is torchrun, whose environment is read here).
//
// What a distributed run does (see Trainer): every rank builds the same model, rank 0's
// parameters and buffers are broadcast to the others, each rank trains on its shard of every
// epoch's order (data::LoaderOptions::num_replicas) with train.batch_size / world_size samples,
// gradients are averaged over the ranks between backward and clipping, and rank 0 alone logs and
// writes files. c10d headers stay inside distributed.cpp.
#pragma once

#include <torch/types.h>

#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "io/config.h"

namespace defom::models {
class BatchNormGroup;
}

namespace defom::train {

// A distributed run cannot start or go on: a peer did not connect within the timeout, died, or
// a collective failed. The message names this rank and what it was doing; the last checkpoint
// written by rank 0 is left as it was.
class DistributedError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct DistOptions {
  int rank = 0;
  int world_size = 1;
  int local_rank = 0;
  int local_world_size = 1;  // processes on this machine (thread split)
  std::string master_addr = "127.0.0.1";
  int master_port = 29500;
  double timeout_s = 1800;  // rendezvous and every collective (dist.timeout_s)

  bool enabled() const { return world_size > 1; }
};

// The options of a validated config's dist section (torchrun's environment and defom_train's
// flags fill it: io/config_cli.h add_distributed_options), its -1 defaults resolved
// (DistConfig::resolved_local_rank, resolved_local_world_size).
DistOptions dist_options(const DistConfig& dist);

class Distributed {
 public:
  // Rendezvous at master_addr:master_port (rank 0 hosts the TCPStore) and connects the Gloo
  // process group. Throws DistributedError if the peers do not all arrive within timeout_s.
  // Gloo listens on the interface named by GLOO_SOCKET_IFNAME (as with PyTorch) or else on the
  // local address that routes to master_addr (endpoint() says which).
  explicit Distributed(const DistOptions& options);
  ~Distributed();
  Distributed(const Distributed&) = delete;
  Distributed& operator=(const Distributed&) = delete;

  int rank() const { return opt_.rank; }
  int world_size() const { return opt_.world_size; }
  bool is_main() const { return opt_.rank == 0; }
  const DistOptions& options() const { return opt_; }
  // Where this rank's Gloo connections are made, for the log ("10.0.0.2 (the address that
  // routes to MASTER_ADDR 10.0.0.1)").
  const std::string& endpoint() const { return endpoint_; }

  // The global step named in error messages.
  void set_step(int64_t step) { step_ = step; }

  // DDP's gradient averaging: the gradients of `params` (in this order on every rank) are
  // summed over the ranks in buckets of about bucket_mb MB (all launched, then awaited) and
  // divided by world_size, in place. A parameter whose gradient is undefined on every rank keeps
  // it undefined; one defined on some ranks only gets zeros from the others.
  void average_gradients(const std::vector<torch::Tensor>& params, double bucket_mb = 25.0);

  // Copies rank `root`'s values of the tensors into every rank's (in place, no autograd).
  void broadcast(const std::vector<torch::Tensor>& tensors, int root = 0);

  // The mean over the ranks of each value.
  std::vector<double> average(const std::vector<double>& values);

  // The values of rank `root` (e.g. to check all ranks agree on the resume step).
  std::vector<int64_t> broadcast_ints(const std::vector<int64_t>& values, int root = 0);

  void barrier();

  // Sums `t` over the ranks, in place.
  void all_reduce_sum(torch::Tensor& t);

  // This process group as SyncBatchNorm's group (models::DEFOMStereo::set_batch_norm_group). It
  // refers to this object, which must outlive the model's use of it.
  std::shared_ptr<models::BatchNormGroup> batch_norm_group();

  // Work split over the ranks that takes long (validation sharded over the ranks): each rank
  // calls work_progress(tag) after each unit of its share, then work_sum(tag, values), which waits
  // until every rank has finished its share and returns the elementwise sum of their values.
  // The wait is bounded by progress, not by the length of the work: it ends with a
  // DistributedError only when no rank has reported progress or finished for timeout_s (a rank
  // stalled or died), however long the whole work takes. `tag` names one piece of work (unique
  // per call, the same on every rank; e.g. "validation/<step>"); `what` goes into messages.
  void work_progress(const std::string& tag);
  std::vector<double> work_sum(const std::string& tag, const std::vector<double>& values,
                               const std::string& what);

 private:
  struct Impl;
  // Runs `fn` (a collective); any failure becomes a DistributedError naming rank, what, step.
  template <class Fn>
  void guarded(const char* what, Fn&& fn);

  DistOptions opt_;
  std::string endpoint_;
  int64_t step_ = -1;
  std::unique_ptr<Impl> impl_;
};

}  // namespace defom::train
