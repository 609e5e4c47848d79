#include "pipeline/detection.h"

#include <gtest/gtest.h>

#include <cmath>

namespace cullnet::pipeline {
namespace {

TEST(Detection, SharesAtTheThresholdAndTheBestOne) {
  const double nan = std::nan("");
  // With the object: 0.9, 0.7, 0.4 and one image without a pose; without it: 0.5, 0.2, 0.1.
  const std::vector<double> present = {0.9, 0.7, 0.4, nan}, absent = {0.5, 0.2, 0.1};
  const DetectionSummary d = summarize_detection(present, absent, 0.3);
  EXPECT_EQ(d.present, 4u);
  EXPECT_EQ(d.present_found, 3u);  // 0.9, 0.7, 0.4
  EXPECT_EQ(d.absent, 3u);
  EXPECT_EQ(d.absent_rejected, 2u);  // 0.2, 0.1
  EXPECT_DOUBLE_EQ(d.found_share(), 0.75);
  ASSERT_TRUE(d.has_best);
  // t = 0.7 reports 2 of 4 and rejects 3 of 3 (0.75); t = 0.4: 3 of 4 and 2 of 3 (0.708);
  // t = 0.9: 1 of 4 and 3 of 3 (0.625).
  EXPECT_DOUBLE_EQ(d.best_threshold, 0.7);
  EXPECT_DOUBLE_EQ(d.best_balanced_accuracy, 0.75);
  // A threshold exactly at a score reports it.
  EXPECT_EQ(summarize_detection(present, absent, 0.4).present_found, 3u);
  // Nothing absent: no best threshold.
  EXPECT_FALSE(summarize_detection(present, {}, 0.3).has_best);
  const auto j = detection_json(d);
  EXPECT_EQ(j["found"], 3);
  EXPECT_EQ(j["not_found"], 2);
  EXPECT_DOUBLE_EQ(j["best_threshold"].get<double>(), 0.7);
  EXPECT_NE(
      detection_markdown(d, "CullNet's confidence").find("| 7 | 4 | 3 (75.0 %) | 3 | 2 (66.7 %) |"),
      std::string::npos);
}

// Every score above every absent one: a threshold separates them completely.
TEST(Detection, SeparableScoresGiveFullBalancedAccuracy) {
  const DetectionSummary d = summarize_detection({0.8, 0.6}, {0.3, 0.5}, 0);
  EXPECT_DOUBLE_EQ(d.best_balanced_accuracy, 1.0);
  EXPECT_DOUBLE_EQ(d.best_threshold, 0.6);
  EXPECT_EQ(d.absent_rejected, 0u);  // threshold 0 reports everything
}

}  // namespace
}  // namespace cullnet::pipeline
