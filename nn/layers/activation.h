// Element-wise activations: ReLU, LeakyReLU (Darknet's slope 0.1), Sigmoid.
// Any shape; y has the shape of x.
#pragma once

#include "nn/layer.h"

namespace cullnet::nn {

class ReLU : public Layer {
 public:
  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;

 private:
  Tensor y_, dx_;
};

class LeakyReLU : public Layer {
 public:
  explicit LeakyReLU(float slope = 0.1f) : slope_(slope) {}
  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;
  float slope() const { return slope_; }

 private:
  float slope_;
  const Tensor* x_ = nullptr;
  Tensor y_, dx_;
};

class Sigmoid : public Layer {
 public:
  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;

 private:
  Tensor y_, dx_;
};

}  // namespace cullnet::nn
