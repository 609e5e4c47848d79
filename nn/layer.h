// Layer: the interface every single-input layer implements, and Parameter.
//
// Contract, for every layer:
// - forward(x) computes y into a buffer the layer owns and reuses between calls
//   (no allocation once shapes are stable) and returns a reference to it. In training
//   mode it remembers what backward needs (a pointer to x, or statistics); x must stay
//   alive and unchanged until backward is called.
// - backward(dy) returns dL/dx in another buffer the layer owns (overwritten), and
//   ADDS dL/dtheta into each parameter's grad (so gradients accumulate across calls
//   until the optimiser or the caller zeroes them).
// - Shapes that do not fit throw ShapeError naming the layer and both shapes.
// Layers with two inputs (Add, Concat) are not Layers; they have their own two-input
// forward/backward with the same buffer rules.
#pragma once

#include <string>
#include <vector>

#include "nn/tensor.h"

namespace cullnet::nn {

// A learnable tensor and its gradient (same shape). `decay` says whether weight decay
// applies: true for conv and linear weights, false for biases and norm parameters.
struct Parameter {
  Tensor value;
  Tensor grad;
  bool decay = false;

  void init(const Shape& shape, bool with_decay) {
    value = Tensor(shape);
    grad = Tensor(shape);
    decay = with_decay;
  }
};

// A parameter or buffer (running statistics) with its stable name in weights files
// (see weights_format.md). Buffers have grad == nullptr and are never optimised.
struct NamedTensor {
  std::string name;
  Tensor* value = nullptr;
  Parameter* param = nullptr;  // null for buffers
};

class Layer {
 public:
  virtual ~Layer() = default;

  virtual const Tensor& forward(const Tensor& x) = 0;
  virtual const Tensor& backward(const Tensor& dy) = 0;

  // Appends this layer's parameters and buffers, each name prefixed with `prefix`
  // (e.g. prefix "layers.0.conv." + "weight").
  virtual void collect(const std::string& prefix, std::vector<NamedTensor>& out) {}

  // Training mode: batch statistics in norms, caches for backward. Inference mode:
  // running statistics; backward may not be called.
  virtual void set_training(bool training) { training_ = training; }
  bool training() const { return training_; }

 protected:
  bool training_ = true;
};

// Sets every parameter's grad to zero.
void zero_grad(const std::vector<NamedTensor>& tensors);

}  // namespace cullnet::nn
