// Correlation coefficients for the paper's Figure 1 (how well a confidence predicts the
// true calibrated confidence).
#pragma once

#include <vector>

namespace cullnet::pipeline {

// Pearson's r = cov(x, y) / (sd(x) sd(y)). NaN when n < 2 or either side is constant.
// Throws std::invalid_argument when the sizes differ.
double pearson(const std::vector<double>& x, const std::vector<double>& y);

// Spearman's rho: Pearson's r of the ranks, ties given their average rank.
double spearman(const std::vector<double>& x, const std::vector<double>& y);

// 1-based ranks with ties averaged (exposed for tests).
std::vector<double> average_ranks(const std::vector<double>& x);

}  // namespace cullnet::pipeline
