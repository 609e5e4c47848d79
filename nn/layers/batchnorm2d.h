// BatchNorm2d over (N, H, W) per channel, PyTorch semantics.
// Training: mu, var (biased) from the batch; y = gamma (x - mu) / sqrt(var + eps) + beta;
//   running = (1 - momentum) running + momentum * batch stat (running_var uses the
//   unbiased batch variance, N*H*W / (N*H*W - 1)). Needs N*H*W > 1.
// Inference: running statistics.
// Backward follows the mode of the forward before it: after a training forward it goes
// through the batch statistics (mu and var depend on x); after an inference forward it
// treats the running statistics as constants (dx = gamma dy / sqrt(running_var + eps)).
// x must stay alive and unchanged until backward (xhat is recomputed from it).
// Fast path: Eigen + OpenMP over channels; set_use_reference(true) runs the plain loops
// of nn/reference/batchnorm2d_ref.h instead (default: fast).
// A fused LeakyReLU (set_fused_leaky_relu) makes the layer y = LeakyReLU(BN(x)) in one
// output pass, and its backward takes dL/dy of that: the activation's derivative (1 where
// y > 0, else the slope) is applied to dy on the fly, so Darknet's training block needs
// no separate activation layer and no pass of its own over the data.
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
  float momentum() const { return momentum_; }

  // slope > 0; a slope of 0 would lose the sign information backward needs from y.
  void set_fused_leaky_relu(float slope);
  void clear_fused_activation() { fused_leaky_ = false; }
  bool fused_leaky_relu() const { return fused_leaky_; }

  void set_use_reference(bool on) { use_reference_ = on; }
  bool use_reference() const { return use_reference_; }

  Parameter weight;     // gamma (C), init 1
  Parameter bias;       // beta (C), init 0
  Tensor running_mean;  // (C), init 0
  Tensor running_var;   // (C), init 1

 private:
  void forward_fast(const Tensor& x);
  void backward_fast(const Tensor& dy);

  int64_t channels_;
  float eps_, momentum_;
  bool use_reference_ = false;
  bool fused_leaky_ = false;
  float slope_ = 0.1f;
  const Tensor* x_ = nullptr;
  bool batch_stats_ = false;  // whether the last forward used batch statistics
  // Statistics the last forward normalised with, (C) each: batch or running ones.
  Tensor mean_, var_, inv_std_;
  Tensor y_, dx_;
  Tensor masked_dy_;  // the reference path's dL/d(BN output) when the activation is fused
};

}  // namespace cullnet::nn
