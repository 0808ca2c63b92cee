// SyncBatchNorm (src/models/sync_batchnorm.h) over two ranks joined by Gloo in one process:
// the statistics, gradients and running statistics of the global batch, ranks with different
// batch sizes, plain BatchNorm2d without a group, and the BatchNorm-training golden step.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>
#include <iostream>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "golden.h"
#include "models/defom_stereo.h"
#include "models/fill.h"
#include "models/sync_batchnorm.h"
#include "test_util.h"
#include "train/distributed.h"
#include "train/distributed_test_util.h"
#include "train/schedule.h"
#include "train/step.h"

using namespace defom;
using defom::testing::run_two_ranks;

TEST(SyncBatchNorm, TwoRanksWithUnequalBatchesEqualOneBatchNormOverAll) {
  // torch.nn.SyncBatchNorm's contract: ranks holding 1 and 2 samples of a batch of 3 normalise,
  // back-propagate and update running statistics as one BatchNorm2d over the 3 samples.
  torch::manual_seed(3);
  const auto x = torch::randn({3, 4, 5, 6}) * 2 + 0.7;
  const auto gy = torch::randn({3, 4, 5, 6});  // dLoss/dy of a loss summed over the samples
  const auto w = 1 + 0.3 * torch::randn({4}), b = 0.2 * torch::randn({4});
  torch::nn::BatchNorm2d ref(4);
  {
    torch::NoGradGuard ng;
    ref->weight.copy_(w);
    ref->bias.copy_(b);
  }
  auto xr = x.clone().requires_grad_();
  const auto yr = ref->forward(xr);
  (yr * gy).sum().backward();

  const int64_t split[3] = {0, 1, 3};
  std::vector<torch::Tensor> y(2), gx(2), gw(2), gb(2), rm(2), rv(2), nb(2);
  const auto errors = run_two_ranks([&](int rank, train::Distributed& d) {
    models::SyncBatchNorm2d bn(4);
    {
      torch::NoGradGuard ng;
      bn->weight.copy_(w);
      bn->bias.copy_(b);
    }
    bn->group = d.batch_norm_group();
    auto xi = x.slice(0, split[rank], split[rank + 1]).clone().requires_grad_();
    y[rank] = bn->forward(xi);
    (y[rank] * gy.slice(0, split[rank], split[rank + 1])).sum().backward();
    gx[rank] = xi.grad();
    gw[rank] = bn->weight.grad();
    gb[rank] = bn->bias.grad();
    rm[rank] = bn->running_mean.clone();
    rv[rank] = bn->running_var.clone();
    nb[rank] = bn->num_batches_tracked.clone();
  });
  ASSERT_EQ(errors[0], "");
  ASSERT_EQ(errors[1], "");
  using defom::testing::rel_error;
  const double ey = rel_error(torch::cat({y[0], y[1]}), yr);
  const double egx = rel_error(torch::cat({gx[0], gx[1]}), xr.grad());
  // Weight and bias get each rank's terms; DDP's averaging of a summed loss makes them whole.
  const double egw = rel_error(gw[0] + gw[1], ref->weight.grad());
  const double egb = rel_error(gb[0] + gb[1], ref->bias.grad());
  std::cerr << "output " << ey << ", input grad " << egx << ", weight grad " << egw
            << ", bias grad " << egb << "\n";
  // Measured ~1e-7 (float32 rounding); a missing all-reduce anywhere gives O(1) differences.
  EXPECT_LT(ey, 2e-6);
  EXPECT_LT(egx, 2e-6);
  EXPECT_LT(egw, 2e-6);
  EXPECT_LT(egb, 2e-6);
  for (int r = 0; r < 2; ++r) {
    // Running statistics from the global mean and unbiased global variance, on every rank.
    EXPECT_LT(rel_error(rm[r], ref->running_mean), 1e-6) << "rank " << r;
    EXPECT_LT(rel_error(rv[r], ref->running_var), 1e-6) << "rank " << r;
    EXPECT_EQ(nb[r].item<int64_t>(), 1);
  }
}

TEST(SyncBatchNorm, WithoutAGroupOrInEvalModeItIsBatchNorm2d) {
  torch::manual_seed(4);
  const auto x = torch::randn({2, 3, 4, 5});
  torch::nn::BatchNorm2d ref(3);
  models::SyncBatchNorm2d bn(3);
  EXPECT_TRUE(torch::equal(bn->forward(x), ref->forward(x)));
  EXPECT_TRUE(torch::equal(bn->running_var, ref->running_var));
  bn->eval();
  ref->eval();
  EXPECT_TRUE(torch::equal(bn->forward(x), ref->forward(x)));
  // The state-dict keys are BatchNorm2d's.
  std::vector<std::string> a, b;
  for (const auto& p : bn->named_parameters()) a.push_back(p.key());
  for (const auto& p : bn->named_buffers()) a.push_back(p.key());
  for (const auto& p : ref->named_parameters()) b.push_back(p.key());
  for (const auto& p : ref->named_buffers()) b.push_back(p.key());
  EXPECT_EQ(a, b);
}

namespace {

// SyncBatchNorm's computation over this process alone: a group that reports two ranks, so that
// the layers take the synchronised path, and whose sum over the ranks is the identity.
class SyncPathOverOneProcess : public models::BatchNormGroup {
 public:
  int world_size() const override { return 2; }
  void all_reduce_sum(torch::Tensor&) override {}
};

// The BatchNorm-training golden step's setting (../shared/golden/train_step_vits_bn).
struct GoldenBnStep {
  nlohmann::ordered_json j = defom::testing::golden_json("train_step_vits_bn.json");
  std::map<std::string, torch::Tensor> g = defom::testing::golden_tensors("train_step_vits_bn.pt");
  ModelConfig cfg = defom::testing::golden_model_config(j);  // drop path 0
  train::OneCycleSchedule sched{j.at("optimizer").at("max_lr").get<double>(),
                                j.at("schedule").at("total_steps").get<int64_t>(),
                                j.at("schedule").at("pct_start").get<double>()};

  struct Result {
    double loss = 0, grad_norm = 0;
    std::map<std::string, torch::Tensor> grads, state;
  };
  // One step from the FILL.md weights on samples [lo, hi) of the batch, with `group` as the
  // BatchNorm group (null: none) and `hook` between backward and clipping.
  Result step(const torch::Tensor& left, const torch::Tensor& valid, int64_t lo, int64_t hi,
              const std::shared_ptr<models::BatchNormGroup>& group,
              const train::GradientHook& hook = {}) const {
    models::DEFOMStereo model(cfg);
    models::fill_deterministic(*model);
    model->train();
    if (group) model->set_batch_norm_group(group);
    auto opt = train::make_adamw(model, j.at("optimizer").at("max_lr"),
                                 j.at("optimizer").at("weight_decay"));
    auto st =
        train::train_step(model, *opt, left.slice(0, lo, hi), g.at("input.right").slice(0, lo, hi),
                          g.at("gt").slice(0, lo, hi), valid.slice(0, lo, hi), j.at("iters"),
                          j.at("scale_iters"), sched.lr(0), j.at("clip_grad_norm"), hook);
    Result r;
    r.loss = st.loss;
    r.grad_norm = st.grad_norm;
    for (const auto& p : model->named_parameters()) {
      if (p.value().grad().defined()) r.grads[p.key()] = p.value().grad().clone();
      r.state[p.key()] = p.value().detach().clone();
    }
    for (const auto& b : model->named_buffers()) r.state[b.key()] = b.value().clone();
    return r;
  }
};

// The largest rel_error over the gradients of `a` against `b`, and its key.
std::pair<double, std::string> worst_gradient(const GoldenBnStep::Result& a,
                                              const GoldenBnStep::Result& b) {
  std::pair<double, std::string> worst{0.0, ""};
  for (const auto& [k, gb] : b.grads) {
    EXPECT_TRUE(a.grads.count(k)) << k;
    if (!a.grads.count(k)) continue;
    const double e = defom::testing::rel_error(a.grads.at(k), gb);
    if (e > worst.first) worst = {e, k};
  }
  return worst;
}

}  // namespace

// Over a group of one process SyncBatchNorm is ATen's batch norm, as torch.nn.SyncBatchNorm is
// F.batch_norm without a second rank: in the full model, one BatchNorm-training step with a
// group of one gives every gradient and weight of the step without a group, to the bit.
//
// What is left between the synchronised path (two or more ranks) and ATen's is rounding, which
// the full model amplifies as it amplifies any: layer by layer the two agree to ~2e-7 (the
// first test above), yet the step's gradients differ by 3.6e-2 of their largest element
// (cnet.layer3.1.conv1.weight), and moving every input pixel of ATen's own step by one ulp moves
// them by 2.2e-2 (cnet.layer1.0.conv1.weight; AVX-512 host). Both come from the few activations
// that sit a rounding error from a ReLU kink (one output of cnet.layer3.1.norm1 is 5e-7 from
// it), so the two-rank bounds here and in test_distributed.cpp are set from that sensitivity.
// Bound: the synchronised path's difference within 4x the one-ulp one (measured 1.6x), which
// itself must show (> 1e-3); a broken synchronised path (a missing term) is off by O(1).
TEST(SyncBatchNorm, FullModelOverOneProcessIsATenAndTheSynchronisedPathDiffersByRounding) {
  DEFOM_REQUIRE_GOLDEN();
  const GoldenBnStep s;
  const auto& left = s.g.at("input.left");
  const auto& valid = s.g.at("valid");
  const auto aten = s.step(left, valid, 0, 2, nullptr);
  const auto one = s.step(left, valid, 0, 2, std::make_shared<models::LocalBatchNormGroup>());
  EXPECT_EQ(one.loss, aten.loss);
  EXPECT_EQ(one.grad_norm, aten.grad_norm);
  const auto [one_err, one_key] = worst_gradient(one, aten);
  EXPECT_EQ(one_err, 0.0) << one_key;
  for (const auto& [k, v] : aten.state) EXPECT_TRUE(torch::equal(one.state.at(k), v)) << k;

  const auto sync = s.step(left, valid, 0, 2, std::make_shared<SyncPathOverOneProcess>());
  const auto nudged_left = torch::nextafter(left, torch::full_like(left, INFINITY));
  const auto nudged = s.step(nudged_left, valid, 0, 2, nullptr);
  const auto [sync_err, sync_key] = worst_gradient(sync, aten);
  const auto [ulp_err, ulp_key] = worst_gradient(nudged, aten);
  std::cout << "synchronised path vs ATen: " << sync_err << " (" << sync_key
            << "); one ulp of input vs ATen: " << ulp_err << " (" << ulp_key << ")\n";
  // The losses are sums over the batch: 1.3e-6 apart for the nudged input.
  EXPECT_NEAR(sync.loss, aten.loss, 1e-5 * aten.loss);
  EXPECT_NEAR(nudged.loss, aten.loss, 1e-5 * aten.loss);
  EXPECT_GT(ulp_err, 1e-3) << "the step no longer amplifies rounding: tighten the bounds";
  EXPECT_LT(sync_err, 4 * ulp_err) << sync_key;
}

TEST(SyncBatchNorm, TwoRanksTrainTheGoldenStepAsOneProcessWithBothSamples) {
  // The BatchNorm-training golden step (../shared/golden/train_step_vits_bn): two
  // ranks with one sample each (SyncBatchNorm + gradient averaging) against one process with the
  // batch of two. The golden valid masks hold different pixel counts per sample, which makes
  // DDP's mean of per-rank losses differ from the global mean (in the reference too); the
  // comparison uses a dense mask so both ranks average over as many pixels.
  DEFOM_REQUIRE_GOLDEN();
  auto j = defom::testing::golden_json("train_step_vits_bn.json");
  auto g = defom::testing::golden_tensors("train_step_vits_bn.pt");
  const ModelConfig cfg = defom::testing::golden_model_config(j);  // drop path 0
  const int iters = j.at("iters"), scale_iters = j.at("scale_iters");
  const double max_lr = j.at("optimizer").at("max_lr"), wd = j.at("optimizer").at("weight_decay");
  train::OneCycleSchedule sched(max_lr, j.at("schedule").at("total_steps"),
                                j.at("schedule").at("pct_start"));
  const auto valid = torch::ones_like(g["valid"]);
  // One step: from the second step on, AdamW has turned gradient elements that are ~0 (among
  // them every conv bias before a BatchNorm, whose true gradient is 0) into lr-sized steps of
  // either sign, and gradients of convolutions behind a normalisation then differ by up to 2e-3
  // between two single-process runs with 1 and 2 threads: no longer a test of SyncBatchNorm.
  const int kSteps = 1;
  struct Result {
    std::vector<double> loss, grad_norm;
    std::map<std::string, torch::Tensor> grads, state;
  };
  // One process's run on samples [lo, hi) of the batch; `d` null for the single process, which
  // runs the synchronised computation over itself (SyncPathOverOneProcess), so that what is
  // compared is the split of the batch, not the rounding of ATen's kernels against ours
  // (ItsRoundingMovesTheFullModelAsOneUlpOfInputDoes).
  const auto left = g["input.left"];
  const auto nudged_left = torch::nextafter(left, torch::full_like(left, INFINITY));
  auto train = [&](int64_t lo, int64_t hi, train::Distributed* d, bool nudge = false) {
    Result r;
    models::DEFOMStereo model(cfg);
    models::fill_deterministic(*model);
    model->train();
    if (d)
      model->set_batch_norm_group(d->batch_norm_group());
    else
      model->set_batch_norm_group(std::make_shared<SyncPathOverOneProcess>());
    auto opt = train::make_adamw(model, max_lr, wd);
    train::GradientHook hook;
    if (d) hook = [d](const std::vector<torch::Tensor>& ps) { d->average_gradients(ps); };
    for (int step = 0; step < kSteps; ++step) {
      auto st = train::train_step(model, *opt, (nudge ? nudged_left : left).slice(0, lo, hi),
                                  g["input.right"].slice(0, lo, hi), g["gt"].slice(0, lo, hi),
                                  valid.slice(0, lo, hi), iters, scale_iters, sched.lr(step),
                                  j.at("clip_grad_norm"), hook);
      r.loss.push_back(d ? d->average({st.loss})[0] : st.loss);
      r.grad_norm.push_back(st.grad_norm);
    }
    for (const auto& p : model->named_parameters())
      if (p.value().grad().defined()) r.grads[p.key()] = p.value().grad().clone();
    for (const auto& p : model->named_parameters()) r.state[p.key()] = p.value().detach().clone();
    for (const auto& b : model->named_buffers()) r.state[b.key()] = b.value().clone();
    return r;
  };
  const Result single = train(0, 2, nullptr);
  const Result nudged = train(0, 2, nullptr, /*nudge=*/true);
  std::vector<Result> ranks(2);
  const auto errors = run_two_ranks(
      [&](int rank, train::Distributed& d) { ranks[rank] = train(rank, rank + 1, &d); });
  ASSERT_EQ(errors[0], "");
  ASSERT_EQ(errors[1], "");
  // The weights before training (the FILL.md rule), for the update's size.
  models::DEFOMStereo init(cfg);
  models::fill_deterministic(*init);
  std::map<std::string, torch::Tensor> before;
  for (const auto& p : init->named_parameters()) before[p.key()] = p.value();
  // How far `o` is from the single process: the gradient norm before clipping (relative), the
  // worst clipped gradient (relative to its largest element), the worst running statistic, and
  // the weights' difference relative to the update.
  struct Deviation {
    double grad_norm = 0, grad = 0, stat = 0, weights = 0;
    std::string grad_key, stat_key;
  };
  auto deviation = [&](const Result& o) {
    Deviation d;
    for (int step = 0; step < kSteps; ++step) {
      d.grad_norm = std::max(d.grad_norm, std::abs(o.grad_norm[step] - single.grad_norm[step]) /
                                              single.grad_norm[step]);
    }
    for (const auto& [k, gs] : single.grads) {
      EXPECT_TRUE(o.grads.count(k)) << k;
      if (!o.grads.count(k)) continue;
      const double e = defom::testing::rel_error(o.grads.at(k), gs);
      if (e > d.grad) d.grad = e, d.grad_key = k;
    }
    double diff2 = 0, update2 = 0;
    for (const auto& [k, v] : single.state) {
      const auto& w = o.state.at(k);
      if (!v.is_floating_point()) {
        EXPECT_TRUE(torch::equal(w, v)) << k;  // num_batches_tracked
        continue;
      }
      if (before.count(k)) {
        const auto u = (v - before.at(k)).to(torch::kFloat64);
        diff2 += (w - v).to(torch::kFloat64).pow(2).sum().item<double>();
        update2 += u.pow(2).sum().item<double>();
      } else if (k.find("running_") != std::string::npos) {
        const double e = defom::testing::rel_error(w, v);
        if (e > d.stat) d.stat = e, d.stat_key = k;
      }
    }
    EXPECT_GT(update2, 0.0);
    d.weights = std::sqrt(diff2 / update2);
    return d;
  };
  auto print = [](const std::string& what, const Deviation& d) {
    std::printf(
        "%s: gradient norm %.3g, clipped gradients %.3g (%s), running statistics %.3g "
        "(%s), weights |difference| / |update| %.3g\n",
        what.c_str(), d.grad_norm, d.grad, d.grad_key.c_str(), d.stat, d.stat_key.c_str(),
        d.weights);
  };
  // The floor: the single process again with its left image one ulp up. The BatchNorm-training
  // step amplifies rounding (ItsRoundingMovesTheFullModelAsOneUlpOfInputDoes), and by how much
  // depends on the CPU's kernels: measured on an AVX-512 host, ranks against the single process
  // and the nudged run against it agree to the same order (gradient norm 1e-6 to 7e-6, clipped
  // gradients ~5e-2, weights ~1e-2 of the update), and with oneDNN and ATen held to AVX2 kernels
  // both grow together (1.5e-5, 8e-2, 2e-2), past any fixed bound sized on one kind. So the
  // batch split is bounded by four times this run's own floor (as SyncPathOverOneProcess's test
  // bounds its path), on both kinds alike, never below the fixed bounds measured before on an
  // AVX-512 host (3e-6, 5e-2, 1.5e-2). Skipping the gradients' all-reduce moves the gradient
  // norm by 1e-3 to 1e-2 and the clipped gradients by O(1); the losses and the running
  // statistics are sums that do not amplify and keep fixed bounds.
  const Deviation floor = deviation(nudged);
  print("one ulp of input", floor);
  for (int r = 0; r < 2; ++r) {
    for (int step = 0; step < kSteps; ++step) {
      // Measured: <= 5e-7 relative (the order of float sums).
      EXPECT_NEAR(ranks[r].loss[step], single.loss[step], 3e-6 * single.loss[step])
          << "rank " << r << " step " << step;
    }
    const Deviation d = deviation(ranks[r]);
    print("rank " + std::to_string(r), d);
    EXPECT_LT(d.grad_norm, std::max(4 * floor.grad_norm, 3e-6)) << "rank " << r;
    EXPECT_LT(d.grad, std::max(4 * floor.grad, 5e-2)) << d.grad_key;
    EXPECT_LT(d.weights, std::max(4 * floor.weights, 1.5e-2));
    // Measured 1.6e-7 (4.6e-7 with the taps product, 5.4e-7 AVX2-held).
    EXPECT_LT(d.stat, 1e-6) << d.stat_key;
  }
}
