#include "pipeline/correlation.h"

#include <gtest/gtest.h>

#include <cmath>

namespace cullnet::pipeline {
namespace {

TEST(Correlation, PearsonOfALinearRelationIsOne) {
  const std::vector<double> x = {1, 2, 3, 4, 5};
  std::vector<double> y;
  for (double v : x) y.push_back(3 * v - 2);
  EXPECT_NEAR(pearson(x, y), 1.0, 1e-12);
  for (double& v : y) v = -v;
  EXPECT_NEAR(pearson(x, y), -1.0, 1e-12);
}

TEST(Correlation, PearsonHandComputed) {
  // x = (1, 2, 3), y = (1, 3, 2): cov = 0.5 * 2 / 3 ... r = 0.5 exactly.
  EXPECT_NEAR(pearson({1, 2, 3}, {1, 3, 2}), 0.5, 1e-12);
}

TEST(Correlation, SpearmanIsRankBased) {
  // Monotone but non-linear: Spearman 1, Pearson below 1.
  const std::vector<double> x = {0.1, 0.2, 0.3, 0.4, 2.0};
  const std::vector<double> y = {1, 4, 9, 16, 1000};
  EXPECT_NEAR(spearman(x, y), 1.0, 1e-12);
  EXPECT_LT(pearson(x, y), 0.999);
}

TEST(Correlation, TiesGetTheAverageRank) {
  const auto r = average_ranks({10, 20, 20, 5});
  ASSERT_EQ(r.size(), 4u);
  EXPECT_DOUBLE_EQ(r[0], 2.0);
  EXPECT_DOUBLE_EQ(r[1], 3.5);
  EXPECT_DOUBLE_EQ(r[2], 3.5);
  EXPECT_DOUBLE_EQ(r[3], 1.0);
}

TEST(Correlation, DegenerateInput) {
  EXPECT_TRUE(std::isnan(pearson({1}, {2})));
  EXPECT_TRUE(std::isnan(pearson({1, 1, 1}, {1, 2, 3})));
  EXPECT_THROW(pearson({1, 2}, {1}), std::invalid_argument);
  EXPECT_THROW(spearman({1, 2}, {1}), std::invalid_argument);
}

}  // namespace
}  // namespace cullnet::pipeline
