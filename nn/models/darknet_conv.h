// DarknetConv: one [convolutional] section of a Darknet cfg file.
//   batch_normalize=1, activation=leaky:  y = LeakyReLU_0.1(BN(W * x))   (conv without bias)
//   batch_normalize=0, activation=linear: y = W * x + b                  (YOLO output convs)
// Padding is Darknet's pad=1, i.e. k / 2, so a stride-s conv maps H to H / s for even H.
// x: (N, Cin, H, W) -> y: (N, Cout, H / s, W / s).
// The BN blocks are nn::ConvBnAct: in inference mode one convolution with BatchNorm folded
// in and the activation fused (see nn/layers/conv_bn_act.h).
// Tensor names (prefix "layers.<cfg index>."): conv.weight, and bn.weight, bn.bias,
// bn.running_mean, bn.running_var, or conv.bias for the linear output convs.
#pragma once

#include <memory>
#include <random>

#include "nn/layer.h"
#include "nn/layers/conv2d.h"
#include "nn/layers/conv_bn_act.h"

namespace cullnet::nn::models {

class DarknetConv : public Layer {
 public:
  // batch_normalize true: conv (no bias) + BatchNorm2d + LeakyReLU(0.1).
  // batch_normalize false: conv with bias, linear activation.
  DarknetConv(int64_t in_channels, int64_t out_channels, int64_t kernel, int64_t stride,
              bool batch_normalize);

  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;
  void collect(const std::string& prefix, std::vector<NamedTensor>& out) override;
  void set_training(bool training) override;
  // true: every part runs its plain reference loops (conv: ConvAlgorithm::Reference);
  // false: the fast paths (conv: the process-wide default algorithm).
  void set_use_reference(bool on);

  // He init for the kernel (fan_in, slope 0.1 when followed by LeakyReLU; gain 1 for the
  // linear output convs); BN gamma 1, beta 0, running mean 0, var 1; output-conv bias 0.
  void init(std::mt19937_64& rng);
  // Call after writing any of this layer's tensors (a loader): drops cached kernel
  // transforms and, in inference mode, folds BatchNorm again.
  void weights_changed();

  bool batch_normalize() const { return block_ != nullptr; }
  Conv2d& conv() { return block_ ? block_->conv : *linear_; }
  const Conv2d& conv() const { return block_ ? block_->conv : *linear_; }
  BatchNorm2d* bn() { return block_ ? &block_->bn : nullptr; }  // null without BN

 private:
  std::unique_ptr<ConvBnAct> block_;  // batch_normalize
  std::unique_ptr<Conv2d> linear_;    // output convs
};

}  // namespace cullnet::nn::models
