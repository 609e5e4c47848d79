#include "nn/layers/linear.h"

#include <gtest/gtest.h>

#include "nn/reference/linear_ref.h"
#include "tests/nn/layer_test_util.h"

namespace cullnet::nn {
namespace {

using test::expect_close;
using test::expect_gradient;
using test::random_tensor;
using test::to_double;
using test::to_vector;

struct LinearCase {
  const char* name;
  Shape x_shape;  // (N, F_in) or (N, F_in, 1, 1)
  int64_t out;
  bool bias;
};

const LinearCase kCases[] = {
    {"2x7 -> 5", {2, 7}, 5, true},
    {"pooled 3x9x1x1 -> 4", {3, 9, 1, 1}, 4, true},
    {"no bias 4x6 -> 3", {4, 6}, 3, false},
    {"batch 1, one output 1x13 -> 1", {1, 13}, 1, true},
    {"CullNet head 2x2048x1x1 -> 1", {2, 2048, 1, 1}, 1, true},
};

// Eigen GEMM (float) vs the reference (double sums): 1e-6 relative.
TEST(Linear, FastMatchesReferenceOnShapeTable) {
  for (const LinearCase& c : kCases) {
    const int64_t in = c.x_shape[1];
    Linear fast(in, c.out, c.bias), ref(in, c.out, c.bias);
    ref.set_use_reference(true);
    fast.weight.value = ref.weight.value = random_tensor({c.out, in}, 3);
    if (c.bias) fast.bias.value = ref.bias.value = random_tensor({c.out}, 4);
    const Tensor x = random_tensor(c.x_shape, 5);
    const Tensor& y = fast.forward(x);
    EXPECT_EQ(y.shape(), Shape({c.x_shape[0], c.out}));
    expect_close(y, ref.forward(x), 1e-6, std::string(c.name) + " y");
    const Tensor dy = random_tensor(y.shape(), 6);
    const Tensor& dx = fast.backward(dy);
    EXPECT_EQ(dx.shape(), c.x_shape);
    expect_close(dx, ref.backward(dy), 1e-6, std::string(c.name) + " dx");
    expect_close(fast.weight.grad, ref.weight.grad, 1e-6, std::string(c.name) + " dW");
    if (c.bias) expect_close(fast.bias.grad, ref.bias.grad, 1e-6, std::string(c.name) + " db");
  }
}

TEST(Linear, GradientCheck) {
  constexpr double kTol = 1e-6;
  for (int ci = 0; ci < 4; ++ci) {
    const LinearCase& c = kCases[ci];
    for (bool use_reference : {false, true}) {
      const std::string what =
          std::string("Linear ") + c.name + (use_reference ? " [ref]" : " [fast]");
      const int64_t N = c.x_shape[0], in = c.x_shape[1], out = c.out;
      Linear lin(in, out, c.bias);
      lin.set_use_reference(use_reference);
      lin.weight.value = random_tensor({out, in}, 23);
      if (c.bias) lin.bias.value = random_tensor({out}, 24);
      const Tensor x = random_tensor(c.x_shape, 25), r = random_tensor({N, out}, 26);
      lin.forward(x);
      const std::vector<float> dx = to_vector(lin.backward(r)), rs = to_vector(r);
      std::vector<double> xd = to_double(x), w = to_double(lin.weight.value),
                          b = c.bias ? to_double(lin.bias.value) : std::vector<double>();
      auto loss = [&](const std::vector<double>& xv, const std::vector<double>& wv,
                      const std::vector<double>& bv) {
        std::vector<double> y(rs.size());
        reference::linear_forward(xv.data(), N, in, out, wv.data(), c.bias ? bv.data() : nullptr,
                                  y.data());
        return test::weighted_sum(y, rs);
      };
      expect_gradient(
          what + " dx", [&](const std::vector<double>& t) { return loss(t, w, b); }, xd, dx, kTol);
      expect_gradient(
          what + " dW", [&](const std::vector<double>& t) { return loss(xd, t, b); }, w,
          to_vector(lin.weight.grad), kTol);
      if (c.bias)
        expect_gradient(
            what + " db", [&](const std::vector<double>& t) { return loss(xd, w, t); }, b,
            to_vector(lin.bias.grad), kTol);
    }
  }
}

TEST(Linear, BackwardAccumulatesParameterGradients) {
  Linear lin(3, 2);
  lin.weight.value = random_tensor({2, 3}, 1);
  const Tensor x = random_tensor({4, 3}, 2), dy = random_tensor({4, 2}, 3);
  lin.forward(x);
  lin.backward(dy);
  const Tensor w1 = lin.weight.grad, b1 = lin.bias.grad;
  lin.backward(dy);
  for (int64_t i = 0; i < 6; ++i) EXPECT_NEAR(lin.weight.grad[i], 2 * w1[i], 1e-6);
  for (int64_t i = 0; i < 2; ++i) EXPECT_NEAR(lin.bias.grad[i], 2 * b1[i], 1e-6);
  std::vector<NamedTensor> t;
  lin.collect("fc.", t);
  ASSERT_EQ(t.size(), 2u);
  EXPECT_EQ(t[0].name, "fc.weight");
  EXPECT_TRUE(t[0].param->decay);
  EXPECT_EQ(t[1].name, "fc.bias");
  EXPECT_FALSE(t[1].param->decay);
  Linear no_bias(3, 2, false);
  t.clear();
  no_bias.collect("", t);
  EXPECT_EQ(t.size(), 1u);
}

TEST(Linear, ShapeErrors) {
  Linear lin(6, 2);
  EXPECT_THROW(lin.forward(Tensor({2, 5})), ShapeError);
  EXPECT_THROW(lin.forward(Tensor({2, 6, 2, 1})), ShapeError);  // not pooled to 1x1
  EXPECT_THROW(lin.forward(Tensor({2, 6, 1})), ShapeError);
  EXPECT_THROW(lin.backward(Tensor({2, 2})), std::logic_error);
  const Tensor x({2, 6});
  lin.forward(x);
  EXPECT_THROW(lin.backward(Tensor({2, 3})), ShapeError);
  EXPECT_THROW(Linear(0, 2), std::invalid_argument);
}

}  // namespace
}  // namespace cullnet::nn
