// The two-input layers of residual networks and feature pyramids.
// Add: y = a + b (same shape); backward gives dy to both.
// Concat: channel concatenation (N, Ca, H, W) ++ (N, Cb, H, W) -> (N, Ca + Cb, H, W)
// (Darknet's route layer with two inputs); backward splits dy.
#pragma once

#include "nn/tensor.h"

namespace cullnet::nn {

class Add {
 public:
  const Tensor& forward(const Tensor& a, const Tensor& b);
  // dL/da == dL/db == dy: returns dy itself, no copy.
  const Tensor& backward(const Tensor& dy) { return dy; }

 private:
  Tensor y_;
};

class Concat {
 public:
  const Tensor& forward(const Tensor& a, const Tensor& b);
  // Fills da (N, Ca, H, W) and db (N, Cb, H, W) from dy.
  void backward(const Tensor& dy, Tensor& da, Tensor& db) const;

 private:
  int64_t ca_ = 0, cb_ = 0;
  Tensor y_;
};

}  // namespace cullnet::nn
