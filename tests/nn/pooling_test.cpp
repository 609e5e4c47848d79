#include "nn/layers/pooling.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>

#include "nn/reference/pooling_ref.h"
#include "tests/nn/layer_test_util.h"

namespace cullnet::nn {
namespace {

using test::expect_close;
using test::expect_gradient;
using test::random_tensor;
using test::to_double;
using test::to_vector;

struct PoolCase {
  const char* name;
  int64_t k, s, p;
  Shape shape;  // (N, C, H, W)
  float lo = -1, hi = 1;
};

const PoolCase kCases[] = {
    {"stem 3/2/1 odd", 3, 2, 1, {2, 3, 7, 9}},
    {"stem 3/2/1 even", 3, 2, 1, {1, 2, 8, 6}},
    {"stem 3/2/1 1x1 spatial", 3, 2, 1, {2, 2, 1, 1}},
    {"stem 3/2/1 all negative (padding must lose)", 3, 2, 1, {1, 2, 5, 5}, -2.f, -1.f},
    {"2/2/0 odd, floor", 2, 2, 0, {2, 2, 7, 5}},
    {"3/1/1", 3, 1, 1, {1, 3, 5, 4}},
    {"5/2/2", 5, 2, 2, {1, 2, 9, 7}},
    {"3/3/0 floor", 3, 3, 0, {2, 1, 8, 10}},
    {"1/1/0 identity", 1, 1, 0, {1, 2, 3, 3}},
    {"2/1/1 all negative", 2, 1, 1, {1, 2, 4, 3}, -2.f, -1.f},
};

// MaxPool2d of the fast path equals the reference exactly (same comparisons, same order),
// including which input gets each output's gradient.
TEST(MaxPool2d, FastMatchesReferenceOnShapeTable) {
  std::vector<PoolCase> cases(std::begin(kCases), std::end(kCases));
  cases.push_back({"stem 3/2/1 parallel", 3, 2, 1, {2, 16, 35, 33}});  // above OpenMP threshold
  for (const PoolCase& c : cases) {
    MaxPool2d fast(c.k, c.s, c.p), ref(c.k, c.s, c.p);
    ref.set_use_reference(true);
    const Tensor x = random_tensor(c.shape, 3, c.lo, c.hi);
    const Tensor& y = fast.forward(x);
    expect_close(y, ref.forward(x), 0.0, std::string(c.name) + " y");
    for (int64_t i = 0; i < y.numel(); ++i) ASSERT_TRUE(std::isfinite(y[i])) << c.name;
    const Tensor dy = random_tensor(y.shape(), 4);
    expect_close(fast.backward(dy), ref.backward(dy), 0.0, std::string(c.name) + " dx");
  }
}

// PyTorch's floor((H + 2p - k) / s) + 1.
TEST(MaxPool2d, OutputShapeAndErrors) {
  EXPECT_EQ(MaxPool2d(3, 2, 1).output_shape({1, 64, 112, 112}), Shape({1, 64, 56, 56}));
  EXPECT_EQ(MaxPool2d(3, 2, 1).output_shape({1, 64, 111, 57}), Shape({1, 64, 56, 29}));
  EXPECT_EQ(MaxPool2d(2, 2, 0).output_shape({2, 3, 7, 5}), Shape({2, 3, 3, 2}));
  EXPECT_EQ(MaxPool2d(3, 2, 1).output_shape({2, 3, 1, 1}), Shape({2, 3, 1, 1}));
  EXPECT_THROW(MaxPool2d(3, 2, 2), std::invalid_argument);  // padding > kernel / 2
  EXPECT_THROW(MaxPool2d(0, 1, 0), std::invalid_argument);
  EXPECT_THROW(MaxPool2d(2, 0, 0), std::invalid_argument);
  MaxPool2d pool(3, 2, 0);
  EXPECT_THROW(pool.forward(Tensor({1, 2, 2, 5})), ShapeError);  // smaller than the kernel
  EXPECT_THROW(pool.forward(Tensor({2, 5, 5})), ShapeError);
  EXPECT_THROW(pool.backward(Tensor({1, 1, 2, 2})), std::logic_error);
  const Tensor x({1, 1, 5, 5});
  pool.forward(x);
  EXPECT_THROW(pool.backward(Tensor({1, 1, 2, 3})), ShapeError);
}

// Equal maxima: the first in scan order (top row first, left to right) gets the gradient,
// as in PyTorch; padded cells never win even when every real value is negative.
TEST(MaxPool2d, TiesAndPadding) {
  for (bool use_reference : {false, true}) {
    MaxPool2d pool(2, 2, 0);
    pool.set_use_reference(use_reference);
    Tensor x({1, 1, 2, 2});
    x.fill(3.f);
    pool.forward(x);
    Tensor dy({1, 1, 1, 1});
    dy[0] = 5.f;
    const Tensor& dx = pool.backward(dy);
    EXPECT_EQ(dx[0], 5.f);
    EXPECT_EQ(dx[1] + dx[2] + dx[3], 0.f);

    MaxPool2d stem(3, 2, 1);
    stem.set_use_reference(use_reference);
    Tensor neg({1, 1, 2, 2});
    neg.fill(-7.f);
    neg[3] = -6.f;
    const Tensor& y = stem.forward(neg);
    EXPECT_EQ(y.shape(), Shape({1, 1, 1, 1}));
    EXPECT_EQ(y[0], -6.f);
  }
}

// dL/dx of L = sum(r * y) against central differences of the double reference. Inputs
// within 4h of the largest value of any window they belong to are skipped: there the
// difference quotient may cross a change of the maximum (a near-tie).
TEST(MaxPool2d, GradientCheck) {
  constexpr double kTol = 1e-6;
  constexpr double h = 1e-4;
  for (const PoolCase& c : kCases)
    for (bool use_reference : {false, true}) {
      const std::string what =
          std::string("MaxPool2d ") + c.name + (use_reference ? " [ref]" : " [fast]");
      MaxPool2d pool(c.k, c.s, c.p);
      pool.set_use_reference(use_reference);
      const Tensor x = random_tensor(c.shape, 13, c.lo, c.hi);
      const Shape out = pool.output_shape(c.shape);
      const Tensor r = random_tensor(out, 14);
      pool.forward(x);
      const std::vector<float> dx = to_vector(pool.backward(r));

      const int64_t N = c.shape[0], C = c.shape[1], H = c.shape[2], W = c.shape[3];
      const int64_t Ho = out[2], Wo = out[3];
      const std::vector<double> xd = to_double(x);
      std::vector<bool> near_tie(xd.size(), false);
      for (int64_t nc = 0; nc < N * C; ++nc)
        for (int64_t oh = 0; oh < Ho; ++oh)
          for (int64_t ow = 0; ow < Wo; ++ow) {
            std::vector<int64_t> cells;
            for (int64_t kh = 0; kh < c.k; ++kh)
              for (int64_t kw = 0; kw < c.k; ++kw) {
                const int64_t ih = oh * c.s - c.p + kh, iw = ow * c.s - c.p + kw;
                if (ih >= 0 && ih < H && iw >= 0 && iw < W) cells.push_back((nc * H + ih) * W + iw);
              }
            double best = -std::numeric_limits<double>::infinity();
            for (int64_t i : cells) best = std::max(best, xd[i]);
            int near = 0;
            for (int64_t i : cells) near += xd[i] > best - 4 * h;
            if (near > 1)
              for (int64_t i : cells)
                if (xd[i] > best - 4 * h) near_tie[i] = true;
          }
      const std::vector<float> rs = to_vector(r);
      expect_gradient(
          what + " dx",
          [&](const std::vector<double>& t) {
            std::vector<double> y(rs.size());
            std::vector<int64_t> argmax(rs.size());
            reference::maxpool2d_forward(t.data(), N, C, H, W, c.k, c.s, c.p, Ho, Wo, y.data(),
                                         argmax.data());
            return test::weighted_sum(y, rs);
          },
          xd, dx, kTol, [&](size_t i) { return static_cast<bool>(near_tie[i]); });
    }
}

const Shape kGapShapes[] = {{2, 3, 5, 7}, {1, 4, 1, 1}, {3, 2, 2, 1}, {2, 16, 33, 35}};

// The fast path sums in float with Eigen's vectorised order, the reference in double:
// 1e-6 relative.
TEST(GlobalAvgPool, FastMatchesReferenceOnShapeTable) {
  for (const Shape& s : kGapShapes) {
    GlobalAvgPool fast, ref;
    ref.set_use_reference(true);
    const Tensor x = random_tensor(s, 5, -1.f, 3.f);
    const Tensor& y = fast.forward(x);
    EXPECT_EQ(y.shape(), Shape({s[0], s[1], 1, 1}));
    expect_close(y, ref.forward(x), 1e-6, "GlobalAvgPool " + s.str() + " y");
    const Tensor dy = random_tensor(y.shape(), 6);
    expect_close(fast.backward(dy), ref.backward(dy), 1e-7, "GlobalAvgPool " + s.str() + " dx");
  }
}

TEST(GlobalAvgPool, GradientCheck) {
  constexpr double kTol = 1e-6;
  for (int si = 0; si < 3; ++si) {
    const Shape& s = kGapShapes[si];
    for (bool use_reference : {false, true}) {
      GlobalAvgPool pool;
      pool.set_use_reference(use_reference);
      const Tensor x = random_tensor(s, 15);
      const Tensor r = random_tensor({s[0], s[1], 1, 1}, 16);
      pool.forward(x);
      const std::vector<float> dx = to_vector(pool.backward(r)), rs = to_vector(r);
      expect_gradient(
          "GlobalAvgPool " + s.str() + (use_reference ? " [ref]" : " [fast]") + " dx",
          [&](const std::vector<double>& t) {
            std::vector<double> y(rs.size());
            reference::global_avg_pool_forward(t.data(), s[0] * s[1], s[2] * s[3], y.data());
            return test::weighted_sum(y, rs);
          },
          to_double(x), dx, kTol);
    }
  }
}

TEST(GlobalAvgPool, ShapeErrors) {
  GlobalAvgPool pool;
  EXPECT_THROW(pool.forward(Tensor({2, 3})), ShapeError);
  EXPECT_THROW(pool.backward(Tensor({2, 3, 1, 1})), std::logic_error);
  const Tensor x({2, 3, 4, 4});
  pool.forward(x);
  EXPECT_THROW(pool.backward(Tensor({2, 3, 4, 4})), ShapeError);
}

}  // namespace
}  // namespace cullnet::nn
