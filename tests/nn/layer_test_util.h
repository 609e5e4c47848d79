// Helpers shared by the layer tests (tests/nn/*_test.cpp of the non-convolution layers):
// random tensors, float/double conversion, fast-vs-reference comparison and a gradient
// check wrapper that prints the error it saw, so the tolerances can be reviewed.
#pragma once

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "nn/tensor.h"
#include "tests/nn/gradcheck.h"

namespace cullnet::test {

inline nn::Tensor random_tensor(const nn::Shape& shape, uint32_t seed, float lo = -1,
                                float hi = 1) {
  nn::Tensor t(shape);
  const std::vector<float> v = random_floats(static_cast<size_t>(t.numel()), seed, lo, hi);
  std::copy(v.begin(), v.end(), t.data());
  return t;
}

inline std::vector<float> to_vector(const nn::Tensor& t) {
  return {t.data(), t.data() + t.numel()};
}

inline std::vector<double> to_double(const nn::Tensor& t) {
  return to_double(t.data(), static_cast<size_t>(t.numel()));
}

// max_i |a_i - b_i| / max(max_i |b_i|, 1e-12): the error relative to the reference's scale.
inline double relative_difference(const float* a, const float* b, int64_t n) {
  double err = 0, scale = 0;
  for (int64_t i = 0; i < n; ++i) {
    err = std::max(err, std::abs(static_cast<double>(a[i]) - b[i]));
    scale = std::max(scale, std::abs(static_cast<double>(b[i])));
  }
  return err / std::max(scale, 1e-12);
}

// EXPECTs fast == reference within `tol` relative to the reference's largest magnitude.
inline void expect_close(const nn::Tensor& fast, const nn::Tensor& ref, double tol,
                         const std::string& what) {
  ASSERT_EQ(fast.shape(), ref.shape()) << what;
  const double rel = relative_difference(fast.data(), ref.data(), fast.numel());
  EXPECT_LE(rel, tol) << what << ": fast vs reference, relative difference " << rel;
}

// Runs check_gradient, EXPECTs the relative error <= tol and prints it (the report of
// largest errors per op is read off these lines).
inline void expect_gradient(const std::string& what,
                            const std::function<double(const std::vector<double>&)>& f,
                            const std::vector<double>& theta, const std::vector<float>& analytic,
                            double tol, const std::function<bool(size_t)>& skip = nullptr) {
  const GradCheckResult r = check_gradient(f, theta, analytic, 1e-4, skip);
  EXPECT_GT(r.max_numeric, 0) << what << ": numeric gradient is all zero, the check is vacuous";
  EXPECT_LE(r.relative(), tol) << what << ": analytic vs finite differences, max abs error "
                               << r.max_abs_error << " at scale " << r.max_numeric;
  std::printf("[gradcheck] %-48s rel %.2e (tol %.0e)\n", what.c_str(), r.relative(), tol);
}

}  // namespace cullnet::test
