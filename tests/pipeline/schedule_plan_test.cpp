#include "pipeline/schedule_plan.h"

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <stdexcept>
#include <vector>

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

// The budget bookkeeping on a made-up clock: steps 5-30 time the warm-up (25 steps in
// 5 s: 5 it/s), the plan fits 1000 - 8 s at it; a refit 30 s later uses the rate since
// step 5; the hard stop only counts once a plan exists.
TEST(BudgetFitter, WarmupFitsThenRefitsWithTheRateSinceTheWarmup) {
  using Clock = BudgetFitter::Clock;
  using Fit = BudgetFitter::Fit;
  const Clock::time_point t0{};
  auto at = [&](double s) {
    return t0 + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
  };
  auto one_rank = [](std::vector<double>&) {};
  const SchedulePlan full = epoch_plan(100, 100, 10, {50, 75});  // 10000 iterations
  SchedulePlan plan = full;
  BudgetFitter b(1000, t0, SchedulePlan{}, 0, WarmupWindow{5, 25});
  b.start_steps(at(2));
  EXPECT_FALSE(b.spent(at(5000)));  // no plan yet
  for (int it = 1; it < 30; ++it)
    ASSERT_EQ(b.after_step(it, at(3 + (it - 5) * 0.2), full, plan, one_rank), Fit::kNone) << it;
  ASSERT_EQ(b.after_step(30, at(8), full, plan, one_rank), Fit::kFirst);
  EXPECT_DOUBLE_EQ(b.rate(), 5.0);
  EXPECT_EQ(plan.iterations, 4742);  // 30 + 5 x 992 x 0.95
  EXPECT_TRUE(plan.scaled);
  EXPECT_EQ(plan.stage2_iteration, 474);
  EXPECT_EQ(plan.lr_steps, (std::vector<int64_t>{2371, 3557}));
  EXPECT_EQ(b.after_step(100, at(37.9), full, plan, one_rank), Fit::kNone);  // < 30 s
  ASSERT_EQ(b.after_step(200, at(38), full, plan, one_rank), Fit::kRefit);
  EXPECT_NEAR(b.rate(), 195.0 / 35.0, 1e-12);  // since step 5 at 3 s
  EXPECT_EQ(plan.iterations, 5291);
  EXPECT_EQ(plan.stage2_iteration, 529);
  EXPECT_EQ(plan.lr_steps, (std::vector<int64_t>{2646, 3968}));
  EXPECT_FALSE(b.spent(at(999)));
  EXPECT_TRUE(b.spent(at(1000)));
}

// Past the budget, the plan's last steps still run when the rate says they end within
// kFinishGrace (2 %) of it; more steps, no rate, or the grace spent: the run stops.
TEST(BudgetFitter, FinishesThePlansLastStepsWithinTheGrace) {
  using Clock = BudgetFitter::Clock;
  const Clock::time_point t0{};
  auto at = [&](double s) {
    return t0 + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
  };
  auto one_rank = [](std::vector<double>&) {};
  const SchedulePlan full = epoch_plan(100, 100, -1, {50});
  SchedulePlan plan = full;
  BudgetFitter b(1000, t0, SchedulePlan{}, 0, WarmupWindow{0, 10});
  b.start_steps(at(0));
  for (int it = 1; it < 10; ++it) b.after_step(it, at(it * 0.2), full, plan, one_rank);
  ASSERT_EQ(b.after_step(10, at(2), full, plan, one_rank), BudgetFitter::Fit::kFirst);
  ASSERT_DOUBLE_EQ(b.rate(), 5.0);  // 10 steps in 2 s
  EXPECT_FALSE(b.spent(at(999), 1000));
  EXPECT_TRUE(b.spent(at(1000)));        // steps left unknown
  EXPECT_FALSE(b.spent(at(1000), 0));    // the plan is done
  EXPECT_FALSE(b.spent(at(1000), 100));  // 20 s: ends at 1020 s, the limit
  EXPECT_TRUE(b.spent(at(1000), 101));   // 20.2 s: past 1020 s
  EXPECT_FALSE(b.spent(at(1015), 25));   // 5 s more: ends at 1020 s
  EXPECT_TRUE(b.spent(at(1015), 26));
  EXPECT_TRUE(b.spent(at(1020), 1));  // the grace is spent
  SchedulePlan zplan = full;          // a budget of 0 s has no grace
  BudgetFitter zero(0, t0, SchedulePlan{}, 0, WarmupWindow{0, 10});
  zero.start_steps(at(0));
  for (int it = 1; it < 10; ++it) zero.after_step(it, at(it * 0.2), full, zplan, one_rank);
  ASSERT_EQ(zero.after_step(10, at(2), full, zplan, one_rank), BudgetFitter::Fit::kFirst);
  EXPECT_TRUE(zero.spent(at(2), 1));
}

// A plan read from a checkpoint that was not shortened is final; no budget, no fits.
TEST(BudgetFitter, StoredFullPlanAndNoBudgetAreLeftAlone) {
  using Clock = BudgetFitter::Clock;
  const Clock::time_point t0{};
  auto one_rank = [](std::vector<double>&) {};
  const SchedulePlan full = epoch_plan(10, 10, -1, {5});
  SchedulePlan plan = full;
  BudgetFitter stored(100, t0, full, 40);
  for (int it = 41; it < 100; ++it)
    EXPECT_EQ(stored.after_step(it, t0 + std::chrono::seconds(it), full, plan, one_rank),
              BudgetFitter::Fit::kNone);
  EXPECT_TRUE(stored.spent(t0 + std::chrono::seconds(100)));  // the stored plan counts
  BudgetFitter none(-1, t0, SchedulePlan{}, 0);
  EXPECT_FALSE(none.active());
  for (int it = 1; it < 100; ++it)
    EXPECT_EQ(none.after_step(it, t0 + std::chrono::seconds(it), full, plan, one_rank),
              BudgetFitter::Fit::kNone);
  EXPECT_FALSE(none.spent(t0 + std::chrono::hours(1)));
  EXPECT_EQ(plan.iterations, full.iterations);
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
