// The two-input layers of residual networks and feature pyramids.
// Add: y = a + b (same shape); backward gives dy to both.
// Concat: channel concatenation (N, Ca, H, W) ++ (N, Cb, H, W) -> (N, Ca + Cb, H, W)
// (Darknet's route layer with two inputs); backward splits dy.
// Fast paths: Eigen / block copies with OpenMP; set_use_reference(true) runs the plain
// loops of nn/reference/merge_ref.h instead (default: fast).
#pragma once

#include "nn/tensor.h"

namespace cullnet::nn {

class Add {
 public:
  const Tensor& forward(const Tensor& a, const Tensor& b);
  // dL/da == dL/db == dy: returns dy itself, no copy.
  const Tensor& backward(const Tensor& dy) { return dy; }

  void set_use_reference(bool on) { use_reference_ = on; }
  bool use_reference() const { return use_reference_; }

 private:
  bool use_reference_ = false;
  Tensor y_;
};

class Concat {
 public:
  const Tensor& forward(const Tensor& a, const Tensor& b);
  // Fills da (N, Ca, H, W) and db (N, Cb, H, W) from dy (resizing them; their buffers
  // are reused when large enough).
  void backward(const Tensor& dy, Tensor& da, Tensor& db) const;

  void set_use_reference(bool on) { use_reference_ = on; }
  bool use_reference() const { return use_reference_; }

 private:
  bool use_reference_ = false;
  int64_t ca_ = 0, cb_ = 0;
  Tensor y_;
};

}  // namespace cullnet::nn
