// Gradient checking in double precision, case by case from a table (each op's test lists
// its shapes, tolerances and the points to skip).
//
// The analytic gradient comes from a layer's float backward(). The numerical one is a
// central difference of a DOUBLE-precision scalar function f(theta) -- normally the loss
// L = sum(r * y) with fixed random r, evaluated through the layer's reference forward
// instantiated with T = double -- so the finite difference itself contributes ~1e-10 and
// the tolerance only has to absorb the float backward's rounding. That keeps tolerances
// tight enough that a flipped sign or a dropped term fails.
#pragma once

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <random>
#include <string>
#include <vector>

namespace cullnet::test {

struct GradCheckResult {
  double max_abs_error = 0;  // max_i |analytic_i - numeric_i|
  double max_numeric = 0;    // max_i |numeric_i|, the scale the error is measured against
  double relative() const { return max_abs_error / std::max(max_numeric, 1e-12); }
};

// Compares analytic[i] with (f(theta + h e_i) - f(theta - h e_i)) / 2h for every i.
// `skip(i)`, when given, excludes points where f has a kink inside [-h, h] (ReLU at 0,
// max-pool ties).
inline GradCheckResult check_gradient(const std::function<double(const std::vector<double>&)>& f,
                                      std::vector<double> theta, const std::vector<float>& analytic,
                                      double h = 1e-4,
                                      const std::function<bool(size_t)>& skip = nullptr) {
  GradCheckResult r;
  EXPECT_EQ(theta.size(), analytic.size());
  for (size_t i = 0; i < theta.size() && i < analytic.size(); ++i) {
    if (skip && skip(i)) continue;
    const double saved = theta[i];
    theta[i] = saved + h;
    const double fp = f(theta);
    theta[i] = saved - h;
    const double fm = f(theta);
    theta[i] = saved;
    const double numeric = (fp - fm) / (2 * h);
    r.max_abs_error = std::max(r.max_abs_error, std::abs(numeric - analytic[i]));
    r.max_numeric = std::max(r.max_numeric, std::abs(numeric));
  }
  return r;
}

inline std::vector<float> random_floats(size_t n, uint32_t seed, float lo = -1, float hi = 1) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> d(lo, hi);
  std::vector<float> v(n);
  for (float& x : v) x = d(rng);
  return v;
}

inline std::vector<double> to_double(const float* p, size_t n) {
  return {p, p + n};
}

// L = sum_i r_i y_i, accumulated in double.
template <class T>
double weighted_sum(const std::vector<T>& y, const std::vector<float>& r) {
  double s = 0;
  for (size_t i = 0; i < y.size(); ++i) s += static_cast<double>(y[i]) * r[i];
  return s;
}

}  // namespace cullnet::test
