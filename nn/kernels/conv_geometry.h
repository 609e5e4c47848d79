// ConvGeometry: the sizes of one 2-D convolution, shared by every conv kernel.
//   x: (N, Cin, H, W), W: (Cout, Cin, k, k), y: (N, Cout, Ho, Wo)
//   Ho = (H + 2 pad - k) / stride + 1, Wo likewise (zero padding, square kernel).
// The GEMM view (im2col): K = Cin k k rows of the column matrix, P = Ho Wo columns.
#pragma once

#include <cstdint>

namespace cullnet::nn {

struct ConvGeometry {
  int64_t N = 0, Cin = 0, H = 0, W = 0;
  int64_t Cout = 0, k = 1, stride = 1, pad = 0;
  int64_t Ho = 0, Wo = 0;

  // Throws std::invalid_argument naming the values when the output would be empty.
  static ConvGeometry make(int64_t N, int64_t Cin, int64_t H, int64_t W, int64_t Cout, int64_t k,
                           int64_t stride, int64_t pad);

  int64_t K() const { return Cin * k * k; }
  int64_t P() const { return Ho * Wo; }
  bool is_pointwise() const { return k == 1 && stride == 1 && pad == 0; }
  // Direct-convolution FLOPs (2 per multiply-add) of one forward.
  double flops() const { return 2.0 * N * Cout * P() * K(); }
};

}  // namespace cullnet::nn
