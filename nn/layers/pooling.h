// MaxPool2d (kernel k, stride s, padding p; padded cells never win, as in PyTorch) and
// global average pooling (N, C, H, W) -> (N, C, 1, 1).
#pragma once

#include "nn/layer.h"

namespace cullnet::nn {

class MaxPool2d : public Layer {
 public:
  // ResNet's stem pool is MaxPool2d(3, 2, 1).
  MaxPool2d(int64_t kernel, int64_t stride, int64_t padding);
  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;
  Shape output_shape(const Shape& input) const;

 private:
  int64_t kernel_, stride_, padding_;
  Shape x_shape_;
  std::vector<int64_t> argmax_;  // flat input index of each output's maximum
  Tensor y_, dx_;
};

class GlobalAvgPool : public Layer {
 public:
  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;

 private:
  Shape x_shape_;
  Tensor y_, dx_;
};

}  // namespace cullnet::nn
