// MaxPool2d (kernel k, stride s, padding p; padded cells never win, as in PyTorch) and
// global average pooling (N, C, H, W) -> (N, C, 1, 1).
// MaxPool2d output: (N, C, Ho, Wo), Ho = (H + 2p - k) / s + 1 rounded down (PyTorch's
// ceil_mode=False), likewise Wo; requires p <= k / 2 (PyTorch's rule, so every window
// holds at least one input cell) and H + 2p >= k, W + 2p >= k. Of equal maxima the first
// in scan order (top row first, left to right) gets the gradient.
// Each has a fast path (OpenMP over N*C planes, clipped windows) and the plain loops of
// nn/reference/pooling_ref.h; set_use_reference(true) switches to the latter (default: fast).
#pragma once

#include <vector>

#include "nn/layer.h"

namespace cullnet::nn {

class MaxPool2d : public Layer {
 public:
  // ResNet's stem pool is MaxPool2d(3, 2, 1).
  MaxPool2d(int64_t kernel, int64_t stride, int64_t padding);
  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;
  Shape output_shape(const Shape& input) const;

  int64_t kernel() const { return kernel_; }
  int64_t stride() const { return stride_; }
  int64_t padding() const { return padding_; }

  void set_use_reference(bool on) { use_reference_ = on; }
  bool use_reference() const { return use_reference_; }

 private:
  void forward_fast(const Tensor& x);

  int64_t kernel_, stride_, padding_;
  bool use_reference_ = false;
  Shape x_shape_;
  std::vector<int64_t> argmax_;  // flat input index of each output's maximum
  Tensor y_, dx_;
};

class GlobalAvgPool : public Layer {
 public:
  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;

  void set_use_reference(bool on) { use_reference_ = on; }
  bool use_reference() const { return use_reference_; }

 private:
  bool use_reference_ = false;
  Shape x_shape_;
  Tensor y_, dx_;
};

}  // namespace cullnet::nn
