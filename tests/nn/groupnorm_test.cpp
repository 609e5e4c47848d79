#include "nn/layers/groupnorm.h"

#include <gtest/gtest.h>
#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "nn/layers/activation.h"
#include "nn/layers/merge.h"
#include "nn/reference/groupnorm_ref.h"
#include "tests/nn/layer_test_util.h"

namespace cullnet::nn {
namespace {

using test::expect_close;
using test::expect_gradient;
using test::random_tensor;
using test::to_double;
using test::to_vector;

struct GnCase {
  const char* name;
  int64_t groups;
  Shape shape;  // (N, C, H, W)
};

// Every group holds at least 4 values: with 2, xhat = +-1 whatever x is, and dx is pure
// rounding noise (eps-sized), which no relative tolerance can judge.
const GnCase kCases[] = {
    {"G=2 odd 2x6x5x3", 2, {2, 6, 5, 3}},          {"G=3 odd 1x6x3x5", 3, {1, 6, 3, 5}},
    {"G=1 (layer norm) 2x4x3x3", 1, {2, 4, 3, 3}}, {"G=C (instance norm) 2x5x3x2", 5, {2, 5, 3, 2}},
    {"G=2 1x1 spatial 3x8x1x1", 2, {3, 8, 1, 1}},
};

// Above the OpenMP threshold (32768 elements): the fast path's three parallel phases.
const GnCase kLargeCases[] = {
    {"G=4 parallel 2x32x23x25", 4, {2, 32, 23, 25}},
    {"G=1 parallel 3x64x13x17", 1, {3, 64, 13, 17}},
    {"G=C parallel 2x40x21x21", 40, {2, 40, 21, 21}},
    {"G=64 4x4 spatial 6x512x4x4 (ResNet layer4)", 64, {6, 512, 4, 4}},
    {"G=3 1 sample 1x48x29x31", 3, {1, 48, 29, 31}},
};

// The fused epilogue's four forms: y = GN(x), ReLU(GN(x)), GN(x) + r, ReLU(GN(x) + r).
struct Epilogue {
  bool relu, residual;
  std::string str() const {
    return std::string(relu ? " relu" : "") + (residual ? " +r" : "") +
           (!relu && !residual ? " plain" : "");
  }
};
const Epilogue kEpilogues[] = {{false, false}, {true, false}, {false, true}, {true, true}};

void randomise(GroupNorm& gn, uint32_t seed) {
  gn.weight.value = random_tensor({gn.channels()}, seed, 0.5f, 1.5f);
  gn.bias.value = random_tensor({gn.channels()}, seed + 1, -0.5f, 0.5f);
}

// x with per-channel offsets, so that group means are far from 0 and channels differ.
Tensor input(const Shape& shape, uint32_t seed) {
  Tensor x = random_tensor(shape, seed);
  for (int64_t i = 0; i < x.numel(); ++i)
    x[i] += 0.3f * static_cast<float>((i / (shape[2] * shape[3])) % shape[1]);
  return x;
}

// Tolerance 2e-6 relative to the largest reference value: the reference sums in double,
// the fast path in float per channel row.
TEST(GroupNorm, FastMatchesReferenceOnShapeTable) {
  std::vector<GnCase> cases(std::begin(kCases), std::end(kCases));
  cases.insert(cases.end(), std::begin(kLargeCases), std::end(kLargeCases));
  for (const GnCase& c : cases) {
    GroupNorm fast(c.groups, c.shape[1]), ref(c.groups, c.shape[1]);
    randomise(fast, 11);
    randomise(ref, 11);
    ref.set_use_reference(true);
    const Tensor x = input(c.shape, 5), dy = random_tensor(c.shape, 6);
    expect_close(fast.forward(x), ref.forward(x), 2e-6, std::string(c.name) + " y");
    expect_close(fast.backward(dy), ref.backward(dy), 2e-6, std::string(c.name) + " dx");
    expect_close(fast.weight.grad, ref.weight.grad, 2e-6, std::string(c.name) + " dgamma");
    expect_close(fast.bias.grad, ref.bias.grad, 2e-6, std::string(c.name) + " dbeta");
  }
}

// Fast fused epilogue against the reference layer (plain GN loops + plain epilogue loops):
// y, dx, dgamma, dbeta and dL/dr on every shape x epilogue.
TEST(GroupNorm, FusedFastMatchesReferenceOnShapeTable) {
  std::vector<GnCase> cases(std::begin(kCases), std::end(kCases));
  cases.insert(cases.end(), std::begin(kLargeCases), std::end(kLargeCases));
  for (const GnCase& c : cases)
    for (const Epilogue& e : kEpilogues) {
      const std::string name = std::string(c.name) + e.str();
      GroupNorm fast(c.groups, c.shape[1]), ref(c.groups, c.shape[1]);
      for (GroupNorm* gn : {&fast, &ref}) {
        randomise(*gn, 41);
        gn->set_relu(e.relu);
      }
      ref.set_use_reference(true);
      const Tensor x = input(c.shape, 42), r = random_tensor(c.shape, 43),
                   dy = random_tensor(c.shape, 44);
      const Tensor& yf = e.residual ? fast.forward(x, r) : fast.forward(x);
      const Tensor& yr = e.residual ? ref.forward(x, r) : ref.forward(x);
      expect_close(yf, yr, 2e-6, name + " y");
      if (e.relu) {  // the mask is not trivial
        int64_t zeros = 0;
        for (int64_t i = 0; i < yr.numel(); ++i) zeros += yr[i] == 0.f;
        EXPECT_GT(zeros, yr.numel() / 10) << name;
        EXPECT_LT(zeros, yr.numel() * 9 / 10) << name;
      }
      expect_close(fast.backward(dy), ref.backward(dy), 2e-6, name + " dx");
      expect_close(fast.weight.grad, ref.weight.grad, 2e-6, name + " dgamma");
      expect_close(fast.bias.grad, ref.bias.grad, 2e-6, name + " dbeta");
      if (e.residual) {
        expect_close(fast.residual_grad(), ref.residual_grad(), 0.0, name + " dr");
      } else {
        EXPECT_THROW(fast.residual_grad(), std::logic_error) << name;
        EXPECT_THROW(ref.residual_grad(), std::logic_error) << name;
      }
    }
}

// The fast path splits work over whole groups when N*G balances the threads, else over
// rows (n, c): at 1, 2 and 3 threads the large cases take both splits (e.g. N*G = 3 and 8
// at 2 and 3 threads), and every split must match the reference.
TEST(GroupNorm, FusedFastMatchesReferenceAtEveryThreadCount) {
  const int saved = omp_get_max_threads();
  for (int threads : {1, 2, 3}) {
    omp_set_num_threads(threads);
    for (const GnCase& c : kLargeCases)
      for (const Epilogue& e : {kEpilogues[0], kEpilogues[3]}) {
        const std::string name =
            std::string(c.name) + e.str() + " threads " + std::to_string(threads);
        GroupNorm fast(c.groups, c.shape[1]), ref(c.groups, c.shape[1]);
        for (GroupNorm* gn : {&fast, &ref}) {
          randomise(*gn, 71);
          gn->set_relu(e.relu);
        }
        ref.set_use_reference(true);
        const Tensor x = input(c.shape, 72), r = random_tensor(c.shape, 73),
                     dy = random_tensor(c.shape, 74);
        expect_close(e.residual ? fast.forward(x, r) : fast.forward(x),
                     e.residual ? ref.forward(x, r) : ref.forward(x), 2e-6, name + " y");
        expect_close(fast.backward(dy), ref.backward(dy), 2e-6, name + " dx");
        expect_close(fast.weight.grad, ref.weight.grad, 2e-6, name + " dgamma");
        expect_close(fast.bias.grad, ref.bias.grad, 2e-6, name + " dbeta");
      }
  }
  omp_set_num_threads(saved);
}

// The fused layer against the composition it replaces: GroupNorm, then Add, then ReLU
// layers (fast paths), forward and every gradient (dL/dr is what Add hands the shortcut).
TEST(GroupNorm, FusedMatchesSeparateLayers) {
  for (const GnCase& c : kLargeCases)
    for (const Epilogue& e : kEpilogues) {
      const std::string name = std::string(c.name) + e.str();
      GroupNorm fused(c.groups, c.shape[1]), plain(c.groups, c.shape[1]);
      randomise(fused, 51);
      randomise(plain, 51);
      fused.set_relu(e.relu);
      Add add;
      ReLU relu;
      const Tensor x = input(c.shape, 52), r = random_tensor(c.shape, 53),
                   dy = random_tensor(c.shape, 54);
      const Tensor* y = &plain.forward(x);
      if (e.residual) y = &add.forward(*y, r);
      if (e.relu) y = &relu.forward(*y);
      expect_close(e.residual ? fused.forward(x, r) : fused.forward(x), *y, 1e-6, name + " y");
      const Tensor& g = e.relu ? relu.backward(dy) : dy;  // == dL/dr
      expect_close(fused.backward(dy), plain.backward(add.backward(g)), 1e-6, name + " dx");
      // dgamma and dbeta are float sums over N * H * W (1150 terms at 2x32x23x25) whose
      // terms cancel, summed in another order by each path: the portable sanitized build
      // (clang -O1, no AVX-512) differed by 1.06e-6 of the largest one, so 4e-6.
      expect_close(fused.weight.grad, plain.weight.grad, 4e-6, name + " dgamma");
      expect_close(fused.bias.grad, plain.bias.grad, 4e-6, name + " dbeta");
      if (e.residual) expect_close(fused.residual_grad(), g, 0.0, name + " dr");
    }
}

// L = sum(r * y): float backward (fast and reference paths) against central differences of
// the double reference forward.
TEST(GroupNorm, GradientCheck) {
  constexpr double kTol = 1e-5;
  for (const GnCase& c : kCases) {
    for (bool use_reference : {false, true}) {
      const std::string name =
          std::string("GroupNorm ") + c.name + (use_reference ? " [ref]" : " [fast]");
      GroupNorm gn(c.groups, c.shape[1]);
      randomise(gn, 21);
      gn.set_use_reference(use_reference);
      const Tensor x = input(c.shape, 22), r = random_tensor(c.shape, 23);
      gn.forward(x);
      const std::vector<float> dx = to_vector(gn.backward(r));

      const int64_t N = c.shape[0], C = c.shape[1], HW = c.shape[2] * c.shape[3], G = c.groups;
      const std::vector<float> rs = to_vector(r);
      std::vector<double> xd = to_double(x), gamma = to_double(gn.weight.value),
                          beta = to_double(gn.bias.value);
      auto loss = [&](const std::vector<double>& xv, const std::vector<double>& g,
                      const std::vector<double>& b) {
        std::vector<double> y(xv.size()), mean(N * G), inv_std(N * G);
        reference::groupnorm_forward(xv.data(), N, C, HW, G, g.data(), b.data(), 1e-5, y.data(),
                                     mean.data(), inv_std.data());
        return test::weighted_sum(y, rs);
      };
      expect_gradient(
          name + " dx", [&](const std::vector<double>& t) { return loss(t, gamma, beta); }, xd, dx,
          kTol);
      expect_gradient(
          name + " dgamma", [&](const std::vector<double>& t) { return loss(xd, t, beta); }, gamma,
          to_vector(gn.weight.grad), kTol);
      expect_gradient(
          name + " dbeta", [&](const std::vector<double>& t) { return loss(xd, gamma, t); }, beta,
          to_vector(gn.bias.grad), kTol);
    }
  }
}

// The fused op y = ReLU(GN(x) + r) (and its relu / residual subsets) in double: dx, dgamma,
// dbeta and dr of the float backward against central differences of the double reference
// (groupnorm_forward + groupnorm_epilogue_forward). A point is skipped when its +-h
// perturbation moves any pre-activation z = GN(x) + r across the ReLU kink at 0 (every z of
// a group depends on every x of it); the test checks that few points are skipped.
TEST(GroupNorm, FusedGradientCheck) {
  constexpr double kTol = 1e-5, kH = 1e-4;
  for (const GnCase& c : kCases)
    for (const Epilogue& e : kEpilogues) {
      if (!e.relu && !e.residual) continue;  // GradientCheck above
      for (bool use_reference : {false, true}) {
        const std::string name = std::string("GroupNorm fused ") + c.name + e.str() +
                                 (use_reference ? " [ref]" : " [fast]");
        GroupNorm gn(c.groups, c.shape[1]);
        randomise(gn, 61);
        gn.set_relu(e.relu);
        gn.set_use_reference(use_reference);
        const Tensor x = input(c.shape, 62), res = random_tensor(c.shape, 63),
                     w = random_tensor(c.shape, 64);
        if (e.residual)
          gn.forward(x, res);
        else
          gn.forward(x);
        const std::vector<float> dx = to_vector(gn.backward(w));
        const std::vector<float> dr = e.residual ? to_vector(gn.residual_grad()) : dx;

        const int64_t N = c.shape[0], C = c.shape[1], HW = c.shape[2] * c.shape[3], G = c.groups;
        const std::vector<float> ws = to_vector(w);
        // Inputs of the double function, in one struct so that each check varies one.
        struct Args {
          std::vector<double> x, gamma, beta, r;
        };
        const Args base{to_double(x), to_double(gn.weight.value), to_double(gn.bias.value),
                        to_double(res)};
        // z = GN(x) + r, before the ReLU.
        auto pre_activation = [&](const Args& a) {
          std::vector<double> z(a.x.size()), mean(N * G), inv_std(N * G);
          reference::groupnorm_forward(a.x.data(), N, C, HW, G, a.gamma.data(), a.beta.data(), 1e-5,
                                       z.data(), mean.data(), inv_std.data());
          reference::groupnorm_epilogue_forward(e.residual ? a.r.data() : nullptr, false,
                                                static_cast<int64_t>(z.size()), z.data());
          return z;
        };
        auto loss = [&](const Args& a) {
          std::vector<double> y = pre_activation(a);
          if (e.relu)
            for (double& v : y) v = std::max(v, 0.0);
          return test::weighted_sum(y, ws);
        };
        size_t points = 0, skipped = 0;
        // member: which input of Args is perturbed.
        auto check = [&](const std::string& what, std::vector<double> Args::*member,
                         const std::vector<float>& analytic) {
          auto f = [&](const std::vector<double>& t) {
            Args a = base;
            a.*member = t;
            return loss(a);
          };
          auto kink = [&](size_t i) {
            if (!e.relu) return false;
            Args plus = base, minus = base;
            (plus.*member)[i] += kH;
            (minus.*member)[i] -= kH;
            const std::vector<double> zp = pre_activation(plus), zm = pre_activation(minus);
            ++points;
            for (size_t j = 0; j < zp.size(); ++j)
              if ((zp[j] > 0) != (zm[j] > 0)) return ++skipped, true;
            return false;
          };
          expect_gradient(name + what, f, base.*member, analytic, kTol, kink);
        };
        check(" dx", &Args::x, dx);
        check(" dgamma", &Args::gamma, to_vector(gn.weight.grad));
        check(" dbeta", &Args::beta, to_vector(gn.bias.grad));
        if (e.residual) check(" dr", &Args::r, dr);
        if (e.relu)
          std::printf("[gradcheck] %s: %zu of %zu points at the kink\n", name.c_str(), skipped,
                      points);
        EXPECT_LE(skipped * 10, points)
            << name << ": " << skipped << " of " << points << " points skipped at the ReLU kink";
      }
    }
}

// x: (2, 4, 1, 2), 2 groups of 2 channels. Sample 0: group 0 holds 1, 3, 5, 7 (mean 4,
// var (9 + 1 + 1 + 9) / 4 = 5), group 1 holds 2, 2, 2, 2 (mean 2, var 0). Sample 1: group 0
// holds 0, 0, 4, 4 (mean 2, var 4), group 1 holds -1, 1, -1, 1 (mean 0, var 1).
TEST(GroupNorm, StatisticsByHandSameInTrainingAndInference) {
  Tensor x({2, 4, 1, 2});
  const float v[16] = {1, 3, 5, 7, 2, 2, 2, 2, 0, 0, 4, 4, -1, 1, -1, 1};
  std::copy(v, v + 16, x.data());
  for (bool use_reference : {false, true})
    for (bool training : {true, false}) {
      GroupNorm gn(2, 4);
      gn.set_use_reference(use_reference);
      gn.set_training(training);
      gn.weight.value[1] = 2.f;  // channel 1: gamma 2
      gn.bias.value[2] = 0.5f;   // channel 2: beta 0.5
      const Tensor& y = gn.forward(x);
      const float e = 1e-5f;
      EXPECT_NEAR(y.at(0, 0, 0, 0), (1 - 4) / std::sqrt(5 + e), 1e-6);
      EXPECT_NEAR(y.at(0, 1, 0, 1), 2 * (7 - 4) / std::sqrt(5 + e), 1e-6);
      EXPECT_NEAR(y.at(0, 2, 0, 0), 0.5f, 1e-6);  // zero variance: xhat = 0
      EXPECT_NEAR(y.at(1, 1, 0, 0), 2 * (4 - 2) / std::sqrt(4 + e), 1e-6);
      EXPECT_NEAR(y.at(1, 2, 0, 1), 1 / std::sqrt(1 + e) + 0.5f, 1e-6);
      EXPECT_NEAR(y.at(1, 3, 0, 0), -1 / std::sqrt(1 + e), 1e-6);
    }
}

TEST(GroupNorm, WithChannelsPerGroupAndInvalidGroupings) {
  const GroupNorm gn = GroupNorm::with_channels_per_group(16, 64);
  EXPECT_EQ(gn.groups(), 4);
  EXPECT_EQ(gn.channels(), 64);
  try {
    GroupNorm bad(3, 64);
    FAIL() << "64 channels in 3 groups accepted";
  } catch (const std::invalid_argument& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("64"), std::string::npos) << m;
    EXPECT_NE(m.find("3"), std::string::npos) << m;
  }
  try {
    GroupNorm::with_channels_per_group(5, 12);
    FAIL() << "12 channels in groups of 5 accepted";
  } catch (const std::invalid_argument& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("12"), std::string::npos) << m;
    EXPECT_NE(m.find("5"), std::string::npos) << m;
  }
  EXPECT_THROW(GroupNorm(0, 4), std::invalid_argument);
}

TEST(GroupNorm, BackwardOverwritesDxAndAccumulatesParameterGradients) {
  GroupNorm gn(2, 4);
  const Tensor x = input({2, 4, 3, 3}, 31), dy = random_tensor({2, 4, 3, 3}, 32);
  gn.forward(x);
  const Tensor dx1 = gn.backward(dy);
  const Tensor g1 = gn.weight.grad, b1 = gn.bias.grad;
  const Tensor& dx2 = gn.backward(dy);
  for (int64_t i = 0; i < dx1.numel(); ++i) EXPECT_EQ(dx2[i], dx1[i]);
  for (int64_t c = 0; c < 4; ++c) {
    EXPECT_NEAR(gn.weight.grad[c], 2 * g1[c], 1e-6);
    EXPECT_NEAR(gn.bias.grad[c], 2 * b1[c], 1e-6);
  }
  std::vector<NamedTensor> t;
  gn.collect("gn.", t);
  ASSERT_EQ(t.size(), 2u);
  EXPECT_EQ(t[0].name, "gn.weight");
  EXPECT_EQ(t[1].name, "gn.bias");
  EXPECT_EQ(t[1].param, &gn.bias);
}

TEST(GroupNorm, ShapeErrors) {
  GroupNorm gn(2, 4);
  EXPECT_THROW(gn.forward(Tensor({2, 6, 3, 3})), ShapeError);
  EXPECT_THROW(gn.forward(Tensor({2, 4})), ShapeError);
  EXPECT_THROW(gn.backward(Tensor({2, 4, 3, 3})), std::logic_error);
  const Tensor x({2, 4, 3, 3});
  gn.forward(x);
  EXPECT_THROW(gn.backward(Tensor({1, 4, 3, 3})), ShapeError);
  EXPECT_THROW(gn.forward(x, Tensor({2, 4, 3, 2})), ShapeError);
  gn.backward(x);
  EXPECT_THROW(gn.residual_grad(), std::logic_error);  // last forward had no residual
}

}  // namespace
}  // namespace cullnet::nn
