// GroupNorm (Wu & He 2018): channels split into G groups; per sample and group,
//   y = gamma_c (x - mu_g) / sqrt(var_g + eps) + beta_c   (biased variance over C/G*H*W).
// Same in training and inference (no running statistics).
// x must stay alive and unchanged until backward (xhat is recomputed from it).
// Fast path: Eigen + OpenMP over (n, g); set_use_reference(true) runs the plain loops of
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

  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;
  void collect(const std::string& prefix, std::vector<NamedTensor>& out) override;

  int64_t groups() const { return groups_; }
  int64_t channels() const { return channels_; }
  float eps() const { return eps_; }

  void set_use_reference(bool on) { use_reference_ = on; }
  bool use_reference() const { return use_reference_; }

  Parameter weight;  // gamma (C), init 1
  Parameter bias;    // beta (C), init 0

 private:
  void forward_fast(const Tensor& x);
  void backward_fast(const Tensor& dy);

  int64_t groups_, channels_;
  float eps_;
  bool use_reference_ = false;
  const Tensor* x_ = nullptr;
  Tensor y_, dx_, mean_, inv_std_;  // mean_, inv_std_: (N, G)
  Tensor sum_dy_, sum_dy_xhat_;     // (N, C): per-channel sums of the fast backward
};

}  // namespace cullnet::nn
