#include "nn/tensor.h"

#include <gtest/gtest.h>

#include <cstdint>

namespace cullnet::nn {
namespace {

TEST(Tensor, ShapeNumelAndIndexingAreNchwWithWFastest) {
  Tensor t({2, 3, 4, 5});
  EXPECT_EQ(t.numel(), 120);
  EXPECT_EQ(t.n(), 2);
  EXPECT_EQ(t.c(), 3);
  EXPECT_EQ(t.h(), 4);
  EXPECT_EQ(t.w(), 5);
  t.at(1, 2, 3, 4) = 7.f;
  EXPECT_EQ(t[((1 * 3 + 2) * 4 + 3) * 5 + 4], 7.f);
  EXPECT_EQ(t.shape().str(), "(2, 3, 4, 5)");
}

TEST(Tensor, NewTensorIsZeroAndAligned) {
  Tensor t({3, 17});
  for (int64_t i = 0; i < t.numel(); ++i) EXPECT_EQ(t[i], 0.f);
  EXPECT_EQ(reinterpret_cast<uintptr_t>(t.data()) % 64, 0u);
  Tensor big({1, 64, 208, 208});  // > 2 MiB: huge-page aligned
  EXPECT_EQ(reinterpret_cast<uintptr_t>(big.data()) % (2u << 20), 0u);
}

TEST(Tensor, ResizeKeepsBufferWhenItFits) {
  Tensor t({4, 100});
  const float* before = t.data();
  t.resize({2, 100});
  EXPECT_EQ(t.data(), before);
  t.resize({4, 100});
  EXPECT_EQ(t.data(), before);
  t.resize({8, 100});
  EXPECT_NE(t.numel(), 400);
}

TEST(Tensor, CopyIsDeepMoveIsCheap) {
  Tensor a({3});
  a.fill(2.f);
  Tensor b = a;
  b[0] = 5.f;
  EXPECT_EQ(a[0], 2.f);
  const float* p = b.data();
  Tensor c = std::move(b);
  EXPECT_EQ(c.data(), p);
  EXPECT_TRUE(b.empty());
}

TEST(Tensor, ShapeErrorsNameBothShapes) {
  Tensor a({2, 3}), b({3, 2});
  try {
    require_same_shape(a, b, "Add");
    FAIL() << "no throw";
  } catch (const ShapeError& e) {
    EXPECT_NE(std::string(e.what()).find("(2, 3)"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("(3, 2)"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("Add"), std::string::npos);
  }
  EXPECT_THROW(a.n(), ShapeError);
  EXPECT_THROW(Shape({1, 2, 3, 4, 5}), ShapeError);
  EXPECT_THROW(Shape({-1}), ShapeError);
  EXPECT_THROW(a.dim(2), ShapeError);
}

}  // namespace
}  // namespace cullnet::nn
