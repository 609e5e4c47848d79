#include "nn/layers/batchnorm2d.h"

#include <gtest/gtest.h>

#include <cmath>

#include "nn/reference/batchnorm2d_ref.h"
#include "tests/nn/layer_test_util.h"

namespace cullnet::nn {
namespace {

using test::expect_close;
using test::expect_gradient;
using test::random_tensor;
using test::to_double;
using test::to_vector;

struct BnCase {
  const char* name;
  Shape shape;  // (N, C, H, W)
  bool training;
};

const BnCase kCases[] = {
    {"train odd 2x3x5x7", {2, 3, 5, 7}, true},  {"train 1x1 spatial batch 4", {4, 5, 1, 1}, true},
    {"train batch 1", {1, 2, 3, 3}, true},      {"train 3x4x4x2", {3, 4, 4, 2}, true},
    {"infer odd 2x3x5x7", {2, 3, 5, 7}, false}, {"infer 1x1 batch 1", {1, 3, 1, 1}, false},
    {"infer 3x4x4x2", {3, 4, 4, 2}, false},
};

// The fast-vs-reference table adds sizes above the OpenMP threshold (parallel path).
const BnCase kLargeCases[] = {
    {"train parallel 2x16x33x33", {2, 16, 33, 33}, true},
    {"infer parallel 2x16x33x33", {2, 16, 33, 33}, false},
};

// gamma, beta and the running statistics set to non-trivial values.
void randomise(BatchNorm2d& bn, uint32_t seed) {
  const int64_t C = bn.channels();
  bn.weight.value = random_tensor({C}, seed, 0.5f, 1.5f);
  bn.bias.value = random_tensor({C}, seed + 1, -0.5f, 0.5f);
  bn.running_mean = random_tensor({C}, seed + 2, -0.5f, 0.5f);
  bn.running_var = random_tensor({C}, seed + 3, 0.5f, 2.f);
}

// x with per-channel offsets, so that the batch mean is far from 0.
Tensor input(const Shape& shape, uint32_t seed) {
  Tensor x = random_tensor(shape, seed);
  for (int64_t i = 0; i < x.numel(); ++i)
    x[i] += 0.3f * static_cast<float>((i / (shape[2] * shape[3])) % shape[1]);
  return x;
}

// Fast forward and backward against the plain loops, both modes, with and without the
// fused LeakyReLU. Tolerance 2e-6 relative to the largest reference value (float rounding
// of two orderings of the same sums).
TEST(BatchNorm2d, FastMatchesReferenceOnShapeTable) {
  std::vector<BnCase> cases(std::begin(kCases), std::end(kCases));
  cases.insert(cases.end(), std::begin(kLargeCases), std::end(kLargeCases));
  for (const BnCase& c : cases)
    for (const bool leaky : {false, true}) {
      BatchNorm2d fast(c.shape[1]), ref(c.shape[1]);
      randomise(fast, 11);
      randomise(ref, 11);
      ref.set_use_reference(true);
      const std::string name = std::string(c.name) + (leaky ? " leaky" : "");
      if (leaky) {  // the fused LeakyReLU of Darknet's training blocks (ConvBnAct)
        fast.set_fused_leaky_relu(0.1f);
        ref.set_fused_leaky_relu(0.1f);
      }
      fast.set_training(c.training);
      ref.set_training(c.training);
      const Tensor x = input(c.shape, 5), dy = random_tensor(c.shape, 6);
      expect_close(fast.forward(x), ref.forward(x), 2e-6, name + " y");
      expect_close(fast.running_mean, ref.running_mean, 2e-6, name + " running_mean");
      expect_close(fast.running_var, ref.running_var, 2e-6, name + " running_var");
      expect_close(fast.backward(dy), ref.backward(dy), 2e-6, name + " dx");
      expect_close(fast.weight.grad, ref.weight.grad, 2e-6, name + " dgamma");
      expect_close(fast.bias.grad, ref.bias.grad, 2e-6, name + " dbeta");
    }
}

// Analytic gradients of L = sum(r * y) from the float backward (fast and reference paths)
// against central differences of the double reference forward: the input gradient through
// the batch statistics in training, with the running statistics as constants in inference.
TEST(BatchNorm2d, GradientCheck) {
  constexpr double kTol = 1e-5;
  for (const BnCase& c : kCases) {
    for (bool use_reference : {false, true}) {
      const std::string name =
          std::string("BatchNorm2d ") + c.name + (use_reference ? " [ref]" : " [fast]");
      BatchNorm2d bn(c.shape[1]);
      randomise(bn, 21);
      bn.set_training(c.training);
      bn.set_use_reference(use_reference);
      const Tensor x = input(c.shape, 22), r = random_tensor(c.shape, 23);
      // Running statistics as the forward sees them (training updates them afterwards).
      const std::vector<double> rm = to_double(bn.running_mean), rv = to_double(bn.running_var);
      bn.forward(x);
      const std::vector<float> dx = to_vector(bn.backward(r));

      const int64_t N = c.shape[0], C = c.shape[1], HW = c.shape[2] * c.shape[3];
      const double eps = bn.eps();
      const std::vector<float> rs = to_vector(r);
      std::vector<double> xd = to_double(x), gamma = to_double(bn.weight.value),
                          beta = to_double(bn.bias.value);
      auto loss = [&](const std::vector<double>& xv, const std::vector<double>& g,
                      const std::vector<double>& b) {
        std::vector<double> y(xv.size()), mean(C), var(C);
        if (c.training)
          reference::batchnorm2d_forward_train(xv.data(), N, C, HW, g.data(), b.data(), eps,
                                               y.data(), mean.data(), var.data());
        else
          reference::batchnorm2d_forward_infer(xv.data(), N, C, HW, g.data(), b.data(), rm.data(),
                                               rv.data(), eps, y.data());
        return test::weighted_sum(y, rs);
      };
      expect_gradient(
          name + " dx", [&](const std::vector<double>& t) { return loss(t, gamma, beta); }, xd, dx,
          kTol);
      expect_gradient(
          name + " dgamma", [&](const std::vector<double>& t) { return loss(xd, t, beta); }, gamma,
          to_vector(bn.weight.grad), kTol);
      expect_gradient(
          name + " dbeta", [&](const std::vector<double>& t) { return loss(xd, gamma, t); }, beta,
          to_vector(bn.bias.grad), kTol);
    }
  }
}

// x: (2, 2, 2, 2). Channel 0 holds 1..4 (n = 0) and 5..8 (n = 1): mean 4.5, squared
// deviations 2 * (0.25 + 2.25 + 6.25 + 12.25) = 42, biased var 42/8 = 5.25, unbiased 42/7 = 6.
// Channel 1 holds 0 (n = 0) and 2 (n = 1): mean 1, biased var 1, unbiased 8/7.
Tensor hand_input() {
  Tensor x({2, 2, 2, 2});
  const float v[16] = {1, 2, 3, 4, 0, 0, 0, 0, 5, 6, 7, 8, 2, 2, 2, 2};
  std::copy(v, v + 16, x.data());
  return x;
}

TEST(BatchNorm2d, TrainingStatisticsAndRunningAveragesByHand) {
  for (bool use_reference : {false, true}) {
    BatchNorm2d bn(2);
    bn.set_use_reference(use_reference);
    bn.weight.value[0] = 2.f;
    bn.bias.value[1] = 0.5f;
    const Tensor x = hand_input();
    const Tensor& y = bn.forward(x);
    const float s0 = 1 / std::sqrt(5.25f + 1e-5f), s1 = 1 / std::sqrt(1.f + 1e-5f);
    EXPECT_NEAR(y.at(0, 0, 0, 0), 2 * (1 - 4.5f) * s0, 1e-6);
    EXPECT_NEAR(y.at(1, 0, 1, 1), 2 * (8 - 4.5f) * s0, 1e-6);
    EXPECT_NEAR(y.at(0, 1, 0, 1), -s1 + 0.5f, 1e-6);
    EXPECT_NEAR(y.at(1, 1, 1, 0), s1 + 0.5f, 1e-6);
    // running = 0.9 running + 0.1 batch, with the unbiased variance.
    EXPECT_NEAR(bn.running_mean[0], 0.45f, 1e-7);
    EXPECT_NEAR(bn.running_mean[1], 0.1f, 1e-7);
    EXPECT_NEAR(bn.running_var[0], 0.9f + 0.6f, 1e-6);
    EXPECT_NEAR(bn.running_var[1], 0.9f + 0.1f * 8 / 7, 1e-6);
    // A second step moves them again from where they are.
    bn.forward(x);
    EXPECT_NEAR(bn.running_mean[0], 0.9f * 0.45f + 0.45f, 1e-6);
    EXPECT_NEAR(bn.running_var[0], 0.9f * 1.5f + 0.6f, 1e-6);
  }
}

TEST(BatchNorm2d, InferenceUsesRunningStatisticsAndLeavesThemAlone) {
  for (bool use_reference : {false, true}) {
    BatchNorm2d bn(2);
    bn.set_use_reference(use_reference);
    bn.set_training(false);
    bn.running_mean[0] = 1.f;
    bn.running_var[0] = 4.f;
    bn.running_mean[1] = -1.f;
    bn.running_var[1] = 0.25f;
    bn.weight.value[1] = 3.f;
    bn.bias.value[0] = 1.f;
    const Tensor x = hand_input();
    const Tensor& y = bn.forward(x);
    EXPECT_NEAR(y.at(0, 0, 1, 0), (3 - 1) / std::sqrt(4.f + 1e-5f) + 1, 1e-6);
    EXPECT_NEAR(y.at(1, 1, 0, 0), 3 * (2 + 1) / std::sqrt(0.25f + 1e-5f), 1e-5);
    EXPECT_EQ(bn.running_mean[0], 1.f);
    EXPECT_EQ(bn.running_var[1], 0.25f);
    // Backward with constant statistics: dx = gamma dy / sqrt(running_var + eps).
    Tensor dy({2, 2, 2, 2});
    dy.fill(1.f);
    const Tensor& dx = bn.backward(dy);
    EXPECT_NEAR(dx.at(0, 1, 1, 1), 3 / std::sqrt(0.25f + 1e-5f), 1e-5);
    EXPECT_NEAR(dx.at(1, 0, 0, 0), 1 / std::sqrt(4.f + 1e-5f), 1e-6);
  }
}

TEST(BatchNorm2d, BackwardOverwritesDxAndAccumulatesParameterGradients) {
  BatchNorm2d bn(3);
  const Tensor x = input({2, 3, 3, 3}, 31), dy = random_tensor({2, 3, 3, 3}, 32);
  bn.forward(x);
  const Tensor dx1 = bn.backward(dy);
  const Tensor g1 = bn.weight.grad, b1 = bn.bias.grad;
  const Tensor& dx2 = bn.backward(dy);
  for (int64_t i = 0; i < dx1.numel(); ++i) EXPECT_EQ(dx2[i], dx1[i]);
  for (int64_t c = 0; c < 3; ++c) {
    EXPECT_NEAR(bn.weight.grad[c], 2 * g1[c], 1e-6);
    EXPECT_NEAR(bn.bias.grad[c], 2 * b1[c], 1e-6);
  }
}

TEST(BatchNorm2d, CollectNamesParametersAndBuffers) {
  BatchNorm2d bn(4);
  std::vector<NamedTensor> t;
  bn.collect("bn1.", t);
  ASSERT_EQ(t.size(), 4u);
  EXPECT_EQ(t[0].name, "bn1.weight");
  EXPECT_EQ(t[0].param, &bn.weight);
  EXPECT_FALSE(t[0].param->decay);
  EXPECT_EQ(t[1].name, "bn1.bias");
  EXPECT_EQ(t[2].name, "bn1.running_mean");
  EXPECT_EQ(t[2].param, nullptr);
  EXPECT_EQ(t[3].name, "bn1.running_var");
  EXPECT_EQ(t[3].value, &bn.running_var);
  EXPECT_EQ(bn.running_var[2], 1.f);
  EXPECT_EQ(bn.weight.value[3], 1.f);
}

TEST(BatchNorm2d, ShapeErrors) {
  BatchNorm2d bn(3);
  EXPECT_THROW(bn.forward(Tensor({2, 4, 3, 3})), ShapeError);
  EXPECT_THROW(bn.forward(Tensor({2, 3, 9})), ShapeError);
  EXPECT_THROW(bn.forward(Tensor({1, 3, 1, 1})), ShapeError);  // one value per channel
  EXPECT_THROW(bn.backward(Tensor({2, 3, 3, 3})), std::logic_error);
  const Tensor x({2, 3, 3, 3});
  bn.forward(x);
  EXPECT_THROW(bn.backward(Tensor({2, 3, 3, 4})), ShapeError);
  try {
    bn.forward(Tensor({2, 5, 3, 3}));
    FAIL();
  } catch (const ShapeError& e) {
    EXPECT_NE(std::string(e.what()).find("(2, 5, 3, 3)"), std::string::npos) << e.what();
  }
  EXPECT_THROW(BatchNorm2d(0), std::invalid_argument);
}

}  // namespace
}  // namespace cullnet::nn
