// Deterministic multi-threaded batch loader (see loader.h).
#include "data/loader.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <iostream>
#include <limits>
#include <stdexcept>

#include "io/config.h"

namespace defom::data {

namespace {

// Stream tags: the epoch order and the substitute picks use index values no sample has.
constexpr std::uint64_t kOrderIndex = std::numeric_limits<std::uint64_t>::max();
constexpr std::uint64_t kSubstituteIndex = std::numeric_limits<std::uint64_t>::max() - 1;

cv::Mat as_float(const cv::Mat& m) {
  if (m.empty() || m.depth() == CV_32F) return m;
  cv::Mat out;
  m.convertTo(out, CV_32F);
  return out;
}

std::string size_str(const cv::Mat& m) {
  return std::to_string(m.cols) + "x" + std::to_string(m.rows);
}

// (H,W) single-channel CV_32F map -> plane of H*W floats.
void copy_plane(const cv::Mat& m, float* dst) {
  for (int y = 0; y < m.rows; ++y)
    std::memcpy(dst + static_cast<size_t>(y) * m.cols, m.ptr<float>(y), sizeof(float) * m.cols);
}

// (H,W,3) CV_32FC3 -> 3 planes of H*W floats.
void copy_chw(const cv::Mat& m, float* dst) {
  const size_t hw = static_cast<size_t>(m.rows) * m.cols;
  float* c0 = dst;
  float* c1 = dst + hw;
  float* c2 = dst + 2 * hw;
  for (int y = 0; y < m.rows; ++y) {
    const float* p = m.ptr<float>(y);
    const size_t o = static_cast<size_t>(y) * m.cols;
    for (int x = 0; x < m.cols; ++x) {
      c0[o + x] = p[3 * x];
      c1[o + x] = p[3 * x + 1];
      c2[o + x] = p[3 * x + 2];
    }
  }
}

}  // namespace

LoaderOptions LoaderOptions::training(const TrainConfig& train) {
  LoaderOptions o;
  o.batch_size = train.batch_size;
  o.num_workers = train.num_workers;
  o.seed = static_cast<std::uint64_t>(static_cast<std::int64_t>(train.seed));
  o.aug = AugmentParams::from_config(train);
  return o;
}

LoaderOptions LoaderOptions::evaluation(int num_workers) {
  LoaderOptions o;
  o.batch_size = 1;
  o.num_workers = num_workers;
  o.shuffle = false;
  o.drop_last = false;
  o.augment = false;
  o.num_epochs = 1;
  return o;
}

std::vector<size_t> shard_order(const std::vector<size_t>& order, int rank, int num_replicas) {
  if (num_replicas < 1 || rank < 0 || rank >= num_replicas)
    throw std::invalid_argument("shard_order: rank " + std::to_string(rank) + " of " +
                                std::to_string(num_replicas) + " replicas");
  if (order.empty()) throw std::invalid_argument("shard_order: empty order");
  const size_t w = static_cast<size_t>(num_replicas);
  const size_t per_rank = (order.size() + w - 1) / w;  // DistributedSampler.num_samples
  std::vector<size_t> shard;
  shard.reserve(per_rank);
  // torch pads with the head of the order (repeated as often as needed).
  for (size_t k = 0; k < per_rank; ++k)
    shard.push_back(order[(k * w + static_cast<size_t>(rank)) % order.size()]);
  return shard;
}

// ---- collation -------------------------------------------------------------------------------

Batch collate(const std::vector<StereoSample>& samples) {
  if (samples.empty()) throw DatasetError("collate: no samples");
  auto names = [&]() {
    std::string s;
    for (size_t i = 0; i < samples.size() && i < 8; ++i)
      s += (i ? ", " : "") + samples[i].files.left;
    if (samples.size() > 8) s += ", ...";
    return s;
  };
  const cv::Mat& first = samples[0].left;
  const int H = first.rows, W = first.cols;
  const bool has_disp = !samples[0].disp.empty();
  bool has_mask = true;
  for (const StereoSample& s : samples) {
    if (s.left.size() != first.size() || s.right.size() != first.size())
      throw DatasetError("cannot batch samples of different sizes (" + size_str(first) + " vs " +
                         s.files.left + " " + size_str(s.left) + "/" + size_str(s.right) +
                         "); use batch 1: " + names());
    if (s.left.channels() != 3 || s.right.channels() != 3)
      throw DatasetError(s.files.left + ": batching needs 3-channel images");
    if (s.disp.empty() == has_disp)
      throw DatasetError("cannot batch samples with and without ground truth: " + names());
    if (has_disp && (s.disp.size() != first.size() || s.disp.channels() != 1 ||
                     (!s.valid.empty() && s.valid.size() != first.size())))
      throw DatasetError(s.files.left + ": disparity/valid size differs from the images");
    if (s.mask.empty() || s.mask.size() != first.size() || s.mask.channels() != 1) has_mask = false;
  }
  const int64_t B = static_cast<int64_t>(samples.size());
  const size_t hw = static_cast<size_t>(H) * W;
  const auto opts = torch::TensorOptions().dtype(torch::kFloat32);
  Batch b;
  b.left = torch::empty({B, 3, H, W}, opts);
  b.right = torch::empty({B, 3, H, W}, opts);
  if (has_disp) {
    b.disp = torch::empty({B, 1, H, W}, opts);
    b.valid = torch::empty({B, 1, H, W}, opts);
  }
  if (has_mask) b.mask = torch::empty({B, 1, H, W}, opts);
  for (int64_t i = 0; i < B; ++i) {
    const StereoSample& s = samples[static_cast<size_t>(i)];
    copy_chw(as_float(s.left), b.left.data_ptr<float>() + i * 3 * hw);
    copy_chw(as_float(s.right), b.right.data_ptr<float>() + i * 3 * hw);
    if (has_disp) {
      const cv::Mat d = as_float(s.disp);
      copy_plane(d, b.disp.data_ptr<float>() + i * hw);
      float* v = b.valid.data_ptr<float>() + i * hw;
      if (!s.valid.empty()) {
        copy_plane(as_float(s.valid), v);
      } else {
        for (int y = 0; y < H; ++y) {
          const float* p = d.ptr<float>(y);
          for (int x = 0; x < W; ++x) v[static_cast<size_t>(y) * W + x] = std::isfinite(p[x]);
        }
      }
    }
    if (has_mask) copy_plane(as_float(s.mask), b.mask.data_ptr<float>() + i * hw);
    b.files.push_back(s.files.left);
  }
  return b;
}

// ---- loader ------------------------------------------------------------------------------------

Loader::Loader(std::shared_ptr<const StereoDataset> dataset, LoaderOptions options)
    : dataset_(std::move(dataset)), opt_(std::move(options)) {
  if (!dataset_) throw std::invalid_argument("Loader: no dataset");
  if (opt_.batch_size <= 0) throw std::invalid_argument("Loader: batch_size must be positive");
  if (opt_.num_workers < 0) throw std::invalid_argument("Loader: num_workers must be >= 0");
  if (opt_.prefetch < 0) throw std::invalid_argument("Loader: prefetch must be >= 0");
  if (opt_.start_epoch < 0 || opt_.start_batch < 0)
    throw std::invalid_argument("Loader: start position must not be negative");
  if (opt_.max_attempts < 1) throw std::invalid_argument("Loader: max_attempts must be >= 1");
  if (opt_.num_replicas < 1 || opt_.rank < 0 || opt_.rank >= opt_.num_replicas)
    throw std::invalid_argument("Loader: rank must be in [0, num_replicas)");
  if (opt_.augment) opt_.aug.validate();
  if (!opt_.warn) opt_.warn = [](const std::string& m) { std::cerr << "warning: " << m << "\n"; };

  const int64_t w = opt_.num_replicas;
  const int64_t n_all = static_cast<int64_t>(dataset_->size());
  const int64_t n = w > 1 ? (n_all + w - 1) / w : n_all;  // this rank's shard
  const int64_t bs = opt_.batch_size;
  batches_per_epoch_ = opt_.drop_last ? n / bs : (n + bs - 1) / bs;
  if (batches_per_epoch_ == 0)
    throw DatasetError(dataset_->name() + ": " + std::to_string(n) + " samples" +
                       (w > 1 ? " per rank" : "") + " make no batch of " + std::to_string(bs) +
                       (opt_.drop_last ? " (the incomplete batch is dropped)" : ""));
  first_ = opt_.start_epoch * batches_per_epoch_ + opt_.start_batch;
  end_ = opt_.num_epochs < 0 ? std::numeric_limits<int64_t>::max()
                             : opt_.num_epochs * batches_per_epoch_;
  next_job_ = consumed_ = first_;
  depth_ = opt_.prefetch > 0 ? opt_.prefetch : 2 * std::max(1, opt_.num_workers);

  workers_.reserve(static_cast<size_t>(opt_.num_workers));
  try {
    for (int i = 0; i < opt_.num_workers; ++i) workers_.emplace_back([this] { worker_loop(); });
  } catch (...) {
    {
      std::lock_guard<std::mutex> lk(mu_);
      stop_ = true;
    }
    stopping_ = true;
    cv_work_.notify_all();
    for (std::thread& t : workers_) t.join();
    throw;
  }
}

Loader::~Loader() {
  {
    std::lock_guard<std::mutex> lk(mu_);
    stop_ = true;
  }
  stopping_ = true;
  cv_work_.notify_all();
  cv_done_.notify_all();
  for (std::thread& t : workers_)
    if (t.joinable()) t.join();
}

std::pair<int64_t, int64_t> Loader::position() const {
  std::lock_guard<std::mutex> lk(mu_);
  return {consumed_ / batches_per_epoch_, consumed_ % batches_per_epoch_};
}

int64_t Loader::skipped() const { return skipped_.load(); }

std::vector<size_t> Loader::epoch_order(int64_t epoch) const {
  const size_t n = dataset_->size();
  std::vector<size_t> order;
  if (!opt_.shuffle) {
    order.resize(n);
    for (size_t i = 0; i < n; ++i) order[i] = i;
  } else {
    Rng rng = make_rng(opt_.seed, epoch, kOrderIndex);
    order = random_permutation(n, rng);
  }
  if (opt_.num_replicas > 1) return shard_order(order, opt_.rank, opt_.num_replicas);
  return order;
}

std::shared_ptr<const std::vector<size_t>> Loader::order_for(int64_t epoch) {
  {
    std::lock_guard<std::mutex> lk(mu_);
    auto it = orders_.find(epoch);
    if (it != orders_.end()) return it->second;
  }
  auto order = std::make_shared<const std::vector<size_t>>(epoch_order(epoch));
  std::lock_guard<std::mutex> lk(mu_);
  return orders_.emplace(epoch, std::move(order)).first->second;
}

void Loader::warn(const std::string& msg) {
  std::lock_guard<std::mutex> lk(warn_mu_);
  opt_.warn(msg);
}

StereoSample Loader::load_one(size_t index, int64_t epoch, uint64_t attempt, bool* sparse) const {
  StereoSample s = dataset_->load(index);
  const bool is_sparse = dataset_->sparse() || s.files.sparse;
  if (sparse) *sparse = is_sparse;
  if (!opt_.augment) return s;
  Rng rng = make_rng(opt_.seed, epoch, index, attempt);
  return augment_sample(s, is_sparse, opt_.aug, rng);
}

Loader::Result Loader::build(int64_t global_batch) {
  Result result;
  const int64_t epoch = global_batch / batches_per_epoch_;
  const int64_t in_epoch = global_batch % batches_per_epoch_;
  auto describe = [&](size_t index, const char* what) {
    std::string file;
    try {
      file = dataset_->sample(index).left;
    } catch (...) {
    }
    return dataset_->name() + " sample " + std::to_string(index) + " (" + file + "): " + what;
  };
  try {
    const std::shared_ptr<const std::vector<size_t>> order = order_for(epoch);
    const size_t n = order->size();
    const size_t begin = static_cast<size_t>(in_epoch) * static_cast<size_t>(opt_.batch_size);
    const size_t end = std::min(n, begin + static_cast<size_t>(opt_.batch_size));
    std::vector<StereoSample> samples;
    std::vector<size_t> indices;
    samples.reserve(end - begin);
    for (size_t pos = begin; pos < end; ++pos) {
      if (stopping_) return result;
      const size_t index = (*order)[pos];
      try {
        samples.push_back(load_one(index, epoch, 0, nullptr));
        indices.push_back(index);
        continue;
      } catch (const std::exception& e) {
        const std::string msg = describe(index, e.what());
        if (opt_.on_error == OnError::stop) throw DatasetError(msg);
        const int64_t count = ++skipped_;
        warn("skipping " + msg + " (skipped so far: " + std::to_string(count) + ")");
      }
      // Skip mode: deterministic substitutes drawn from (seed, epoch, position, attempt).
      bool replaced = false;
      for (int attempt = 1; attempt <= opt_.max_attempts && !replaced; ++attempt) {
        if (stopping_) return result;
        // Sharded: the position in the padded epoch order, the same pick a single process makes.
        const size_t global_pos =
            pos * static_cast<size_t>(opt_.num_replicas) + static_cast<size_t>(opt_.rank);
        Rng pick = make_rng(opt_.seed ^ kSubstituteIndex, epoch, global_pos, attempt);
        const size_t sub = static_cast<size_t>(
            randint(pick, 0, static_cast<int64_t>(opt_.num_replicas > 1 ? dataset_->size() : n)));
        try {
          samples.push_back(load_one(sub, epoch, static_cast<uint64_t>(attempt), nullptr));
          indices.push_back(sub);
          replaced = true;
        } catch (const std::exception& e) {
          const int64_t count = ++skipped_;
          warn("skipping substitute " + describe(sub, e.what()) +
               " (skipped so far: " + std::to_string(count) + ")");
        }
      }
      if (!replaced)
        throw DatasetError(describe(index, "failed, and so did ") +
                           std::to_string(opt_.max_attempts) + " substitutes");
    }
    Batch b = collate(samples);
    b.indices = std::move(indices);
    b.epoch = epoch;
    b.batch = in_epoch;
    result.batch = std::move(b);
  } catch (const DatasetError&) {
    result.error = std::current_exception();
  } catch (const std::exception& e) {
    result.error = std::make_exception_ptr(DatasetError(
        "epoch " + std::to_string(epoch) + " batch " + std::to_string(in_epoch) + ": " + e.what()));
  } catch (...) {
    result.error =
        std::make_exception_ptr(DatasetError("epoch " + std::to_string(epoch) + " batch " +
                                             std::to_string(in_epoch) + ": unknown exception"));
  }
  return result;
}

void Loader::worker_loop() {
  std::unique_lock<std::mutex> lk(mu_);
  while (true) {
    cv_work_.wait(lk,
                  [&] { return stop_ || (next_job_ < end_ && next_job_ < consumed_ + depth_); });
    if (stop_) return;
    const int64_t job = next_job_++;
    lk.unlock();
    Result r = build(job);
    lk.lock();
    if (stop_) return;
    done_.emplace(job, std::move(r));
    cv_done_.notify_all();
  }
}

std::optional<Batch> Loader::next() {
  Result r;
  if (workers_.empty()) {
    int64_t job;
    {
      std::lock_guard<std::mutex> lk(mu_);
      if (consumed_ >= end_) return std::nullopt;
      job = consumed_;
    }
    r = build(job);
    std::lock_guard<std::mutex> lk(mu_);
    ++consumed_;
    orders_.erase(orders_.begin(), orders_.lower_bound(consumed_ / batches_per_epoch_));
  } else {
    std::unique_lock<std::mutex> lk(mu_);
    if (consumed_ >= end_) return std::nullopt;
    cv_done_.wait(lk, [&] { return stop_ || done_.count(consumed_) > 0; });
    if (stop_) return std::nullopt;
    auto it = done_.find(consumed_);
    r = std::move(it->second);
    done_.erase(it);
    ++consumed_;
    orders_.erase(orders_.begin(), orders_.lower_bound(consumed_ / batches_per_epoch_));
    cv_work_.notify_all();
  }
  if (r.error) std::rethrow_exception(r.error);
  if (!r.batch) throw DatasetError("loader stopped while building a batch");
  return std::move(r.batch);
}

}  // namespace defom::data
