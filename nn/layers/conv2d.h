// Conv2d: 2-D convolution, cross-correlation as in PyTorch/Darknet.
//   y(n, co, oh, ow) = b(co) + sum_{ci, kh, kw} W(co, ci, kh, kw) * x(n, ci, oh*s - p + kh, ow*s - p + kw)
// x: (N, Cin, H, W); W: (Cout, Cin, k, k); b: (Cout); y: (N, Cout, Ho, Wo) with
// Ho = (H + 2p - k) / s + 1 (zero padding).
#pragma once

#include "nn/layer.h"

namespace cullnet::nn {

struct Conv2dOptions {
  int64_t in_channels = 0;
  int64_t out_channels = 0;
  int64_t kernel = 1;
  int64_t stride = 1;
  int64_t padding = 0;
  bool bias = true;
};

class Conv2d : public Layer {
 public:
  explicit Conv2d(const Conv2dOptions& options);

  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;
  void collect(const std::string& prefix, std::vector<NamedTensor>& out) override;

  const Conv2dOptions& options() const { return options_; }
  Shape output_shape(const Shape& input) const;
  // Direct-convolution FLOPs (2 x multiply-adds) for one forward on `input`.
  double flops(const Shape& input) const;

  Parameter weight;  // (Cout, Cin, k, k), decay on
  Parameter bias;    // (Cout), decay off; empty when options.bias is false

 private:
  Conv2dOptions options_;
  const Tensor* x_ = nullptr;
  Tensor y_, dx_;
};

}  // namespace cullnet::nn
