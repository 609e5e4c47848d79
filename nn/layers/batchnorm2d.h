// BatchNorm2d over (N, H, W) per channel, PyTorch semantics.
// Training: mu, var (biased) from the batch; y = gamma (x - mu) / sqrt(var + eps) + beta;
//   running = (1 - momentum) running + momentum * batch stat (running_var uses the
//   unbiased batch variance, N*H*W / (N*H*W - 1)).
// Inference: running statistics.
#pragma once

#include "nn/layer.h"

namespace cullnet::nn {

class BatchNorm2d : public Layer {
 public:
  explicit BatchNorm2d(int64_t channels, float eps = 1e-5f, float momentum = 0.1f);

  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;
  void collect(const std::string& prefix, std::vector<NamedTensor>& out) override;

  int64_t channels() const { return channels_; }
  float eps() const { return eps_; }

  Parameter weight;     // gamma (C), init 1
  Parameter bias;       // beta (C), init 0
  Tensor running_mean;  // (C), init 0
  Tensor running_var;   // (C), init 1

 private:
  int64_t channels_;
  float eps_, momentum_;
  Tensor y_, dx_, mean_, inv_std_, xhat_;
};

}  // namespace cullnet::nn
