// GroupNorm (Wu & He 2018): channels split into G groups; per sample and group,
//   y = gamma_c (x - mu_g) / sqrt(var_g + eps) + beta_c   (biased variance over C/G*H*W).
// Same in training and inference (no running statistics).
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

  Parameter weight;  // gamma (C), init 1
  Parameter bias;    // beta (C), init 0

 private:
  int64_t groups_, channels_;
  float eps_;
  const Tensor* x_ = nullptr;
  Tensor y_, dx_, mean_, inv_std_;  // mean_, inv_std_: (N, G)
};

}  // namespace cullnet::nn
