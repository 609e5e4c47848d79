#include "nn/kernels/conv_geometry.h"

#include <stdexcept>
#include <string>

namespace cullnet::nn {

ConvGeometry ConvGeometry::make(int64_t N, int64_t Cin, int64_t H, int64_t W, int64_t Cout,
                                int64_t k, int64_t stride, int64_t pad) {
  const auto bad = [&](const std::string& why) {
    return std::invalid_argument("conv geometry: " + why + " (N=" + std::to_string(N) +
                                 " Cin=" + std::to_string(Cin) + " H=" + std::to_string(H) +
                                 " W=" + std::to_string(W) + " Cout=" + std::to_string(Cout) +
                                 " k=" + std::to_string(k) + " stride=" + std::to_string(stride) +
                                 " pad=" + std::to_string(pad) + ")");
  };
  if (N < 1 || Cin < 1 || Cout < 1 || k < 1 || stride < 1 || pad < 0)
    throw bad("sizes must be positive and padding non-negative");
  if (H + 2 * pad < k || W + 2 * pad < k) throw bad("kernel larger than the padded input");
  ConvGeometry g;
  g.N = N;
  g.Cin = Cin;
  g.H = H;
  g.W = W;
  g.Cout = Cout;
  g.k = k;
  g.stride = stride;
  g.pad = pad;
  g.Ho = (H + 2 * pad - k) / stride + 1;
  g.Wo = (W + 2 * pad - k) / stride + 1;
  return g;
}

}  // namespace cullnet::nn
