// Nearest-neighbour 2x upsampling (YOLOv3's upsample layer):
// (N, C, H, W) -> (N, C, 2H, 2W), y(n, c, i, j) = x(n, c, i/2, j/2).
#pragma once

#include "nn/layer.h"

namespace cullnet::nn {

class Upsample2x : public Layer {
 public:
  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;

 private:
  Shape x_shape_;
  Tensor y_, dx_;
};

}  // namespace cullnet::nn
