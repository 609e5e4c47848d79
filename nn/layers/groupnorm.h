// GroupNorm (Wu & He 2018): channels split into G groups; per sample and group,
//   y = gamma_c (x - mu_g) / sqrt(var_g + eps) + beta_c   (biased variance over C/G*H*W).
// Same in training and inference (no running statistics).
// x must stay alive and unchanged until backward (xhat is recomputed from it).
//
// Fused epilogue (ResNet's norm + ReLU and norm + shortcut + ReLU in one pass over the
// data after the statistics; off by default):
//   set_relu(true):   y = ReLU(GN(x))
//   forward(x, r):    y = GN(x) + r, or ReLU(GN(x) + r) with relu on; r: (N, C, H, W),
//                     read in forward only.
// backward(dy) then masks dy by y > 0 (relu), runs GN's backward on the masked dy, and
// keeps the masked dy as residual_grad() = dL/dr when the last forward had a residual.
//
// Fast path: OpenMP over the groups (n, g) (each group's statistics and output pass on one
// thread, while its values are in cache), or over the rows (n, c) of H*W values when there
// are too few groups for the threads; vectorised with Eigen; row statistics combine into
// group statistics in double. set_use_reference(true) runs the plain loops of
// nn/reference/groupnorm_ref.h instead (default: fast).
#pragma once

#include "nn/layer.h"

namespace cullnet::nn {

class GroupNorm : public Layer {
 public:
  // channels must be divisible by groups (else std::invalid_argument naming both).
  GroupNorm(int64_t groups, int64_t channels, float eps = 1e-5f);
  // The grouping CullNet's paper names: a fixed number of channels per group.
  static GroupNorm with_channels_per_group(int64_t channels_per_group, int64_t channels,
                                           float eps = 1e-5f);

  // x: (N, C, H, W) -> y: (N, C, H, W), y = GN(x) (ReLU'd with relu on).
  const Tensor& forward(const Tensor& x) override;
  // y = GN(x) + r (ReLU'd with relu on); r must have x's shape (else ShapeError).
  const Tensor& forward(const Tensor& x, const Tensor& residual);
  // dL/dx (overwritten); adds dL/dgamma and dL/dbeta into the parameters' grads.
  const Tensor& backward(const Tensor& dy) override;
  // dL/dr of the last backward, (N, C, H, W): dy masked by y > 0 (relu) or dy. Only after
  // a backward that followed forward(x, r) (else std::logic_error).
  const Tensor& residual_grad() const;
  void collect(const std::string& prefix, std::vector<NamedTensor>& out) override;

  int64_t groups() const { return groups_; }
  int64_t channels() const { return channels_; }
  float eps() const { return eps_; }

  void set_relu(bool on) { relu_ = on; }
  bool relu() const { return relu_; }

  void set_use_reference(bool on) { use_reference_ = on; }
  bool use_reference() const { return use_reference_; }

  Parameter weight;  // gamma (C), init 1
  Parameter bias;    // beta (C), init 0

 private:
  const Tensor& forward_impl(const Tensor& x, const Tensor* residual);
  void forward_fast(const Tensor& x, const Tensor* residual);
  void backward_fast(const Tensor& dy);
  std::string name() const;  // "GroupNorm(G, C)", for error messages

  int64_t groups_, channels_;
  float eps_;
  bool relu_ = false;
  bool use_reference_ = false;
  const Tensor* x_ = nullptr;
  bool had_residual_ = false;  // the last forward was forward(x, r)
  bool have_dr_ = false;       // dr_ holds dL/dr of the last backward
  Tensor y_, dx_, dr_;
  Tensor mean_, inv_std_;  // (N, G)
  // Scratch of the fast path: forward: (3, N*C) per-row sums (row split only); backward:
  // (2, N*C) per-row sum g and sum g xhat, (2, N*G) per-group dx coefficients b and d.
  Tensor row_sums_, coef_;
  Tensor g_;  // (N, C, H, W): masked dy of the reference backward
};

}  // namespace cullnet::nn
