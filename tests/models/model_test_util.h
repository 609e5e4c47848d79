// Helpers shared by the tests/models suite.
#pragma once

#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <random>
#include <string>

#include "nn/tensor.h"
#include "tests/sanitized.h"

namespace cullnet::test {

// max_i |a_i - b_i| / max(max_i |b_i|, 1e-30): the error relative to the scale of the
// reference tensor b (elementwise relative errors blow up where b crosses zero).
inline double max_relative_error(const nn::Tensor& a, const nn::Tensor& b) {
  double err = 0, scale = 0;
  for (int64_t i = 0; i < b.numel(); ++i) {
    err = std::max(err, std::abs(static_cast<double>(a[i]) - b[i]));
    scale = std::max(scale, std::abs(static_cast<double>(b[i])));
  }
  return err / std::max(scale, 1e-30);
}

inline void fill_uniform(nn::Tensor& t, uint32_t seed, float lo = -1, float hi = 1) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> d(lo, hi);
  for (int64_t i = 0; i < t.numel(); ++i) t[i] = d(rng);
}

inline bool all_finite(const nn::Tensor& t) {
  for (int64_t i = 0; i < t.numel(); ++i)
    if (!std::isfinite(t[i])) return false;
  return true;
}

inline float max_abs(const nn::Tensor& t) {
  float m = 0;
  for (int64_t i = 0; i < t.numel(); ++i) m = std::max(m, std::abs(t[i]));
  return m;
}

// A file name in GoogleTest's temporary folder, unique per process (removed by the caller).
inline std::string temp_path(const std::string& name) {
  return ::testing::TempDir() + "cullnet_models_" + std::to_string(::getpid()) + "_" + name;
}

}  // namespace cullnet::test
