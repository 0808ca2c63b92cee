#include "run/bench.h"

#include <ATen/record_function.h>
#include <sys/resource.h>
#include <torch/torch.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <iomanip>
#include <map>
#include <optional>
#include <sstream>
#include <string_view>
#include <tuple>

#include "models/defom_stereo.h"
#include "models/fill.h"
#include "models/kernels/winograd_conv.h"
#include "models/runtime.h"
#include "util/clock.h"

namespace defom::run {

namespace {

thread_local double g_flops = 0;

// Stride/padding/dilation arguments may be given as one value for both dimensions.
int64_t dim_of(const c10::IValue& v, size_t i) {
  const auto xs = v.toIntVector();
  return xs.size() == 1 ? xs[0] : xs.at(i);
}

void count_op(const at::RecordFunction& fn) {
  const std::string name = fn.name();
  const auto inputs = fn.inputs();
  if (name == "aten::convolution" && inputs.size() >= 9) {
    const auto in = inputs[0].toTensor().sizes();
    const auto w = inputs[1].toTensor().sizes();
    if (in.size() != 4 || w.size() != 4) return;
    const bool transposed = inputs[6].toBool();
    const int64_t groups = inputs[8].toInt();
    const int64_t kh = w[2], kw = w[3];
    if (transposed) {
      // weight (Cin, Cout/groups, kh, kw): every input pixel scatters into Cout*kh*kw outputs.
      g_flops += 2.0 * in[0] * in[1] * in[2] * in[3] * w[1] * kh * kw;
    } else {
      const int64_t sh = dim_of(inputs[3], 0), sw = dim_of(inputs[3], 1);
      const int64_t ph = dim_of(inputs[4], 0), pw = dim_of(inputs[4], 1);
      const int64_t dh = dim_of(inputs[5], 0), dw = dim_of(inputs[5], 1);
      const int64_t oh = (in[2] + 2 * ph - dh * (kh - 1) - 1) / sh + 1;
      const int64_t ow = (in[3] + 2 * pw - dw * (kw - 1) - 1) / sw + 1;
      g_flops += 2.0 * in[0] * w[0] * oh * ow * (in[1] / groups) * kh * kw;
    }
  } else if (name == "defom::winograd_conv3x3" && inputs.size() >= 2) {
    // Counted as the direct 3x3 convolution it computes (stride 1, padding 1), so that GFLOP/s
    // compare across the two paths.
    const auto in = inputs[0].toTensor().sizes();
    const auto w = inputs[1].toTensor().sizes();
    if (in.size() == 4 && w.size() == 4) g_flops += 2.0 * in[0] * w[0] * in[2] * in[3] * in[1] * 9;
  } else if (name == "defom::channel_product" && inputs.size() >= 2) {  // (K, C) x (N, C, P)
    const auto x = inputs[0].toTensor().sizes();
    const auto w = inputs[1].toTensor().sizes();
    if (x.size() == 3 && w.size() == 2) g_flops += 2.0 * x[0] * x[1] * x[2] * w[0];
  } else if (name == "defom::linear" && inputs.size() >= 2) {  // x (..., K) W^T, W (N, K)
    const auto x = inputs[0].toTensor();
    const auto w = inputs[1].toTensor().sizes();
    if (w.size() == 2) g_flops += 2.0 * x.numel() * w[0];
  } else if (name == "defom::batched_matmul" &&
             inputs.size() >= 2) {  // (I, J, M, K) x (., ., K, N)
    const auto x = inputs[0].toTensor().sizes(), y = inputs[1].toTensor().sizes();
    if (x.size() == 4 && y.size() == 4) g_flops += 2.0 * x[0] * x[1] * x[2] * x[3] * y[3];
  } else if ((name == "aten::mm" || name == "aten::addmm") && inputs.size() >= 2) {
    const size_t a = name == "aten::mm" ? 0 : 1;
    const auto x = inputs[a].toTensor().sizes(), y = inputs[a + 1].toTensor().sizes();
    if (x.size() == 2 && y.size() == 2) g_flops += 2.0 * x[0] * x[1] * y[1];
  } else if ((name == "aten::bmm" || name == "aten::baddbmm") && inputs.size() >= 2) {
    const size_t a = name == "aten::bmm" ? 0 : 1;
    const auto x = inputs[a].toTensor().sizes(), y = inputs[a + 1].toTensor().sizes();
    if (x.size() == 3 && y.size() == 3) g_flops += 2.0 * x[0] * x[1] * x[2] * y[2];
  }
}

// Per-operator profile: time of the outermost ATen call only (nested calls are inside it),
// keyed by operator and its first two input shapes so that each convolution stands apart.
struct OpStat {
  double seconds = 0;
  int64_t calls = 0;
};
thread_local int g_depth = 0;
thread_local std::map<std::string, OpStat>* g_ops = nullptr;

struct OpContext : at::ObserverContext {
  double start = 0;
  std::string key;
};

std::string shape_key(const at::RecordFunction& fn) {
  std::string key = fn.name();
  const auto inputs = fn.inputs();
  for (size_t i = 0, n = 0; i < inputs.size() && n < 2; ++i) {
    if (!inputs[i].isTensor() || !inputs[i].toTensor().defined()) continue;
    const auto& t = inputs[i].toTensor();
    key += n++ ? " " : "  ";
    key += c10::str(t.sizes());
    if (t.dim() == 4 && t.is_contiguous(at::MemoryFormat::ChannelsLast) && !t.is_contiguous())
      key += "cl";
    if (t.scalar_type() != at::kFloat) key += std::string(":") + c10::toString(t.scalar_type());
  }
  return key;
}

bool is_autograd_node(const at::RecordFunction& f) {
  return std::string_view(f.name()).rfind("autograd::engine::evaluate_function", 0) == 0;
}

std::map<std::string, OpStat> profile_ops(const std::function<void()>& fn) {
  std::map<std::string, OpStat> ops;
  g_ops = &ops;
  g_depth = 0;
  auto handle = at::addThreadLocalCallback(
      at::RecordFunctionCallback(
          [](const at::RecordFunction& f) -> std::unique_ptr<at::ObserverContext> {
            // An autograd node's range is transparent: the ATen calls inside it (e.g.
            // aten::convolution_backward with its shapes) are what the profile lists.
            if (is_autograd_node(f)) return nullptr;
            if (g_depth++ > 0) return nullptr;
            auto ctx = std::make_unique<OpContext>();
            ctx->key = shape_key(f);
            ctx->start = util::monotonic_seconds();
            return ctx;
          },
          [](const at::RecordFunction& f, at::ObserverContext* c) {
            if (is_autograd_node(f)) return;
            --g_depth;
            if (!c) return;
            auto* ctx = static_cast<OpContext*>(c);
            auto& s = (*g_ops)[ctx->key];
            s.seconds += util::monotonic_seconds() - ctx->start;
            ++s.calls;
          })
          .needsInputs(true)
          .scopes({at::RecordScope::FUNCTION}));
  fn();
  at::removeCallback(handle);
  g_ops = nullptr;
  return ops;
}

// Wall time of the forward's stages: the "defom::<stage>" RecordFunction ranges of
// models/defom_stereo.cpp (RecordScope::USER_SCOPE), summed per stage over fn's forwards.
struct StageContext : at::ObserverContext {
  double start = 0;
};
thread_local std::map<std::string, double>* g_stages = nullptr;

std::map<std::string, double> stage_seconds(const std::function<void()>& fn) {
  std::map<std::string, double> stages;
  g_stages = &stages;
  auto handle = at::addThreadLocalCallback(
      at::RecordFunctionCallback(
          [](const at::RecordFunction&) -> std::unique_ptr<at::ObserverContext> {
            auto ctx = std::make_unique<StageContext>();
            ctx->start = util::monotonic_seconds();
            return ctx;
          },
          [](const at::RecordFunction& f, at::ObserverContext* c) {
            const std::string name = f.name();
            if (name.rfind("defom::", 0) != 0 || !c) return;
            (*g_stages)[name.substr(7)] +=
                util::monotonic_seconds() - static_cast<StageContext*>(c)->start;
          })
          .scopes({at::RecordScope::USER_SCOPE}));
  fn();
  at::removeCallback(handle);
  g_stages = nullptr;
  return stages;
}

}  // namespace

void print_top_operators(const std::function<void()>& fn, int n, const std::string& what,
                         std::ostream& log) {
  auto ops = profile_ops(fn);
  std::vector<std::pair<std::string, OpStat>> sorted(ops.begin(), ops.end());
  std::sort(sorted.begin(), sorted.end(),
            [](const auto& a, const auto& b) { return a.second.seconds > b.second.seconds; });
  double total = 0;
  for (const auto& [k, s] : sorted) total += s.seconds;
  log << std::fixed << "top operators (outermost ATen calls, " << what << ", "
      << std::setprecision(3) << total << " s in ATen):\n";
  for (size_t i = 0; i < sorted.size() && static_cast<int>(i) < n; ++i) {
    log << "  " << std::setw(8) << std::setprecision(3) << sorted[i].second.seconds << " s "
        << std::setw(6) << sorted[i].second.calls << "x  " << sorted[i].first << "\n";
  }
}

double count_gflop(const std::function<void()>& fn) {
  g_flops = 0;
  auto handle = at::addThreadLocalCallback(
      at::RecordFunctionCallback([](const at::RecordFunction& f)
                                     -> std::unique_ptr<at::ObserverContext> {
        count_op(f);
        return nullptr;
      }).needsInputs(true));
  fn();
  at::removeCallback(handle);
  return g_flops / 1e9;
}

std::vector<std::array<int64_t, 5>> training_step_conv3x3_shapes() {
  // Feature and context encoders (both views), motion encoder, GRUs, DPT head.
  return {{4, 64, 64, 256, 512},  {4, 64, 64, 128, 256}, {4, 96, 96, 128, 256},
          {4, 128, 128, 64, 128}, {2, 64, 64, 64, 128},  {2, 128, 128, 64, 128},
          {2, 384, 128, 64, 128}, {2, 256, 256, 32, 64}, {2, 256, 256, 16, 32},
          {2, 384, 128, 32, 64},  {2, 256, 128, 16, 32}, {2, 48, 48, 128, 256}};
}

std::vector<Conv3x3Timing> run_conv3x3_benchmark(const std::vector<std::array<int64_t, 5>>& shapes,
                                                 int repeats, std::ostream& log) {
  torch::NoGradGuard no_grad_outside;
  log << "3x3 convolutions, forward + backward (dx, dw, db), best of " << repeats << ", "
      << torch::get_num_threads() << " threads; Winograd products on "
      << (models::winograd_products() == models::WinogradProducts::kOneDnn ? "oneDNN sgemm"
                                                                           : "ATen bmm")
      << "; the backward does twice the forward's products, so bwd/fwd 2 is the forward's rate"
      << "\n| N | C | Co | HxW | direct (ms) | of which backward | bwd/fwd | Winograd (ms) | "
         "speed-up | chosen |\n"
      << "|---:|---:|---:|---:|---:|---:|---:|---:|---:|:-:|\n";
  std::vector<Conv3x3Timing> out;
  for (const auto& s : shapes) {
    Conv3x3Timing t{s[0], s[1], s[2], s[3], s[4]};
    torch::manual_seed(3);
    const auto x = torch::randn({t.N, t.C, t.H, t.W});
    const auto w = torch::randn({t.Co, t.C, 3, 3}) / std::sqrt(9.0 * t.C);
    const auto b = torch::randn({t.Co});
    t.chosen = models::winograd_is_faster(x, w);
    // The best forward + backward of the repeats, and that run's backward.
    const auto time = [&](bool winograd) {
      std::pair<double, double> best{1e30, 0};
      for (int r = 0; r <= repeats; ++r) {  // the first is a warm-up
        torch::AutoGradMode grad(true);
        const auto xg = x.clone().requires_grad_();
        const auto wg = w.clone().requires_grad_();
        const auto bg = b.clone().requires_grad_();
        const double t0 = util::monotonic_seconds();
        const auto y =
            winograd ? models::conv3x3_winograd(xg, wg, bg) : torch::conv2d(xg, wg, bg, 1, 1);
        const auto gy = torch::ones_like(y);
        const double t1 = util::monotonic_seconds();
        y.backward(gy);
        const double t2 = util::monotonic_seconds();
        if (r > 0 && t2 - t0 < best.first) best = {t2 - t0, t2 - t1};
      }
      return best;
    };
    std::tie(t.direct_s, t.direct_backward_s) = time(false);
    t.winograd_s = time(true).first;
    log << std::fixed << "| " << t.N << " | " << t.C << " | " << t.Co << " | " << t.H << "x" << t.W
        << " | " << std::setprecision(1) << 1e3 * t.direct_s << " | " << 1e3 * t.direct_backward_s
        << " | " << std::setprecision(2) << t.direct_backward_s / (t.direct_s - t.direct_backward_s)
        << " | " << std::setprecision(1) << 1e3 * t.winograd_s << " | " << std::setprecision(2)
        << t.direct_s / t.winograd_s << "x | " << (t.chosen ? "Winograd" : "direct") << " |\n"
        << std::flush;
    out.push_back(t);
  }
  return out;
}

std::pair<double, double> conv_peak_gflops() {
  torch::InferenceMode guard;
  auto conv = torch::nn::Conv2d(torch::nn::Conv2dOptions(384, 128, 3).padding(1));
  auto x = torch::randn({1, 384, 136, 240});
  const double gflop = 2.0 * 384 * 128 * 9 * 136 * 240 / 1e9;
  auto time = [&](const torch::Tensor& in) {
    conv(in);
    const double t0 = util::monotonic_seconds();
    const int reps = 5;
    for (int i = 0; i < reps; ++i) conv(in);
    return gflop * reps / (util::monotonic_seconds() - t0);
  };
  const double nchw = time(x);
  conv->weight.set_data(conv->weight.contiguous(torch::MemoryFormat::ChannelsLast));
  const double cl = time(x.contiguous(torch::MemoryFormat::ChannelsLast));
  return {nchw, cl};
}

double peak_rss_gib() {
  struct rusage ru {};
  getrusage(RUSAGE_SELF, &ru);
  return static_cast<double>(ru.ru_maxrss) / (1024.0 * 1024.0);
}

void VersusDirect::add(double variant_s, double direct_s) {
  const double r = direct_s / variant_s;
  ratio_min = pairs == 0 ? r : std::min(ratio_min, r);
  ratio_max = pairs == 0 ? r : std::max(ratio_max, r);
  variant_total += variant_s;
  direct_total += direct_s;
  ++pairs;
}

std::string VersusDirect::report(const std::string& what, const std::string& unit) const {
  std::ostringstream o;
  o << std::fixed << what << " of this run: " << std::setprecision(3) << direct_mean() << " s per "
    << unit << " (mean of " << pairs << "); speed-up " << std::setprecision(2)
    << direct_total / variant_total << "x (per pair " << ratio_min << "-" << ratio_max << "x)";
  return o.str();
}

namespace {

// A test-mode model with deterministic weights in `channels_last` or NCHW.
models::DEFOMStereo bench_model(const ModelConfig& cfg, bool channels_last) {
  models::DEFOMStereo model(cfg);
  models::fill_deterministic(*model);
  model->eval();
  if (channels_last) model->to_channels_last();
  return model;
}

std::string layout_name(bool channels_last) { return channels_last ? "channels-last" : "NCHW"; }

}  // namespace

std::vector<BenchResult> run_benchmark(const ModelConfig& cfg, const BenchOptions& opts,
                                       std::ostream& log) {
  auto model = bench_model(cfg, opts.channels_last);
  // --vs-direct: the direct fp32 model in the layout the Predictor would give it here.
  ModelConfig direct_cfg = cfg;
  direct_cfg.precision = Precision::fp32;
  direct_cfg.winograd = WinogradMode::off;
  const bool direct_cl = models::use_channels_last(MemoryFormat::automatic, direct_cfg);
  const bool is_direct = cfg.precision == Precision::fp32 &&
                         !models::winograd_applies(cfg, opts.channels_last) &&
                         opts.channels_last == direct_cl;
  const bool compare = opts.vs_direct && !is_direct;
  std::optional<models::DEFOMStereo> direct;
  if (compare) direct = bench_model(direct_cfg, direct_cl);
  const std::string direct_name = "direct fp32 forward (" + layout_name(direct_cl) + ")";
  log << std::fixed;
  log << "model: " << cfg.dinov2_encoder << ", " << std::setprecision(2)
      << model->count_parameters(true) / 1e6 << "M trainable parameters; " << opts.iters
      << " iterations (" << opts.scale_iters << " scale updates); " << torch::get_num_threads()
      << " threads; " << layout_name(opts.channels_last) << ", " << to_string(cfg.precision)
      << models::winograd_note(cfg, opts.channels_last)
      << (compare ? "; alternating with the " + direct_name : "") << "\n";
  std::vector<BenchResult> results;
  for (auto [h, w] : opts.sizes) {
    torch::InferenceMode guard;
    auto left = torch::rand({opts.batch, 3, h, w}) * 255;
    auto right = torch::rand({opts.batch, 3, h, w}) * 255;
    const auto forward = [&](models::DEFOMStereo& m) {
      m->forward(left, right, opts.iters, opts.scale_iters, /*test_mode=*/true);
    };
    const auto timed = [&](models::DEFOMStereo& m) {
      const double t0 = util::monotonic_seconds();
      forward(m);
      return util::monotonic_seconds() - t0;
    };
    const auto run = [&] { forward(model); };
    BenchResult r;
    r.height = h;
    r.width = w;
    r.gflop = count_gflop(run);  // also the first warm-up
    if (compare) forward(*direct);
    for (int i = 1; i < opts.warmup; ++i) {
      run();
      if (compare) forward(*direct);
    }
    std::map<std::string, double> stages;
    VersusDirect versus;
    double total = 0;
    for (int i = 0; i < opts.repeats; ++i) {
      double t = 0;
      for (const auto& [s, st] : stage_seconds([&] { t = timed(model); })) stages[s] += st;
      total += t;
      if (compare) versus.add(t, timed(*direct));
    }
    r.seconds = total / opts.repeats;
    if (compare) r.direct_seconds = versus.direct_mean();
    if (opts.top_ops > 0) print_top_operators(run, opts.top_ops, "one profiled forward", log);
    for (const char* s : models::kForwardStages) r.stages.emplace_back(s, stages[s] / opts.repeats);
    log << h << "x" << w << " (batch " << opts.batch << "): " << std::setprecision(3) << r.seconds
        << " s per forward, " << std::setprecision(1) << r.gflop << " GFLOP, "
        << r.gflop / r.seconds << " GFLOP/s\n";
    for (const auto& [s, t] : r.stages) {
      log << "  " << std::left << std::setw(14) << s << std::right << std::setprecision(3)
          << std::setw(9) << t << " s  " << std::setprecision(1) << std::setw(5)
          << 100.0 * t / r.seconds << " %\n";
    }
    if (compare) {
      log << versus.report(direct_name, "forward") << "\n";
    } else if (opts.vs_direct) {
      log << "--vs-direct: this forward is the " << direct_name << " one (speed-up 1.00x)\n";
    }
    results.push_back(r);
  }
  if (opts.measure_peak) {
    auto [nchw, cl] = conv_peak_gflops();
    log << "practical peak, 3x3 conv 384->128 at 136x240: " << std::setprecision(0) << nchw
        << " GFLOP/s NCHW, " << cl << " GFLOP/s channels-last\n";
  }
  log << "peak RSS: " << std::setprecision(2) << peak_rss_gib() << " GiB\n";
  return results;
}

}  // namespace defom::run
