// Linear: y = x W^T + b. x: (N, F_in) or (N, F_in, 1, 1) (flattened); W: (F_out, F_in);
// b: (F_out); y: (N, F_out).
#pragma once

#include "nn/layer.h"

namespace cullnet::nn {

class Linear : public Layer {
 public:
  Linear(int64_t in_features, int64_t out_features, bool bias = true);
  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;
  void collect(const std::string& prefix, std::vector<NamedTensor>& out) override;

  Parameter weight;  // (F_out, F_in), decay on
  Parameter bias;    // (F_out), decay off

 private:
  int64_t in_, out_;
  const Tensor* x_ = nullptr;
  Tensor y_, dx_;
};

}  // namespace cullnet::nn
