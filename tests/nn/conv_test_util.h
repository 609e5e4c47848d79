// Shared helpers of the convolution tests: a case table entry, random layers, and
// comparisons of a float Conv2d against the double-precision reference.
#pragma once

#include <gtest/gtest.h>

#include <string>
#include <vector>

#include "nn/kernels/gemm.h"
#include "nn/layers/conv2d.h"
#include "nn/reference/conv2d_ref.h"
#include "tests/nn/gradcheck.h"

namespace cullnet::test {

struct ConvCase {
  const char* name;
  int64_t N, Cin, H, W, Cout, k, stride, pad;
  bool bias;

  nn::ConvGeometry geometry() const {
    return nn::ConvGeometry::make(N, Cin, H, W, Cout, k, stride, pad);
  }
  nn::Conv2dOptions options() const { return {Cin, Cout, k, stride, pad, bias}; }
  nn::Shape input_shape() const { return {N, Cin, H, W}; }
};

// Error bounds, as max |fast - ref| / max |ref| over the whole output or gradient:
//   Reference, Im2col   1e-5  (float accumulation over K <= 4608)
//   Winograd F(4x4,3x3) 5e-4  (the transforms' constants lose about two digits)
//   Winograd F(3x3,4x4) 1e-4  (backward-weights: the sum over tiles averages the rounding)
inline double bound(nn::ConvAlgorithm a) {
  return a == nn::ConvAlgorithm::Winograd ? 5e-4 : 1e-5;
}
// Backward-weights sums products over every tile, which averages the transforms' rounding:
// F(3x3, 4x4) has the tighter bound (docs/kernels.md, "Winograd error").
inline double dw_bound(nn::ConvAlgorithm a) {
  return a == nn::ConvAlgorithm::Winograd ? 1e-4 : 1e-5;
}

// Runs fn with the process-wide GEMM kernel set to k, restoring the previous one after.
template <class Fn>
void with_gemm(nn::GemmKernel k, Fn&& fn) {
  const nn::GemmKernel before = nn::default_gemm_kernel();
  nn::set_gemm_kernel(k);
  fn();
  nn::set_gemm_kernel(before);
}

inline void fill(nn::Tensor& t, uint32_t seed, float scale = 1.f) {
  const std::vector<float> v = random_floats(t.numel(), seed, -scale, scale);
  for (int64_t i = 0; i < t.numel(); ++i) t[i] = v[i];
}

inline std::vector<float> values(const nn::Tensor& t) {
  return {t.data(), t.data() + t.numel()};
}

// Largest |a - b| relative to the largest |b| (b: the double reference).
inline double relative_error(const float* a, const std::vector<double>& b) {
  double err = 0, scale = 0;
  for (size_t i = 0; i < b.size(); ++i) {
    err = std::max(err, std::abs(a[i] - b[i]));
    scale = std::max(scale, std::abs(b[i]));
  }
  return err / std::max(scale, 1e-30);
}

// The double reference of all three passes for the layer's weights, input x and dy.
struct ReferencePasses {
  std::vector<double> y, dx, dw, db;
};

inline ReferencePasses reference_passes(const nn::Conv2d& conv, const nn::Tensor& x,
                                        const nn::Tensor& dy) {
  const nn::ConvGeometry g = conv.geometry(x.shape());
  const std::vector<double> xd = to_double(x.data(), x.numel());
  const std::vector<double> wd = to_double(conv.weight.value.data(), conv.weight.value.numel());
  const std::vector<double> bd =
      conv.options().bias ? to_double(conv.bias.value.data(), g.Cout) : std::vector<double>();
  const std::vector<double> dyd = to_double(dy.data(), dy.numel());
  ReferencePasses r;
  r.y.resize(g.N * g.Cout * g.P());
  r.dx.resize(x.numel());
  r.dw.assign(wd.size(), 0.0);
  r.db.assign(g.Cout, 0.0);
  nn::reference::conv2d_forward<double>(g, xd.data(), wd.data(), bd.empty() ? nullptr : bd.data(),
                                        r.y.data());
  nn::reference::conv2d_backward_data<double>(g, dyd.data(), wd.data(), r.dx.data());
  nn::reference::conv2d_backward_weights<double>(g, xd.data(), dyd.data(), r.dw.data());
  nn::reference::conv2d_backward_bias<double>(g, dyd.data(), r.db.data());
  return r;
}

}  // namespace cullnet::test
