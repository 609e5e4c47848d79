// Linear: y = x W^T + b. x: (N, F_in) or (N, F_in, 1, 1) (flattened); W: (F_out, F_in);
// b: (F_out); y: (N, F_out). dx has the shape of x.
// Fast path: Eigen GEMM over maps of the buffers; set_use_reference(true) runs the plain
// loops of nn/reference/linear_ref.h instead (default: fast).
#pragma once

#include "nn/layer.h"

namespace cullnet::nn {

class Linear : public Layer {
 public:
  Linear(int64_t in_features, int64_t out_features, bool bias = true);
  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;
  void collect(const std::string& prefix, std::vector<NamedTensor>& out) override;

  int64_t in_features() const { return in_; }
  int64_t out_features() const { return out_; }
  bool has_bias() const { return has_bias_; }

  void set_use_reference(bool on) { use_reference_ = on; }
  bool use_reference() const { return use_reference_; }

  Parameter weight;  // (F_out, F_in), decay on
  Parameter bias;    // (F_out), decay off; empty when constructed without bias

 private:
  int64_t in_, out_;
  bool has_bias_;
  bool use_reference_ = false;
  const Tensor* x_ = nullptr;
  Tensor y_, dx_;
};

}  // namespace cullnet::nn
