#include "nn/layers/merge.h"

#include <gtest/gtest.h>

#include "nn/reference/merge_ref.h"
#include "tests/nn/layer_test_util.h"

namespace cullnet::nn {
namespace {

using test::expect_close;
using test::expect_gradient;
using test::random_tensor;
using test::to_double;
using test::to_vector;

const Shape kAddShapes[] = {{2, 3, 5, 7}, {1, 1, 1, 1}, {3, 17}, {2, 16, 33, 31}};

TEST(Add, FastMatchesReferenceOnShapeTable) {
  for (const Shape& s : kAddShapes) {
    Add fast, ref;
    ref.set_use_reference(true);
    const Tensor a = random_tensor(s, 1), b = random_tensor(s, 2);
    expect_close(fast.forward(a, b), ref.forward(a, b), 0.0, "Add " + s.str());
  }
}

// d/da and d/db of L = sum(r * (a + b)) are both r; backward hands dy itself to both.
TEST(Add, GradientCheck) {
  constexpr double kTol = 1e-6;
  for (int si = 0; si < 3; ++si) {
    const Shape& s = kAddShapes[si];
    for (bool use_reference : {false, true}) {
      const std::string what = "Add " + s.str() + (use_reference ? " [ref]" : " [fast]");
      Add add;
      add.set_use_reference(use_reference);
      const Tensor a = random_tensor(s, 3), b = random_tensor(s, 4), r = random_tensor(s, 5);
      add.forward(a, b);
      const Tensor& g = add.backward(r);
      EXPECT_EQ(&g, &r);
      const std::vector<float> rs = to_vector(r), grad = to_vector(g);
      const std::vector<double> ad = to_double(a), bd = to_double(b);
      auto loss = [&](const std::vector<double>& av, const std::vector<double>& bv) {
        std::vector<double> y(av.size());
        reference::add_forward(av.data(), bv.data(), static_cast<int64_t>(av.size()), y.data());
        return test::weighted_sum(y, rs);
      };
      expect_gradient(
          what + " da", [&](const std::vector<double>& t) { return loss(t, bd); }, ad, grad, kTol);
      expect_gradient(
          what + " db", [&](const std::vector<double>& t) { return loss(ad, t); }, bd, grad, kTol);
    }
  }
}

struct ConcatCase {
  Shape a, b;
};

const ConcatCase kConcatCases[] = {
    {{2, 3, 5, 7}, {2, 4, 5, 7}},
    {{1, 1, 1, 1}, {1, 2, 1, 1}},
    {{3, 2, 4, 3}, {3, 1, 4, 3}},
    {{2, 128, 13, 13}, {2, 256, 13, 13}},  // YOLOv3 route, above the OpenMP threshold
};

TEST(Concat, FastMatchesReferenceOnShapeTable) {
  for (const ConcatCase& c : kConcatCases) {
    Concat fast, ref;
    ref.set_use_reference(true);
    const Tensor a = random_tensor(c.a, 1), b = random_tensor(c.b, 2);
    const Tensor& y = fast.forward(a, b);
    EXPECT_EQ(y.shape(), Shape({c.a[0], c.a[1] + c.b[1], c.a[2], c.a[3]}));
    expect_close(y, ref.forward(a, b), 0.0, "Concat " + c.a.str() + " " + c.b.str() + " y");
    const Tensor dy = random_tensor(y.shape(), 3);
    Tensor da_f, db_f, da_r, db_r;
    fast.backward(dy, da_f, db_f);
    ref.backward(dy, da_r, db_r);
    expect_close(da_f, da_r, 0.0, "Concat da");
    expect_close(db_f, db_r, 0.0, "Concat db");
    EXPECT_EQ(da_f.shape(), c.a);
    EXPECT_EQ(db_f.shape(), c.b);
  }
}

TEST(Concat, ChannelOrderByHand) {
  Tensor a({1, 1, 1, 2}), b({1, 2, 1, 2});
  a[0] = 1, a[1] = 2;
  b[0] = 3, b[1] = 4, b[2] = 5, b[3] = 6;
  Concat cat;
  const Tensor& y = cat.forward(a, b);
  for (int i = 0; i < 6; ++i) EXPECT_EQ(y[i], static_cast<float>(i + 1));
}

TEST(Concat, GradientCheck) {
  constexpr double kTol = 1e-6;
  for (int ci = 0; ci < 3; ++ci) {
    const ConcatCase& c = kConcatCases[ci];
    for (bool use_reference : {false, true}) {
      const std::string what =
          "Concat " + c.a.str() + " ++ " + c.b.str() + (use_reference ? " [ref]" : " [fast]");
      Concat cat;
      cat.set_use_reference(use_reference);
      const Tensor a = random_tensor(c.a, 3), b = random_tensor(c.b, 4);
      const Tensor& y = cat.forward(a, b);
      const Tensor r = random_tensor(y.shape(), 5);
      Tensor da, db;
      cat.backward(r, da, db);
      const std::vector<float> rs = to_vector(r);
      const std::vector<double> ad = to_double(a), bd = to_double(b);
      const int64_t N = c.a[0], Ca = c.a[1], Cb = c.b[1], HW = c.a[2] * c.a[3];
      auto loss = [&](const std::vector<double>& av, const std::vector<double>& bv) {
        std::vector<double> yv(rs.size());
        reference::concat_forward(av.data(), bv.data(), N, Ca, Cb, HW, yv.data());
        return test::weighted_sum(yv, rs);
      };
      expect_gradient(
          what + " da", [&](const std::vector<double>& t) { return loss(t, bd); }, ad,
          to_vector(da), kTol);
      expect_gradient(
          what + " db", [&](const std::vector<double>& t) { return loss(ad, t); }, bd,
          to_vector(db), kTol);
    }
  }
}

TEST(Merge, ShapeErrors) {
  Add add;
  EXPECT_THROW(add.forward(Tensor({2, 3, 4, 4}), Tensor({2, 3, 4, 5})), ShapeError);
  Concat cat;
  EXPECT_THROW(cat.forward(Tensor({2, 3, 4, 4}), Tensor({2, 3, 4, 5})), ShapeError);
  EXPECT_THROW(cat.forward(Tensor({1, 3, 4, 4}), Tensor({2, 3, 4, 4})), ShapeError);
  EXPECT_THROW(cat.forward(Tensor({3, 4, 4}), Tensor({2, 3, 4, 4})), ShapeError);
  Tensor da, db;
  EXPECT_THROW(cat.backward(Tensor({1, 3, 2, 2}), da, db), std::logic_error);
  cat.forward(Tensor({1, 1, 2, 2}), Tensor({1, 2, 2, 2}));
  EXPECT_THROW(cat.backward(Tensor({1, 2, 2, 2}), da, db), ShapeError);
}

}  // namespace
}  // namespace cullnet::nn
