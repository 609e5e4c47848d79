// Element-wise activations: ReLU, LeakyReLU (Darknet's slope 0.1), Sigmoid.
// Any shape; y has the shape of x.
// Each has a fast (Eigen, OpenMP) path and the plain loops of nn/reference/activation_ref.h;
// set_use_reference(true) switches a layer to the plain loops (default: fast).
#pragma once

#include "nn/layer.h"

namespace cullnet::nn {

class ReLU : public Layer {
 public:
  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;  // uses y: dx = dy where y > 0

  void set_use_reference(bool on) { use_reference_ = on; }
  bool use_reference() const { return use_reference_; }

 private:
  bool use_reference_ = false;
  Tensor y_, dx_;
};

class LeakyReLU : public Layer {
 public:
  explicit LeakyReLU(float slope = 0.1f) : slope_(slope) {}
  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;  // uses x: dx = dy or slope dy
  float slope() const { return slope_; }

  void set_use_reference(bool on) { use_reference_ = on; }
  bool use_reference() const { return use_reference_; }

 private:
  float slope_;
  bool use_reference_ = false;
  const Tensor* x_ = nullptr;
  Tensor y_, dx_;
};

class Sigmoid : public Layer {
 public:
  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;  // uses y: dx = dy y (1 - y)

  void set_use_reference(bool on) { use_reference_ = on; }
  bool use_reference() const { return use_reference_; }

 private:
  bool use_reference_ = false;
  Tensor y_, dx_;
};

}  // namespace cullnet::nn
