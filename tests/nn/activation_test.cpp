#include "nn/layers/activation.h"

#include <gtest/gtest.h>

#include <cmath>
#include <memory>

#include "nn/reference/activation_ref.h"
#include "tests/nn/layer_test_util.h"

namespace cullnet::nn {
namespace {

using test::expect_close;
using test::expect_gradient;
using test::random_tensor;
using test::to_double;
using test::to_vector;

enum class Kind { kReLU, kLeakyReLU, kSigmoid };

const char* name_of(Kind k) {
  return k == Kind::kReLU ? "ReLU" : k == Kind::kLeakyReLU ? "LeakyReLU" : "Sigmoid";
}

std::unique_ptr<Layer> make(Kind k, bool use_reference) {
  switch (k) {
    case Kind::kReLU: {
      auto l = std::make_unique<ReLU>();
      l->set_use_reference(use_reference);
      return l;
    }
    case Kind::kLeakyReLU: {
      auto l = std::make_unique<LeakyReLU>(0.1f);
      l->set_use_reference(use_reference);
      return l;
    }
    case Kind::kSigmoid: {
      auto l = std::make_unique<Sigmoid>();
      l->set_use_reference(use_reference);
      return l;
    }
  }
  return nullptr;
}

// The double forward the gradient check differentiates.
std::vector<double> reference_forward(Kind k, const std::vector<double>& x) {
  std::vector<double> y(x.size());
  const int64_t n = static_cast<int64_t>(x.size());
  if (k == Kind::kReLU) reference::relu_forward(x.data(), n, y.data());
  if (k == Kind::kLeakyReLU) reference::leaky_relu_forward(x.data(), n, 0.1, y.data());
  if (k == Kind::kSigmoid) reference::sigmoid_forward(x.data(), n, y.data());
  return y;
}

const Kind kKinds[] = {Kind::kReLU, Kind::kLeakyReLU, Kind::kSigmoid};
// Odd sizes, rank 2 and 4, 1x1 spatial, one size above the OpenMP threshold (with a tail
// that is not a multiple of the vector width).
const Shape kShapes[] = {{2, 3, 5, 7}, {1, 1, 1, 1}, {4, 3, 1, 1}, {3, 17}, {2, 16, 33, 31}};

// ReLU and LeakyReLU must match the reference exactly; Sigmoid (Eigen's vectorised
// logistic vs std::exp) within 1e-6 relative to the largest value, which is <= 1.
TEST(Activation, FastMatchesReferenceOnShapeTable) {
  for (Kind k : kKinds)
    for (const Shape& s : kShapes) {
      const std::string what = std::string(name_of(k)) + " " + s.str();
      auto fast = make(k, false), ref = make(k, true);
      const Tensor x = random_tensor(s, 3, -12.f, 12.f), dy = random_tensor(s, 4);
      const double tol = k == Kind::kSigmoid ? 1e-6 : 0.0;
      expect_close(fast->forward(x), ref->forward(x), tol, what + " y");
      expect_close(fast->backward(dy), ref->backward(dy), tol, what + " dx");
    }
}

// Float backward against central differences of the double reference, skipping inputs
// within 10h of the kink at 0 (ReLU, LeakyReLU), where the difference quotient straddles it.
TEST(Activation, GradientCheck) {
  constexpr double kTol = 1e-6;
  constexpr double kKinkMargin = 1e-3;  // 10 h
  const Shape shapes[] = {{2, 3, 5, 7}, {3, 17}};
  for (Kind k : kKinds)
    for (const Shape& s : shapes)
      for (bool use_reference : {false, true}) {
        const std::string what =
            std::string(name_of(k)) + " " + s.str() + (use_reference ? " [ref]" : " [fast]");
        auto layer = make(k, use_reference);
        Tensor x = random_tensor(s, 7, -3.f, 3.f);
        x[1] = 0.f;  // a kink point the check has to skip
        const Tensor r = random_tensor(s, 8);
        layer->forward(x);
        const std::vector<float> dx = to_vector(layer->backward(r));
        const std::vector<float> rs = to_vector(r);
        const std::vector<double> xd = to_double(x);
        size_t skipped = 0;
        auto skip = [&](size_t i) {
          const bool kink = k != Kind::kSigmoid && std::abs(xd[i]) < kKinkMargin;
          skipped += kink;
          return kink;
        };
        expect_gradient(
            what + " dx",
            [&](const std::vector<double>& t) {
              return test::weighted_sum(reference_forward(k, t), rs);
            },
            xd, dx, kTol, skip);
        EXPECT_LT(skipped, xd.size() / 10) << what;
        if (k != Kind::kSigmoid) {
          EXPECT_GE(skipped, 1u) << what;
        }
      }
}

// At the kink, the gradient is PyTorch's: ReLU passes nothing at x = 0, LeakyReLU the slope.
TEST(Activation, GradientAtZeroAndSaturation) {
  Tensor x({4});
  x[0] = 0.f;
  x[1] = -0.f;
  x[2] = 40.f;
  x[3] = -40.f;
  Tensor dy({4});
  dy.fill(2.f);
  for (bool use_reference : {false, true}) {
    ReLU relu;
    LeakyReLU leaky(0.1f);
    Sigmoid sigmoid;
    relu.set_use_reference(use_reference);
    leaky.set_use_reference(use_reference);
    sigmoid.set_use_reference(use_reference);
    relu.forward(x);
    leaky.forward(x);
    const Tensor& s = sigmoid.forward(x);
    EXPECT_EQ(relu.backward(dy)[0], 0.f);
    EXPECT_EQ(relu.backward(dy)[2], 2.f);
    EXPECT_FLOAT_EQ(leaky.backward(dy)[0], 0.2f);
    EXPECT_FLOAT_EQ(leaky.backward(dy)[1], 0.2f);
    EXPECT_EQ(s[0], 0.5f);
    EXPECT_EQ(s[2], 1.f);
    EXPECT_GE(s[3], 0.f);
    EXPECT_LT(s[3], 1e-17f);
    const Tensor& ds = sigmoid.backward(dy);
    EXPECT_FLOAT_EQ(ds[0], 0.5f);
    EXPECT_TRUE(std::isfinite(ds[3]));
  }
}

TEST(Activation, ShapeErrors) {
  for (Kind k : kKinds) {
    auto layer = make(k, false);
    EXPECT_THROW(layer->backward(Tensor({2, 3})), std::logic_error) << name_of(k);
    const Tensor x({2, 3});
    layer->forward(x);
    EXPECT_THROW(layer->backward(Tensor({3, 2})), ShapeError) << name_of(k);
  }
}

}  // namespace
}  // namespace cullnet::nn
