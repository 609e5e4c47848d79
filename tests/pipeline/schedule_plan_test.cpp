#include "pipeline/schedule_plan.h"

#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>

#include "nn/io/tensor_file.h"
#include "pipeline/checkpoint.h"

namespace cullnet::pipeline {
namespace {

TEST(SchedulePlan, EpochPlanCountsIterations) {
  const SchedulePlan p = epoch_plan(100, 90, 10, {45, 67});
  EXPECT_EQ(p.iterations, 9000);
  EXPECT_EQ(p.stage2_iteration, 1000);
  EXPECT_EQ(p.lr_steps, (std::vector<int64_t>{4500, 6700}));
  EXPECT_FALSE(p.scaled);
  // Steps outside the run are dropped; duplicates merged; not staged: -1.
  const SchedulePlan q = epoch_plan(10, 5, -1, {3, 3, 9});
  EXPECT_EQ(q.stage2_iteration, -1);
  EXPECT_EQ(q.lr_steps, (std::vector<int64_t>{30}));
  EXPECT_THROW(epoch_plan(0, 5, 1, {}), std::invalid_argument);
}

TEST(SchedulePlan, FitsTheBudgetKeepingFractions) {
  const SchedulePlan full = epoch_plan(100, 90, 10, {45, 67});
  // 30 steps done, 2 steps/s, 1000 s left, margin 0.95: 30 + 1900 = 1930 steps.
  const SchedulePlan p = fit_plan(full, 30, 2.0, 1000, 0.95);
  EXPECT_TRUE(p.scaled);
  EXPECT_EQ(p.iterations, 1930);
  const double f = 1930.0 / 9000.0;
  EXPECT_EQ(p.stage2_iteration, std::llround(1000 * f));
  ASSERT_EQ(p.lr_steps.size(), 2u);
  EXPECT_EQ(p.lr_steps[0], std::llround(4500 * f));
  EXPECT_EQ(p.lr_steps[1], std::llround(6700 * f));
  EXPECT_NE(p.describe().find("1930 iterations"), std::string::npos);
}

TEST(SchedulePlan, KeepsTheEpochScheduleWhenItFits) {
  const SchedulePlan full = epoch_plan(10, 4, 1, {2, 3});
  const SchedulePlan p = fit_plan(full, 30, 100.0, 1000);
  EXPECT_FALSE(p.scaled);
  EXPECT_EQ(p.iterations, full.iterations);
  EXPECT_EQ(p.lr_steps, full.lr_steps);
}

TEST(SchedulePlan, NeverPlacesASwitchInsideTheWarmup) {
  // So little time that every switch would fall before the 30 steps already taken.
  const SchedulePlan full = epoch_plan(100, 10, 1, {5, 8});
  const SchedulePlan p = fit_plan(full, 30, 1.0, 2, 1.0);
  EXPECT_EQ(p.iterations, 32);
  EXPECT_GE(p.stage2_iteration, 30);
  for (int64_t s : p.lr_steps) {
    EXPECT_GE(s, 30);
    EXPECT_LT(s, p.iterations);
  }
  EXPECT_THROW(fit_plan(full, 30, 0.0, 100), std::invalid_argument);
}

TEST(SchedulePlan, RefitMovesOnlyTheSwitchesNotYetReached) {
  const SchedulePlan full = epoch_plan(100, 100, 10, {50, 75});  // 10000 steps
  SchedulePlan p = fit_plan(full, 30, 1.0, 4000, 1.0);           // 4030: 403, 2015, 3022
  ASSERT_EQ(p.iterations, 4030);
  ASSERT_EQ(p.lr_steps, (std::vector<int64_t>{2015, 3023}));
  // At step 2500 the machine is twice as fast, 1000 s left: 4500 steps in all. Stage 2 and
  // the first lr step have been passed and stay; the second moves to 75 % of 4500.
  const SchedulePlan q = refit_plan(p, full, 2500, 2.0, 1000, 1.0);
  EXPECT_EQ(q.iterations, 4500);
  EXPECT_EQ(q.stage2_iteration, p.stage2_iteration);
  EXPECT_EQ(q.lr_steps, (std::vector<int64_t>{2015, 3375}));
  EXPECT_TRUE(q.scaled);
  // Slower instead: 2500 + 0.5 * 400 = 2700 steps; the second step's new place (2025) has
  // passed, so it takes effect now.
  const SchedulePlan r = refit_plan(p, full, 2500, 0.5, 400, 1.0);
  EXPECT_EQ(r.iterations, 2700);
  EXPECT_EQ(r.lr_steps, (std::vector<int64_t>{2015, 2500}));
  // Fast enough for everything: back to the epoch schedule's total, not beyond.
  const SchedulePlan u = refit_plan(p, full, 2500, 100.0, 1000, 1.0);
  EXPECT_EQ(u.iterations, 10000);
  EXPECT_FALSE(u.scaled);
  EXPECT_EQ(u.lr_steps, (std::vector<int64_t>{2015, 7500}));
}

TEST(SchedulePlan, RoundTripsThroughCheckpointMetadata) {
  TrainCounters c;
  c.kind = "kpn";
  c.seed = 3;
  c.plan = fit_plan(epoch_plan(100, 90, 10, {45, 67}), 30, 2.0, 1000);
  nn::TensorFile f;
  write_counters(f, c);
  const TrainCounters r = read_counters(f, "mem", "kpn");
  EXPECT_EQ(r.plan.iterations, c.plan.iterations);
  EXPECT_EQ(r.plan.stage2_iteration, c.plan.stage2_iteration);
  EXPECT_EQ(r.plan.lr_steps, c.plan.lr_steps);
  EXPECT_TRUE(r.plan.scaled);
  f.metadata["train/plan_lr_steps"] = "900,800";
  EXPECT_THROW(read_counters(f, "mem", "kpn"), nn::FormatError);
  // A checkpoint without a plan reads as an empty plan.
  TrainCounters none;
  none.kind = "kpn";
  nn::TensorFile g;
  write_counters(g, none);
  EXPECT_TRUE(read_counters(g, "mem", "kpn").plan.empty());
}

}  // namespace
}  // namespace cullnet::pipeline
