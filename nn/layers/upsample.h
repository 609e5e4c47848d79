// Nearest-neighbour 2x upsampling (YOLOv3's upsample layer):
// (N, C, H, W) -> (N, C, 2H, 2W), y(n, c, i, j) = x(n, c, i/2, j/2).
// Backward: dx(n, c, h, w) = sum of the 2x2 block of dy it was copied to.
// Fast path: row-wise copies, OpenMP over N*C planes; set_use_reference(true) runs the
// plain loops of nn/reference/upsample_ref.h instead (default: fast).
#pragma once

#include "nn/layer.h"

namespace cullnet::nn {

class Upsample2x : public Layer {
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
