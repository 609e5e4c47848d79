// ConvEpilogue: what a conv kernel applies to its output while it is still in cache:
// the bias, then optionally LeakyReLU (y = y > 0 ? y : slope y), so that inference can
// fuse the activation into the convolution's output pass.
#pragma once

#include <cstdint>

namespace cullnet::nn {

struct ConvEpilogue {
  const float* bias = nullptr;  // (Cout) or null
  bool leaky_relu = false;
  float slope = 0.1f;

  bool empty() const { return !bias && !leaky_relu; }

  // y(co, j) for j in [0, count), rows co in [co0, co1) with row stride `ld`.
  void apply(float* y, int64_t co0, int64_t co1, int64_t count, int64_t ld) const {
    if (empty()) return;
    for (int64_t co = co0; co < co1; ++co) {
      float* row = y + (co - co0) * ld;
      const float b = bias ? bias[co] : 0.f;
      if (leaky_relu) {
        const float s = slope;
        for (int64_t j = 0; j < count; ++j) {
          const float v = row[j] + b;
          row[j] = v > 0.f ? v : s * v;
        }
      } else {
        for (int64_t j = 0; j < count; ++j) row[j] += b;
      }
    }
  }
};

}  // namespace cullnet::nn
