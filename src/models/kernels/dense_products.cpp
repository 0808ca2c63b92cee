#include "models/kernels/dense_products.h"

#include <ATen/Parallel.h>
#include <ATen/autocast_mode.h>
#include <ATen/record_function.h>

#include "models/cpu_features.h"
#include "models/kernels/onednn_gemm.h"

namespace defom::models {

bool dense_products_on_onednn(std::initializer_list<torch::Tensor> tensors) {
  if (!have_onednn_sgemm() || kernel_choice() == KernelChoice::kAten ||
      at::autocast::is_cpu_enabled())
    return false;
  const bool grad = torch::GradMode::is_enabled();
  for (const auto& t : tensors) {
    if (!t.defined()) continue;
    if (!t.device().is_cpu() || t.scalar_type() != torch::kFloat32) return false;
    if (grad && t.requires_grad()) return false;
  }
  return true;
}

torch::Tensor linear_forward(torch::nn::LinearImpl& m, const torch::Tensor& x) {
  const auto& w = m.weight;
  const auto& b = m.bias;
  if (!dense_products_on_onednn({x, w, b}) || x.dim() < 1 || x.numel() == 0) return m.forward(x);
  // A profiler range with the shapes (defom_bench --ops lists it, and counts its FLOPs).
  RECORD_FUNCTION("defom::linear", std::vector<c10::IValue>({x, w}));
  const auto xc = x.contiguous();
  const auto wc = w.contiguous();
  const int64_t K = x.size(-1), N = w.size(0), M = x.numel() / K;
  TORCH_CHECK(w.size(1) == K, "linear_forward: input ", x.sizes(), " against weight ", w.sizes());
  auto sizes = x.sizes().vec();
  sizes.back() = N;
  auto y = torch::empty(sizes, x.options());
  float beta = 0.f;
  if (b.defined()) {  // C = b, then C = x W^T + C: addmm's order
    y.view({M, N}).copy_(b.expand({M, N}));
    beta = 1.f;
  }
  onednn_sgemm('N', 'T', M, N, K, 1.f, xc.data_ptr<float>(), K, wc.data_ptr<float>(), K, beta,
               y.data_ptr<float>(), N);
  return y;
}

namespace {
// A matrix operand of sgemm: its op and leading dimension, from the unit stride of one of its
// last two dimensions (a contiguous copy otherwise).
struct Operand {
  torch::Tensor t;
  char op;
  int64_t ld;
};
Operand operand(const torch::Tensor& x) {
  if (x.stride(3) == 1 && x.stride(2) >= x.size(3)) return {x, 'N', x.stride(2)};
  if (x.stride(2) == 1 && x.stride(3) >= x.size(2)) return {x, 'T', x.stride(3)};
  const auto c = x.contiguous();
  return {c, 'N', c.stride(2)};
}
}  // namespace

void batched_matmul_out(const torch::Tensor& out, const torch::Tensor& a, const torch::Tensor& b) {
  TORCH_CHECK(a.dim() == 4 && b.dim() == 4 && out.dim() == 4 && a.size(0) == b.size(0) &&
                  a.size(1) == b.size(1) && a.size(3) == b.size(2) &&
                  out.sizes() == torch::IntArrayRef({a.size(0), a.size(1), a.size(2), b.size(3)}),
              "batched_matmul_out: ", a.sizes(), " x ", b.sizes(), " into ", out.sizes());
  if (!dense_products_on_onednn({a, b, out}) || out.stride(3) != 1 || out.numel() == 0 ||
      a.size(3) == 0) {
    if (out.is_contiguous()) {
      torch::matmul_out(const_cast<torch::Tensor&>(out), a, b);
    } else {
      out.copy_(torch::matmul(a, b));
    }
    return;
  }
  RECORD_FUNCTION("defom::batched_matmul", std::vector<c10::IValue>({a, b}));
  const auto A = operand(a), B = operand(b);
  const int64_t I = a.size(0), J = a.size(1), M = a.size(2), K = a.size(3), N = b.size(3);
  const float* pa = A.t.data_ptr<float>();
  const float* pb = B.t.data_ptr<float>();
  float* pc = out.data_ptr<float>();
  at::parallel_for(0, I * J, 1, [&](int64_t begin, int64_t end) {
    for (int64_t ij = begin; ij < end; ++ij) {
      const int64_t i = ij / J, j = ij % J;
      onednn_sgemm(A.op, B.op, M, N, K, 1.f, pa + i * A.t.stride(0) + j * A.t.stride(1), A.ld,
                   pb + i * B.t.stride(0) + j * B.t.stride(1), B.ld, 0.f,
                   pc + i * out.stride(0) + j * out.stride(1), out.stride(2));
    }
  });
}

}  // namespace defom::models
