// Loader (src/data/loader.h): shapes, order independent of the thread count, exact resume,
// shutdown, error delivery and skipping.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <memory>
#include <mutex>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "data/loader.h"

using namespace defom::data;

namespace {

// In-memory samples: a smooth pattern whose offset encodes the index, constant disparity.
class MemoryDataset : public StereoDataset {
 public:
  MemoryDataset(size_t n, int h, int w, std::set<size_t> broken = {}, int delay_ms = 0)
      : h_(h), w_(w), broken_(std::move(broken)), delay_ms_(delay_ms) {
    for (size_t i = 0; i < n; ++i) {
      SampleFiles f;
      f.left = "mem/left_" + std::to_string(i) + ".png";
      f.right = "mem/right_" + std::to_string(i) + ".png";
      f.disp = "mem/disp_" + std::to_string(i) + ".pfm";
      f.encoding = DispEncoding::Pfm;
      files_.push_back(f);
    }
  }
  std::string name() const override { return "memory"; }
  bool sparse() const override { return false; }
  const std::vector<SampleFiles>& samples() const override { return files_; }
  StereoSample load(size_t i) const override {
    ++loads;
    if (delay_ms_ > 0) std::this_thread::sleep_for(std::chrono::milliseconds(delay_ms_));
    if (broken_.count(i)) throw DatasetError(files_.at(i).left + ": cannot decode (test)");
    StereoSample s;
    s.files = files_.at(i);
    s.left.create(h_, w_, CV_32FC3);
    s.right.create(h_, w_, CV_32FC3);
    for (int y = 0; y < h_; ++y)
      for (int x = 0; x < w_; ++x) {
        const float v = static_cast<float>((x * 7 + y * 3 + static_cast<int>(i) * 11) % 256);
        s.left.at<cv::Vec3f>(y, x) = cv::Vec3f(v, 255 - v, static_cast<float>(i % 256));
        const float vr = static_cast<float>(((x + 4) * 7 + y * 3 + static_cast<int>(i) * 11) % 256);
        s.right.at<cv::Vec3f>(y, x) = cv::Vec3f(vr, 255 - vr, static_cast<float>(i % 256));
      }
    s.disp = cv::Mat(h_, w_, CV_32FC1, cv::Scalar(4.0f + static_cast<float>(i)));
    s.valid = cv::Mat(h_, w_, CV_32FC1, cv::Scalar(1.0f));
    s.mask = cv::Mat(h_, w_, CV_32FC1, cv::Scalar(255.0f));
    return s;
  }
  mutable std::atomic<int> loads{0};

 private:
  int h_, w_;
  std::set<size_t> broken_;
  int delay_ms_;
  std::vector<SampleFiles> files_;
};

LoaderOptions small_options(int workers) {
  LoaderOptions o;
  o.batch_size = 3;
  o.num_workers = workers;
  o.seed = 99;
  o.aug.crop_size = {32, 48};
  o.warn = [](const std::string&) {};
  return o;
}

// Runs `body`, and ends the test binary with a message if it has not returned after `guard`: a
// hang guard far above what the body takes (a fraction of a second), not a speed claim. A hung
// destructor cannot be recovered from; ctest's timeout would say less, and later.
void abort_if_hangs(const std::function<void()>& body,
                    std::chrono::seconds guard = std::chrono::seconds(60)) {
  std::mutex m;
  std::condition_variable cv;
  bool done = false;
  std::thread watchdog([&] {
    std::unique_lock<std::mutex> lk(m);
    if (!cv.wait_for(lk, guard, [&] { return done; })) {
      std::fprintf(stderr, "hang guard: still running after %lld s\n",
                   static_cast<long long>(guard.count()));
      std::abort();
    }
  });
  body();
  {
    std::lock_guard<std::mutex> lk(m);
    done = true;
  }
  cv.notify_one();
  watchdog.join();
}

std::vector<Batch> take(Loader& l, int n) {
  std::vector<Batch> out;
  for (int i = 0; i < n; ++i) {
    std::optional<Batch> b = l.next();
    if (!b) break;
    out.push_back(std::move(*b));
  }
  return out;
}

void expect_same(const Batch& a, const Batch& b) {
  EXPECT_EQ(a.indices, b.indices);
  EXPECT_EQ(a.files, b.files);
  EXPECT_EQ(a.epoch, b.epoch);
  EXPECT_EQ(a.batch, b.batch);
  EXPECT_TRUE(torch::equal(a.left, b.left));
  EXPECT_TRUE(torch::equal(a.right, b.right));
  EXPECT_TRUE(torch::equal(a.disp, b.disp));
  EXPECT_TRUE(torch::equal(a.valid, b.valid));
}

}  // namespace

TEST(Loader, BatchShapesAndTypes) {
  auto ds = std::make_shared<MemoryDataset>(10, 48, 64);
  Loader loader(ds, small_options(1));
  EXPECT_EQ(loader.batches_per_epoch(), 3);  // 10 / 3, tail dropped
  std::optional<Batch> b = loader.next();
  ASSERT_TRUE(b);
  EXPECT_EQ(b->left.sizes(), (std::vector<int64_t>{3, 3, 32, 48}));
  EXPECT_EQ(b->right.sizes(), (std::vector<int64_t>{3, 3, 32, 48}));
  EXPECT_EQ(b->disp.sizes(), (std::vector<int64_t>{3, 1, 32, 48}));
  EXPECT_EQ(b->valid.sizes(), (std::vector<int64_t>{3, 1, 32, 48}));
  EXPECT_EQ(b->left.scalar_type(), torch::kFloat32);
  EXPECT_EQ(b->disp.scalar_type(), torch::kFloat32);
  EXPECT_EQ(b->valid.scalar_type(), torch::kFloat32);
  EXPECT_GE(b->left.min().item<float>(), 0.0f);
  EXPECT_LE(b->left.max().item<float>(), 255.0f);
  EXPECT_FALSE(b->mask.defined());  // augmented batches carry no mask
  EXPECT_EQ(b->indices.size(), 3u);
  ASSERT_EQ(b->files.size(), 3u);
  EXPECT_EQ(b->files[0], "mem/left_" + std::to_string(b->indices[0]) + ".png");
  EXPECT_EQ(b->epoch, 0);
  EXPECT_EQ(b->batch, 0);
  EXPECT_EQ(loader.position(), (std::pair<int64_t, int64_t>(0, 1)));
  // valid is 0/1 and the disparity is the sample's (4 + index) times the x factor.
  EXPECT_TRUE(torch::all((b->valid == 0) | (b->valid == 1)).item<bool>());
  for (int i = 0; i < 3; ++i) {
    const float d = b->disp[i].max().item<float>();
    const float base = 4.0f + static_cast<float>(b->indices[static_cast<size_t>(i)]);
    EXPECT_GT(d, base * 0.5f);
    EXPECT_LT(d, base * 3.0f);
  }
}

TEST(Loader, OrderIsTheSameForAnyNumberOfWorkers) {
  auto ds = std::make_shared<MemoryDataset>(10, 48, 64);
  std::vector<Batch> ref;
  {
    Loader l(ds, small_options(0));
    ref = take(l, 7);  // over two epochs
  }
  ASSERT_EQ(ref.size(), 7u);
  // Each epoch visits distinct samples, and the two epochs are shuffled differently.
  std::vector<size_t> o0, o1;
  for (const Batch& b : ref) {
    if (b.epoch == 0) o0.insert(o0.end(), b.indices.begin(), b.indices.end());
    if (b.epoch == 1) o1.insert(o1.end(), b.indices.begin(), b.indices.end());
  }
  EXPECT_EQ(std::set<size_t>(o0.begin(), o0.end()).size(), 9u);
  EXPECT_EQ(std::set<size_t>(o1.begin(), o1.end()).size(), 9u);
  EXPECT_NE(o0, o1);
  EXPECT_EQ(ref[3].epoch, 1);
  EXPECT_EQ(ref[3].batch, 0);
  for (int workers : {1, 2, 4}) {
    LoaderOptions o = small_options(workers);
    o.prefetch = workers == 4 ? 3 : 0;
    Loader l(ds, o);
    const std::vector<Batch> got = take(l, 7);
    ASSERT_EQ(got.size(), ref.size()) << workers << " workers";
    for (size_t i = 0; i < got.size(); ++i) {
      SCOPED_TRACE("workers " + std::to_string(workers) + " batch " + std::to_string(i));
      expect_same(got[i], ref[i]);
    }
  }
}

TEST(Loader, ResumeMatchesAnUninterruptedRun) {
  auto ds = std::make_shared<MemoryDataset>(11, 48, 64);
  std::vector<Batch> full;
  {
    Loader l(ds, small_options(2));
    full = take(l, 9);
  }
  ASSERT_EQ(full.size(), 9u);
  // Resume at (epoch 1, batch 2) = global batch 5; also (0, 5) spelled past the epoch end.
  for (auto start :
       {std::make_pair<int64_t, int64_t>(1, 2), std::make_pair<int64_t, int64_t>(0, 5)}) {
    for (int workers : {0, 2}) {
      LoaderOptions o = small_options(workers);
      o.start_epoch = start.first;
      o.start_batch = start.second;
      Loader l(ds, o);
      EXPECT_EQ(l.position(), (std::pair<int64_t, int64_t>(1, 2)));
      const std::vector<Batch> got = take(l, 4);
      ASSERT_EQ(got.size(), 4u);
      for (size_t i = 0; i < got.size(); ++i) expect_same(got[i], full[5 + i]);
    }
  }
}

TEST(Loader, StopsAfterNumEpochs) {
  auto ds = std::make_shared<MemoryDataset>(7, 48, 64);
  for (int workers : {0, 2}) {
    LoaderOptions o = small_options(workers);
    o.num_epochs = 2;
    Loader l(ds, o);
    EXPECT_EQ(take(l, 100).size(), 4u);  // 2 batches per epoch
    EXPECT_FALSE(l.next());
  }
}

TEST(Loader, EarlyDestructionDoesNotHang) {
  // Endless loaders: a destructor that waited for the work to run out would never return.
  auto ds = std::make_shared<MemoryDataset>(40, 48, 64, std::set<size_t>{}, /*delay_ms=*/20);
  abort_if_hangs([&] {
    {
      LoaderOptions o = small_options(4);
      o.prefetch = 8;
      Loader l(ds, o);  // destroyed before anything is consumed
    }
    {
      Loader l(ds, small_options(2));
      ASSERT_TRUE(l.next());
      // Consumer stops here with batches in flight and the prefetch queue full.
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  });
  // No worker outlived its loader: nothing loads any more.
  const int loads = ds->loads.load();
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  EXPECT_EQ(ds->loads.load(), loads);
}

TEST(Loader, PrefetchIsBounded) {
  auto ds = std::make_shared<MemoryDataset>(60, 48, 64);
  LoaderOptions o = small_options(2);
  o.prefetch = 2;
  Loader l(ds, o);
  ASSERT_TRUE(l.next());
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  // One batch consumed, at most `prefetch` more built: (1 + 2) batches of 3 samples.
  EXPECT_LE(ds->loads.load(), 3 * 3);
}

TEST(Loader, ErrorNamesTheFileAndTheRunGoesOn) {
  auto ds = std::make_shared<MemoryDataset>(9, 48, 64, std::set<size_t>{4});
  for (int workers : {0, 2}) {
    LoaderOptions o = small_options(workers);
    o.shuffle = false;  // sample 4 is in batch 1
    o.num_epochs = 1;
    Loader l(ds, o);
    ASSERT_TRUE(l.next());
    try {
      l.next();
      FAIL() << "expected a DatasetError";
    } catch (const DatasetError& e) {
      const std::string what = e.what();
      EXPECT_NE(what.find("mem/left_4.png"), std::string::npos) << what;
      EXPECT_NE(what.find("sample 4"), std::string::npos) << what;
    }
    std::optional<Batch> b = l.next();
    ASSERT_TRUE(b);
    EXPECT_EQ(b->batch, 2);
    EXPECT_EQ(b->indices, (std::vector<size_t>{6, 7, 8}));
    EXPECT_FALSE(l.next());
    EXPECT_EQ(l.skipped(), 0);
  }
}

TEST(Loader, SkipModeWarnsCountsAndSubstitutes) {
  auto ds = std::make_shared<MemoryDataset>(9, 48, 64, std::set<size_t>{1, 4});
  std::vector<Batch> ref;
  for (int workers : {0, 2}) {
    LoaderOptions o = small_options(workers);
    o.on_error = defom::OnError::skip;
    o.num_epochs = 1;
    auto warnings = std::make_shared<std::vector<std::string>>();
    auto mu = std::make_shared<std::mutex>();
    o.warn = [warnings, mu](const std::string& m) {
      std::lock_guard<std::mutex> lk(*mu);
      warnings->push_back(m);
    };
    Loader l(ds, o);
    const std::vector<Batch> got = take(l, 10);
    ASSERT_EQ(got.size(), 3u);
    for (const Batch& b : got) {
      EXPECT_EQ(b.left.size(0), 3);
      for (size_t i : b.indices) EXPECT_TRUE(i != 1 && i != 4);
    }
    EXPECT_GE(l.skipped(), 2);
    EXPECT_EQ(static_cast<int64_t>(warnings->size()), l.skipped());
    bool named1 = false, named4 = false;
    for (const std::string& w : *warnings) {
      named1 |= w.find("mem/left_1.png") != std::string::npos;
      named4 |= w.find("mem/left_4.png") != std::string::npos;
    }
    EXPECT_TRUE(named1);
    EXPECT_TRUE(named4);
    if (ref.empty()) {
      ref = got;
    } else {
      for (size_t i = 0; i < got.size(); ++i) expect_same(got[i], ref[i]);  // deterministic
    }
  }
}

TEST(Loader, EvaluationModeKeepsOrderAndSizes) {
  auto ds = std::make_shared<MemoryDataset>(4, 30, 50);
  Loader l(ds, LoaderOptions::evaluation());
  for (size_t i = 0; i < 4; ++i) {
    std::optional<Batch> b = l.next();
    ASSERT_TRUE(b);
    EXPECT_EQ(b->indices, std::vector<size_t>{i});
    EXPECT_EQ(b->left.sizes(), (std::vector<int64_t>{1, 3, 30, 50}));
    EXPECT_EQ(b->disp.sizes(), (std::vector<int64_t>{1, 1, 30, 50}));
    ASSERT_TRUE(b->mask.defined());
    EXPECT_EQ(b->mask.max().item<float>(), 255.0f);
    // Not augmented: values as decoded.
    EXPECT_EQ(b->disp.max().item<float>(), 4.0f + static_cast<float>(i));
    EXPECT_EQ(b->left[0][2].max().item<float>(), static_cast<float>(i));
  }
  EXPECT_FALSE(l.next());
}

TEST(Loader, RejectsDatasetsWithoutAFullBatch) {
  auto ds = std::make_shared<MemoryDataset>(2, 48, 64);
  EXPECT_THROW({ Loader l(ds, small_options(0)); }, DatasetError);
  LoaderOptions o = small_options(0);
  o.batch_size = 0;
  EXPECT_THROW({ Loader l(ds, o); }, std::invalid_argument);
}

TEST(Loader, CollateRejectsMixedSizes) {
  auto ds = std::make_shared<MemoryDataset>(1, 30, 50);
  auto other = std::make_shared<MemoryDataset>(1, 20, 50);
  std::vector<StereoSample> v = {ds->load(0), other->load(0)};
  EXPECT_THROW(collate(v), DatasetError);
  v.pop_back();
  const Batch b = collate(v);
  EXPECT_EQ(b.left.size(0), 1);
  // HWC -> CHW.
  EXPECT_EQ(b.left[0][0][2][3].item<float>(), v[0].left.at<cv::Vec3f>(2, 3)[0]);
  EXPECT_EQ(b.left[0][1][2][3].item<float>(), v[0].left.at<cv::Vec3f>(2, 3)[1]);
}
