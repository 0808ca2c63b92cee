#include "models/defom_stereo.h"

#include <ATen/autocast_mode.h>
#include <ATen/record_function.h>

#include <cmath>
#include <optional>
#include <set>
#include <stdexcept>

#include "models/kernels/convex_upsample.h"
#include "models/kernels/winograd_conv.h"
#include "models/ops.h"
#include "models/runtime.h"

namespace defom::models {

namespace nn = torch::nn;

namespace {

// A named stage of the forward ("defom::dav2", "defom::lookups", ...) as a LibTorch
// RecordFunction range (RecordScope::USER_SCOPE): defom_bench times them with a callback
// (run/bench.cpp, stage_seconds); with no callback registered a range costs one check.
class StageRange {
 public:
  explicit StageRange(const char* name) {
    range_.emplace(at::RecordScope::USER_SCOPE);
    if (range_->isActive()) {
      range_->before(name, c10::ArrayRef<const c10::IValue>{});
    } else {
      range_.reset();
    }
  }
  void stop() { range_.reset(); }  // ends the range (the destructor does too)

 private:
  std::optional<at::RecordFunction> range_;
};

// CPU autocast to bfloat16 for the scope (model.precision: bf16): convolutions and matrix products
// run in bf16 as the reference's --mixed_precision runs them in fp16 under CUDA autocast.
// `enable` false turns autocast off for the scope (the fp32 correlation).
class AutocastScope {
 public:
  explicit AutocastScope(bool enable)
      : prev_enabled_(at::autocast::is_cpu_enabled()),
        prev_dtype_(at::autocast::get_autocast_cpu_dtype()) {
    at::autocast::set_cpu_enabled(enable);
    if (enable) at::autocast::set_autocast_cpu_dtype(at::kBFloat16);
  }
  ~AutocastScope() {
    at::autocast::set_cpu_enabled(prev_enabled_);
    at::autocast::set_autocast_cpu_dtype(prev_dtype_);
    if (!prev_enabled_) at::autocast::clear_cache();
  }
  AutocastScope(const AutocastScope&) = delete;
  AutocastScope& operator=(const AutocastScope&) = delete;

 private:
  bool prev_enabled_;
  at::ScalarType prev_dtype_;
};

}  // namespace

DEFOMStereoImpl::DEFOMStereoImpl(const ModelConfig& c) : cfg(c) {
  img_mean =
      register_buffer("mean", torch::tensor({0.485f, 0.456f, 0.406f}).view({1, 3, 1, 1}) * 255);
  img_std =
      register_buffer("std", torch::tensor({0.229f, 0.224f, 0.225f}).view({1, 3, 1, 1}) * 255);
  const bool dav2_feat = cfg.use_defom_context || cfg.use_defom_feature;
  int64_t d_dim = 0;
  if (cfg.uses_dav2()) {
    defomencoder = register_module(
        "defomencoder",
        DefomEncoder(cfg.dinov2_encoder, cfg.idepth_scale, cfg.depth_init, dav2_feat));
    d_dim = defomencoder->out_dim();
  }
  fnet = register_module(
      "fnet", BasicEncoder(cfg.use_defom_feature ? d_dim : 0, 256, "instance", cfg.n_downsample));
  context_zqr_convs = register_module("context_zqr_convs", nn::ModuleList());
  for (int i = 0; i < cfg.n_gru_layers; ++i) {
    context_zqr_convs->push_back(
        nn::Conv2d(nn::Conv2dOptions(cfg.hidden_dims[i], cfg.hidden_dims[i] * 3, 3).padding(1)));
  }
  const int64_t corr_planes = cfg.corr_levels * (2 * cfg.corr_radius + 1);
  update_block = register_module(
      "update_block",
      MultiUpdateBlock(corr_planes, cfg.hidden_dims, cfg.n_gru_layers, cfg.n_downsample));
  if (cfg.scale_update) {
    const int64_t scale_planes =
        static_cast<int64_t>(cfg.scale_list.size()) * (2 * cfg.scale_corr_radius + 1);
    scale_update_block = register_module(
        "scale_update_block",
        MultiUpdateBlock(scale_planes, cfg.hidden_dims, cfg.n_gru_layers, cfg.n_downsample));
  }
  cnet = register_module("cnet",
                         MultiBasicEncoder(cfg.use_defom_context ? d_dim : 0, cfg.hidden_dims,
                                           cfg.context_norm, cfg.n_downsample, cfg.drop_path_rate));
  // DINOv2 and depth_head are frozen (the reference trains only the rest).
  if (defomencoder) {
    for (auto& p : defomencoder->depth_anything->pretrained->parameters())
      p.set_requires_grad(false);
    if (defomencoder->depth_anything->depth_head) {
      for (auto& p : defomencoder->depth_anything->depth_head->parameters())
        p.set_requires_grad(false);
    }
  }
}

torch::Tensor DEFOMStereoImpl::upsample_disp(const torch::Tensor& disp,
                                             const torch::Tensor& mask) const {
  return convex_upsample(disp, mask, int64_t{1} << cfg.n_downsample);
}

namespace {
std::string shape_string(at::IntArrayRef s) {
  std::string o = "[";
  for (size_t i = 0; i < s.size(); ++i) o += (i ? ", " : "") + std::to_string(s[i]);
  return o + "]";
}
}  // namespace

int64_t input_size_multiple(int n_downsample) { return int64_t{1} << (n_downsample + 2); }

void DEFOMStereoImpl::check_input(const torch::Tensor& left_in,
                                  const torch::Tensor& right_in) const {
  if (left_in.dim() != 4 || left_in.size(1) != 3 || left_in.sizes() != right_in.sizes()) {
    throw std::invalid_argument(
        "DEFOMStereo: expected two (B, 3, H, W) images of one "
        "size, got " +
        shape_string(left_in.sizes()) + " and " + shape_string(right_in.sizes()));
  }
  const int64_t need = input_size_multiple(cfg.n_downsample);
  if (left_in.size(2) % need != 0 || left_in.size(3) % need != 0) {
    // Otherwise the encoders' maps do not line up and the initial disparity is silently wrong.
    throw std::invalid_argument(
        "DEFOMStereo: input size " + std::to_string(left_in.size(2)) + "x" +
        std::to_string(left_in.size(3)) + " (HxW) is not a multiple of " + std::to_string(need) +
        " in both dimensions, as n_downsample " + std::to_string(cfg.n_downsample) +
        " and the encoders need (1/" + std::to_string(need / 4) + " to 1/" + std::to_string(need) +
        " resolution); pad the images first with InputPadder (divis_by 32, as the reference)");
  }
}

torch::Tensor DEFOMStereoImpl::normalize(const torch::Tensor& image) const {
  const auto fmt =
      channels_last ? torch::MemoryFormat::ChannelsLast : torch::MemoryFormat::Contiguous;
  return ((image - img_mean) / img_std).contiguous(fmt);
}

torch::Tensor DEFOMStereoImpl::relative_depth(const torch::Tensor& left_in,
                                              const torch::Tensor& right_in) {
  if (!defomencoder || !defomencoder->depth_anything->depth_head) {
    throw std::invalid_argument(
        "this model variant has no Depth Anything V2 depth head (model.depth_init: false)");
  }
  check_input(left_in, right_in);
  const int64_t h = left_in.size(2), w = left_in.size(3);
  auto out = defomencoder->forward(normalize(left_in), normalize(right_in),
                                   danv2_io_size(h, w, cfg.n_downsample), nullptr);
  return resize_bilinear_ac(out.idepth, h, w);
}

std::vector<torch::Tensor> DEFOMStereoImpl::forward(const torch::Tensor& left_in,
                                                    const torch::Tensor& right_in, int iters,
                                                    int scale_iters, bool test_mode, Trace* trace) {
  if (scale_iters > 0 && !scale_update_block) {
    // A guard of the library call only: validate() refuses such a config (model.scale_update).
    throw std::invalid_argument(
        "this model has no scale update block (model.scale_update: false); "
        "use scale_iters 0");
  }
  check_input(left_in, right_in);
  const auto fmt =
      channels_last ? torch::MemoryFormat::ChannelsLast : torch::MemoryFormat::Contiguous;
  auto left = normalize(left_in);
  auto right = normalize(right_in);
  const int64_t B = left.size(0), h = left.size(2), w = left.size(3);
  const int64_t f = int64_t{1} << cfg.n_downsample;
  const bool bf16 = cfg.precision == Precision::bf16;
  std::optional<AutocastScope> autocast;
  if (bf16) {
    check_precision_runs(cfg.precision);  // a clear error where oneDNN would fail (runtime.h)
    autocast.emplace(true);
  }
  // model.winograd: the encoders' and update blocks' 3x3 convolutions by F(4x4, 3x3), in
  // an fp32 NCHW model (it takes NCHW input; a channels-last model would reorder every one); in
  // a bf16 model (auto) in training the wide ones where fp32 Winograd beats the bf16 direct
  // kernel (conv3x3).
  const WinogradScope winograd(winograd_applies(cfg, channels_last) || bf16_winograd_applies(cfg));
  // The weights may have changed since the last forward in ways no version counter saw.
  if (winograd_enabled()) clear_winograd_filter_cache();

  DefomEncoderOutput dav2;
  StageRange t_dav2("defom::dav2");
  if (defomencoder) dav2 = defomencoder(left, right, danv2_io_size(h, w, cfg.n_downsample), trace);
  t_dav2.stop();
  StageRange t_enc("defom::encoders");

  auto cnet_out = cnet->forward(left, dav2.context, cfg.n_gru_layers);
  torch::Tensor fmap1, fmap2;
  if (torch::GradMode::is_enabled()) {
    torch::Tensor dfeat;
    if (fnet->convd) dfeat = torch::cat({dav2.left_feat, dav2.right_feat}, 0);
    auto fmaps = fnet(torch::cat({left, right}, 0), dfeat).split(B, 0);
    fmap1 = fmaps[0];
    fmap2 = fmaps[1];
  } else {
    // Without autograd one image at a time: instance norm is per sample, and the full-resolution
    // activations of a batch of two would double the peak memory.
    fmap1 = fnet(left, dav2.left_feat);
    fmap2 = fnet(right, dav2.right_feat);
  }
  if (trace) {
    for (size_t l = 0; l < cnet_out.size(); ++l) {
      (*trace)["cnet.level" + std::to_string(l) + ".out0"] = cnet_out[l][0];
      (*trace)["cnet.level" + std::to_string(l) + ".out1"] = cnet_out[l][1];
    }
    (*trace)["fnet.fmap1"] = fmap1;
    (*trace)["fnet.fmap2"] = fmap2;
  }
  std::vector<torch::Tensor> net;
  std::vector<std::vector<torch::Tensor>> inp;
  for (size_t l = 0; l < cnet_out.size(); ++l) {
    net.push_back(torch::tanh(cnet_out[l][0]));
    // The GRUs' context convolutions run once here, not every iteration (reference); 3x3, so
    // by Winograd where model.winograd applies (128 -> 384 at 1/4 resolution: ~0.17 s of a
    // training step at 256x512 directly).
    auto zqr = conv_forward(*context_zqr_convs[l]->as<nn::Conv2d>(), torch::relu(cnet_out[l][1]));
    // [cz, cr] feed the fused z/r convolution, cq the q convolution: contiguous in the
    // working layout so the per-iteration additions stream.
    // (split, not narrow: see ConvGRUImpl::forward on the layout of narrow's backward)
    const int64_t hd = zqr.size(1) / 3;
    const auto czr_cq = zqr.split_with_sizes({2 * hd, hd}, 1);
    inp.push_back({czr_cq[0].contiguous(fmt), czr_cq[1].contiguous(fmt)});
  }

  t_enc.stop();
  StageRange t_vol("defom::corr_volume");
  std::optional<AutocastScope> fp32_corr;
  if (bf16) fp32_corr.emplace(false);  // the correlation volume and lookups stay fp32 (reference)
  // The motion encoder's convolutions follow the correlation's layout. Its windows are
  // channels-last as they come; an NCHW model takes them NCHW, as the reference's lookup returns
  // them, where NCHW is the faster layout (AVX2: its 64-channel convolutions there run about
  // twice as fast forward + backward) and where those convolutions run Winograd, which takes
  // NCHW (channels-last windows made every iteration reorder the motion features to NCHW and
  // back, forward and backward: 5 % of a 256x512 training process on the AVX-512 host).
  // (A bf16 model's 64-channel convolutions stay bf16 direct: conv3x3_in_bf16_model.)
  const auto& motion_conv = update_block->encoder->convc2->weight;
  const bool motion_winograd =
      !bf16 && conv3x3_takes_winograd(B, motion_conv.size(1), motion_conv.size(0), h / f, w / f);
  const auto corr_fmt = channels_last || (channels_last_is_faster() && !motion_winograd)
                            ? torch::MemoryFormat::ChannelsLast
                            : torch::MemoryFormat::Contiguous;
  CorrBlock1D corr_fn(fmap1, fmap2, cfg.corr_levels, cfg.corr_radius, cfg.scale_list,
                      cfg.scale_corr_radius, corr_fmt);
  fp32_corr.reset();
  // The disparity itself is always fp32 (bf16 has 8 mantissa bits: 0.5 px at 100 px).
  torch::Tensor disp =
      cfg.depth_init ? dav2.init_disp.to(torch::kFloat32)
                     : torch::zeros({B, 1, h / f, w / f}, fmap1.options().dtype(torch::kFloat32));
  t_vol.stop();
  const double max_delta = std::pow(2.0, cfg.corr_levels - 1) * cfg.corr_radius;
  std::vector<torch::Tensor> predictions;
  for (int itr = 0; itr < iters; ++itr) {
    disp = disp.detach();
    const std::string p = trace ? "iter" + std::to_string(itr) + "." : "";
    if (trace) (*trace)[p + "corr_in_disp"] = disp;
    // In test mode only the last iteration is upsampled, so only it needs the mask head.
    const bool want_mask = !test_mode || itr == iters - 1 || trace;
    UpdateOutput upd;
    if (itr < scale_iters) {
      StageRange t_look("defom::lookups");
      auto corr = corr_fn.scale_lookup(disp);
      t_look.stop();
      StageRange t_upd("defom::scale_updates");
      upd = scale_update_block->forward(net, inp, corr, disp, want_mask);
      // Scale update (paper Eq. 5): d <- relu6(exp(0.25 * head)) * d.
      auto scale = torch::relu6(torch::exp(0.25 * upd.head.to(torch::kFloat32)));
      disp = scale * disp;
      if (trace) {
        (*trace)[p + "corr"] = corr;
        (*trace)[p + "scale"] = scale;
      }
    } else {
      StageRange t_look("defom::lookups");
      auto corr = corr_fn.pyramid_lookup(disp);
      t_look.stop();
      StageRange t_upd("defom::delta_updates");
      upd = update_block->forward(net, inp, corr, disp, want_mask);
      // Delta update, limited to the search range to avoid instability (reference).
      auto delta = torch::clamp(upd.head.to(torch::kFloat32), -max_delta, max_delta);
      disp = disp + delta;
      if (trace) {
        (*trace)[p + "corr"] = corr;
        (*trace)[p + "delta"] = delta;
      }
    }
    if (trace) {
      (*trace)[p + "up_mask"] = upd.mask;
      for (size_t l = 0; l < net.size(); ++l) (*trace)[p + "net" + std::to_string(l)] = net[l];
    }
    if (test_mode && itr < iters - 1) continue;
    StageRange t_up("defom::upsampling");
    auto up = upsample_disp(disp, upd.mask.to(torch::kFloat32));
    if (trace) (*trace)["output.pred" + std::to_string(predictions.size())] = up;
    predictions.push_back(up);
  }
  return predictions;
}

void DEFOMStereoImpl::to_channels_last() {
  torch::NoGradGuard ng;
  for (auto& m : modules(/*include_self=*/false)) {
    if (auto* c = m->as<nn::Conv2d>())
      c->weight.set_data(c->weight.contiguous(torch::MemoryFormat::ChannelsLast));
  }
  channels_last = true;
}

void DEFOMStereoImpl::freeze_bn() {
  for (auto& m : modules(/*include_self=*/false)) {
    if (m->as<SyncBatchNorm2d>()) m->eval();
  }
}

void DEFOMStereoImpl::set_batch_norm_group(const std::shared_ptr<BatchNormGroup>& group) {
  for (auto& m : modules(/*include_self=*/false)) {
    if (auto* bn = m->as<SyncBatchNorm2d>()) bn->group = group;
  }
}

std::vector<std::pair<std::string, torch::Tensor>> DEFOMStereoImpl::unique_named_parameters(
    bool trainable_only) const {
  std::vector<std::pair<std::string, torch::Tensor>> out;
  std::set<const void*> seen;
  for (const auto& p : named_parameters(/*recurse=*/true)) {
    if (trainable_only && !p.value().requires_grad()) continue;
    if (seen.insert(p.value().unsafeGetTensorImpl()).second) out.emplace_back(p.key(), p.value());
  }
  return out;
}

std::vector<torch::Tensor> DEFOMStereoImpl::unique_parameters(bool trainable_only) const {
  std::vector<torch::Tensor> out;
  for (auto& [name, p] : unique_named_parameters(trainable_only)) out.push_back(p);
  return out;
}

int64_t DEFOMStereoImpl::count_parameters(bool trainable_only) const {
  int64_t n = 0;
  for (const auto& p : unique_parameters(trainable_only)) n += p.numel();
  return n;
}

}  // namespace defom::models
