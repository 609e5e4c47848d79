#include "nn/layers/upsample.h"

#include <gtest/gtest.h>

#include "nn/reference/upsample_ref.h"
#include "tests/nn/layer_test_util.h"

namespace cullnet::nn {
namespace {

using test::expect_close;
using test::expect_gradient;
using test::random_tensor;
using test::to_double;
using test::to_vector;

const Shape kShapes[] = {{2, 3, 5, 7}, {1, 1, 1, 1}, {3, 2, 1, 4}, {2, 16, 13, 11}};

// Copies are exact; the 2x2 gradient sums differ only in association order (1e-7).
TEST(Upsample2x, FastMatchesReferenceOnShapeTable) {
  for (const Shape& s : kShapes) {
    Upsample2x fast, ref;
    ref.set_use_reference(true);
    const Tensor x = random_tensor(s, 3);
    const Tensor& y = fast.forward(x);
    EXPECT_EQ(y.shape(), Shape({s[0], s[1], 2 * s[2], 2 * s[3]}));
    expect_close(y, ref.forward(x), 0.0, "Upsample2x " + s.str() + " y");
    const Tensor dy = random_tensor(y.shape(), 4);
    expect_close(fast.backward(dy), ref.backward(dy), 1e-7, "Upsample2x " + s.str() + " dx");
  }
}

TEST(Upsample2x, NearestByHand) {
  Tensor x({1, 1, 2, 2});
  x[0] = 1, x[1] = 2, x[2] = 3, x[3] = 4;
  Upsample2x up;
  const Tensor& y = up.forward(x);
  const float expected[16] = {1, 1, 2, 2, 1, 1, 2, 2, 3, 3, 4, 4, 3, 3, 4, 4};
  for (int i = 0; i < 16; ++i) EXPECT_EQ(y[i], expected[i]) << i;
}

TEST(Upsample2x, GradientCheck) {
  constexpr double kTol = 1e-6;
  for (int si = 0; si < 3; ++si) {
    const Shape& s = kShapes[si];
    for (bool use_reference : {false, true}) {
      Upsample2x up;
      up.set_use_reference(use_reference);
      const Tensor x = random_tensor(s, 5);
      const Tensor r = random_tensor({s[0], s[1], 2 * s[2], 2 * s[3]}, 6);
      up.forward(x);
      const std::vector<float> dx = to_vector(up.backward(r)), rs = to_vector(r);
      expect_gradient(
          "Upsample2x " + s.str() + (use_reference ? " [ref]" : " [fast]") + " dx",
          [&](const std::vector<double>& t) {
            std::vector<double> y(rs.size());
            reference::upsample2x_forward(t.data(), s[0] * s[1], s[2], s[3], y.data());
            return test::weighted_sum(y, rs);
          },
          to_double(x), dx, kTol);
    }
  }
}

TEST(Upsample2x, ShapeErrors) {
  Upsample2x up;
  EXPECT_THROW(up.forward(Tensor({2, 3, 4})), ShapeError);
  EXPECT_THROW(up.backward(Tensor({1, 1, 2, 2})), std::logic_error);
  const Tensor x({1, 2, 3, 3});
  up.forward(x);
  EXPECT_THROW(up.backward(Tensor({1, 2, 3, 3})), ShapeError);
}

}  // namespace
}  // namespace cullnet::nn
