// ConvBnAct: Darknet's convolutional block, Conv2d (no bias) -> BatchNorm2d ->
// LeakyReLU(0.1) (or no activation).
//   x: (N, Cin, H, W) -> y: (N, Cout, Ho, Wo)
//
// Training mode runs the conv and then BatchNorm (batch statistics) with the LeakyReLU
// fused into BatchNorm's output pass and backward (BatchNorm2d::set_fused_leaky_relu);
// set_fused_norm(false) runs the three layers in sequence instead (the plain path the
// tests compare against; the default is the switch CULLNET_FUSED_NORM, nn/switches.h).
// Backward goes back through them. Inference mode runs ONE fused convolution: BatchNorm
// folded into the conv's weights and bias,
// clang-format off
//   W'(co) = W(co) gamma(co) / sqrt(var(co) + eps),
//   b'(co) = beta(co) - mean(co) gamma(co) / sqrt(var(co) + eps)
// clang-format on
// (running statistics), with the activation applied in the conv's output pass.
//
// Folding rule: prepare_inference() folds; set_training(false) calls it. Whoever changes
// conv.weight, bn.weight/bias or the running statistics while the block is in inference
// mode (a loader) calls prepare_inference() again; a forward that finds sampled
// parameters changed since the last fold throws std::logic_error. backward() is for
// training mode only.
#pragma once

#include "nn/layers/activation.h"
#include "nn/layers/batchnorm2d.h"
#include "nn/layers/conv2d.h"

namespace cullnet::nn {

struct ConvBnActOptions {
  int64_t in_channels = 0;
  int64_t out_channels = 0;
  int64_t kernel = 1;
  int64_t stride = 1;
  int64_t padding = 0;
  bool leaky_relu = true;  // false: no activation (linear block)
  float slope = 0.1f;
};

class ConvBnAct : public Layer {
 public:
  explicit ConvBnAct(const ConvBnActOptions& options);

  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;
  // Names: prefix + "conv.weight", "bn.weight", "bn.bias", "bn.running_mean",
  // "bn.running_var".
  void collect(const std::string& prefix, std::vector<NamedTensor>& out) override;
  void set_training(bool training) override;

  // Folds BatchNorm into the inference convolution (see the rule above).
  void prepare_inference();
  // Kernel choice for both the training conv and the folded one.
  void set_algorithm(ConvAlgorithm a);
  // Training: LeakyReLU fused into BatchNorm (default: fused_norm_default(), nn/switches.h)
  // or a layer of its own.
  void set_fused_norm(bool on);
  bool fused_norm() const { return fused_norm_; }

  const ConvBnActOptions& options() const { return options_; }
  Shape output_shape(const Shape& input) const { return conv.output_shape(input); }
  double flops(const Shape& input) const { return conv.flops(input); }

  Conv2d conv;  // bias off
  BatchNorm2d bn;
  LeakyReLU act;

 private:
  double fingerprint() const;

  ConvBnActOptions options_;
  Conv2d folded_;  // inference: W', b', fused activation
  bool fused_norm_ = true;
  bool folded_valid_ = false;
  double folded_fingerprint_ = 0;
};

}  // namespace cullnet::nn
