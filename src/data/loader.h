// Batches of stereo samples for training and evaluation, decoded and augmented by worker
// threads ahead of the consumer.
//
// Order and content are deterministic: epoch e visits the samples in a permutation drawn from
// (seed, e) (or in listing order without shuffling), cut into batches of batch_size; with
// drop_last (training, as the reference's DataLoader(drop_last=True)) the incomplete tail batch
// is dropped. Sample i of epoch e is augmented with an Rng seeded from (seed, e, i), so batch k
// of epoch e is the same whatever num_workers is, and a loader started at (e, k) continues
// exactly where an uninterrupted one would be (checkpoint position() and pass it back as
// start_epoch/start_batch to resume).
//
// Workers (num_workers > 0) each build whole batches; at most prefetch batches are built or
// waiting beyond the one the consumer asks for next. num_workers = 0 builds each batch in the
// calling thread inside next(). The destructor stops and joins the workers without waiting for
// the remaining batches (a batch being built is abandoned between samples).
//
// Sharding (distributed training): with num_replicas W > 1 the loader serves rank `rank`'s
// shard of each epoch's order as torch's DistributedSampler (drop_last=False) does: the order
// is padded to a multiple of W by repeating its head, and rank r takes positions r, r+W, ...;
// batches of batch_size (the per-rank batch) are then cut from the shard. Batch k of the W
// ranks together holds positions [k*W*batch_size, (k+1)*W*batch_size) of the padded order: the
// samples of batch k of a single-process loader with batch W*batch_size.
//
// Errors: a sample that fails to load or augment either stops the run (OnError::stop: next()
// throws DatasetError for that batch, naming the sample's index and left file; later calls go
// on with the following batches) or is skipped (OnError::skip: a warning names it, skipped()
// counts it, and a deterministic substitute - a random other sample, same epoch - takes its
// place so batches keep their size; after max_attempts failures in a row the batch fails as in
// Stop mode).
#pragma once

#include <torch/types.h>

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <exception>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "data/augment.h"
#include "data/dataset.h"
#include "io/config.h"

namespace defom {
struct TrainConfig;
}

namespace defom::data {

struct Batch {
  torch::Tensor left, right;  // (B,3,H,W) float32 RGB 0..255
  torch::Tensor disp;         // (B,1,H,W) float32; undefined when the samples have no ground truth
  torch::Tensor valid;        // (B,1,H,W) float32 0/1; undefined like disp
  torch::Tensor mask;         // (B,1,H,W) raw extra mask (evaluation without augmentation, when
                              // every sample has one), else undefined
  std::vector<std::string> files;  // left image of each sample
  std::vector<size_t> indices;     // dataset index of each sample
  int64_t epoch = 0;
  int64_t batch = 0;  // index of the batch within its epoch
};

struct LoaderOptions {
  int batch_size = 8;
  int num_workers = 2;
  int prefetch = 0;  // batches built ahead; 0 = 2 * max(1, num_workers)
  std::uint64_t seed = 1234;
  bool shuffle = true;
  bool drop_last = true;
  bool augment = true;  // augment_sample (training); off = samples as decoded
  AugmentParams aug;
  int64_t start_epoch = 0;  // resume position: the first batch returned is
  int64_t start_batch = 0;  // (start_epoch, start_batch); start_batch may exceed an epoch
  int64_t num_epochs = -1;  // next() returns nullopt after epoch num_epochs-1; -1 = endless
  OnError on_error = OnError::stop;  // eval.on_error's enum (io/config.h)
  int max_attempts = 8;              // Skip mode: substitutes tried for one failing sample
  int num_replicas = 1;              // distributed sharding (see above): number of ranks
  int rank = 0;                      // and this loader's rank, 0 <= rank < num_replicas
  // Warnings (skipped samples); default prints to std::cerr. Called from worker threads, one
  // at a time.
  std::function<void(const std::string&)> warn;

  // Training: train.batch_size, num_workers, seed and the augmentation of `train`; shuffled,
  // drop_last, endless.
  static LoaderOptions training(const TrainConfig& train);
  // Evaluation: batch 1, listing order, no augmentation, one epoch, no drop_last, 1 worker.
  static LoaderOptions evaluation(int num_workers = 1);
};

class Loader {
 public:
  // The loader shares ownership of the dataset; its load() is called from the worker threads
  // concurrently. Throws DatasetError if an epoch holds no batch (fewer samples
  // than batch_size with drop_last, or an empty dataset) and std::invalid_argument for bad
  // options.
  Loader(std::shared_ptr<const StereoDataset> dataset, LoaderOptions options);
  ~Loader();
  Loader(const Loader&) = delete;
  Loader& operator=(const Loader&) = delete;

  // The next batch in order; std::nullopt after the last epoch (never for num_epochs = -1).
  // Throws DatasetError for a batch that failed (see above); the following call continues.
  std::optional<Batch> next();

  int64_t batches_per_epoch() const { return batches_per_epoch_; }
  // (epoch, batch) of the batch the next call of next() returns.
  std::pair<int64_t, int64_t> position() const;
  // Samples skipped so far (Skip mode).
  int64_t skipped() const;
  const LoaderOptions& options() const { return opt_; }
  // Dataset indices of epoch `epoch` in visiting order (all samples of this rank's shard,
  // including a dropped tail; every sample when num_replicas is 1).
  std::vector<size_t> epoch_order(int64_t epoch) const;

 private:
  struct Result {
    std::optional<Batch> batch;
    std::exception_ptr error;
  };

  Result build(int64_t global_batch);
  StereoSample load_one(size_t index, int64_t epoch, uint64_t attempt, bool* sparse) const;
  std::shared_ptr<const std::vector<size_t>> order_for(int64_t epoch);
  void worker_loop();
  void warn(const std::string& msg);

  std::shared_ptr<const StereoDataset> dataset_;
  LoaderOptions opt_;
  int64_t batches_per_epoch_ = 0;
  int64_t first_ = 0;  // global batch index = epoch * batches_per_epoch + batch
  int64_t end_ = 0;    // one past the last global batch (INT64_MAX when endless)
  int depth_ = 1;

  mutable std::mutex mu_;
  std::condition_variable cv_work_, cv_done_;
  int64_t next_job_ = 0;  // next global batch a worker takes
  int64_t consumed_ = 0;  // next global batch next() returns
  bool stop_ = false;
  std::map<int64_t, Result> done_;
  std::map<int64_t, std::shared_ptr<const std::vector<size_t>>> orders_;
  std::atomic<bool> stopping_{false};
  std::atomic<int64_t> skipped_{0};
  std::mutex warn_mu_;
  std::vector<std::thread> workers_;
};

// Rank `rank`'s shard of `order` among `num_replicas` ranks (DistributedSampler, drop_last
// False): pad to a multiple of num_replicas by repeating the head, take every num_replicas-th
// position starting at rank. Throws std::invalid_argument for an empty order or a bad rank.
std::vector<size_t> shard_order(const std::vector<size_t>& order, int rank, int num_replicas);

// Copies equally sized samples into a batch (images HWC -> CHW). Throws DatasetError naming the
// files when sizes differ or some samples have ground truth and others not.
Batch collate(const std::vector<StereoSample>& samples);

}  // namespace defom::data
