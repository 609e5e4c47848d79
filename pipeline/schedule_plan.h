// A training schedule that fits a wall-clock budget.
//
// A budget must scale a schedule, not cut it off: a run stopped before its lr steps (or,
// for the KPN, before its confidence stage) is a different recipe from the one asked for,
// and a slower machine would silently train a worse network. So a trainer with a budget
// measures its own rate over a short warm-up and, when the epoch schedule does not fit,
// shortens it to the iterations that do, keeping every switch at the same fraction of the
// run that it has in the epoch schedule; on a shared machine whose speed changes, it fits
// the plan again from time to time with the rate since the warm-up (BudgetFitter below).
// The paper's KPN: confidence stage from 50 %, lr / 10 at 50 % and 75 %; CullNet: lr / 10
// at 2/3.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace cullnet::pipeline {

struct SchedulePlan {
  int64_t iterations = 0;         // optimiser steps in all
  int64_t stage2_iteration = -1;  // first step of stage 2; -1: not a staged loss
  std::vector<int64_t> lr_steps;  // steps from which lr is divided by 10, ascending
  bool scaled = false;            // shortened to fit the budget

  bool empty() const { return iterations <= 0; }
  // "1840 iterations, stage 2 from 368, lr / 10 at 920 and 1380"
  std::string describe() const;
};

// The epoch schedule in iterations: `epochs` epochs of `per_epoch` steps, stage 2 from
// epoch `stage1_epochs` (< 0: not staged), lr steps at the given epochs.
SchedulePlan epoch_plan(int64_t per_epoch, int epochs, int stage1_epochs,
                        const std::vector<int>& lr_step_epochs);

// The epoch schedule if it fits `done + rate * seconds_left * margin` steps, else that
// many steps with every switch at its fraction of the epoch schedule. `done`: steps
// already taken (the warm-up); the plan never puts a switch before `done`. Throws
// std::invalid_argument on a non-positive rate or per_epoch.
SchedulePlan fit_plan(const SchedulePlan& full, int64_t done, double rate_per_s,
                      double seconds_left, double margin = 0.95);

// A fitted plan brought up to date with a newer rate (the machine got busier or freer):
// the total becomes `done + rate * seconds_left * margin` (at most the epoch schedule's),
// switches not yet reached move to their fraction of the new total (one whose new place
// has passed takes effect at `done`), and switches already passed stay where they were.
SchedulePlan refit_plan(const SchedulePlan& current, const SchedulePlan& full, int64_t done,
                        double rate_per_s, double seconds_left, double margin = 0.95);

// Steps of the warm-up whose rate fit_plan uses, after `skip` steps that touch fresh
// memory and run slower: measured from step skip to step skip + measure. The defaults are
// the KPN's, past its slow first steps (docs/kernels.md, "Budget warm-up").
struct WarmupWindow {
  int64_t skip = 30;
  int64_t measure = 30;
};

// A trainer's budget bookkeeping (train-kpn and train-cull share it): the warm-up that
// fixes the plan, the refits, and the hard stop.
//   - The budget's clock starts at `start`: the trainer's entry, so that what it does
//     before its first step (reading the data, CullNet's KPN pass) is inside the budget.
//   - Without a plan, the warm-up runs steps (first + skip, first + skip + measure] of
//     this call (first: the iteration the call began at) and its rate fits the plan
//     (fit_plan). A plan read from a checkpoint is not fitted again from scratch.
//   - A scaled plan (or one still being fitted) is refitted every refit_interval_s()
//     seconds with the rate since the warm-up began: the rate over the whole run, not the
//     last interval, so that a burst of other work on a shared machine does not pull an
//     lr step forward for good (refit_plan).
//   - spent(): the budget is over, once a plan exists (a budget shorter than the warm-up
//     runs the warm-up and the one step its plan then allows). Plans keep a 5 % margin, so
//     only a machine that slowed down after the warm-up gets there with its schedule
//     unfinished. Given the plan's steps left, spent() lets a run finish them when the
//     latest rate says they end within kFinishGrace of the budget past it: a plan refitted
//     on the average rate can miss by the few steps that a slower last refit interval cost
//     (the demo's runs stopped 1, 7 and 32 steps short; docs/accuracy.md), and the
//     schedule then finishes for at most 2 % more time.
class BudgetFitter {
 public:
  using Clock = std::chrono::steady_clock;
  enum class Fit { kNone, kFirst, kRefit };

  // budget_s < 0: no budget (after_step never fits, spent() is false). `stored`: the
  // plan a resumed run read from its checkpoint (empty: none); `first`: the iteration this
  // call starts from.
  BudgetFitter(double budget_s, Clock::time_point start, const SchedulePlan& stored, int64_t first,
               WarmupWindow window = {});

  // The loop's first step is about to run: the rate is measured from here (a warm-up with
  // skip 0 starts here too), not from `start`, so the work before the loop does not
  // count as slow steps.
  void start_steps(Clock::time_point now);

  // After step `iteration` (counted from the run's first step) at `now`: fits or refits
  // `schedule` (the epoch schedule `full`, or the plan so far) when it is time. `average`
  // replaces its values by their mean over the ranks, so that every rank fixes the same
  // plan (a no-op for one process). Returns what it did; the caller then applies the new
  // lr steps and reports.
  Fit after_step(int64_t iteration, Clock::time_point now, const SchedulePlan& full,
                 SchedulePlan& schedule, const std::function<void(std::vector<double>&)>& average);

  // "train-kpn: time budget of 420 s reached at iteration 900 of the plan's 1000: schedule
  // NOT finished" (what a trainer prints when spent() stops it).
  std::string stop_message(const std::string& trainer, int64_t iteration,
                           const SchedulePlan& plan) const;

  // The share of the budget that a run may go past it to finish its plan (spent()).
  static constexpr double kFinishGrace = 0.02;

  bool active() const { return budget_s_ >= 0; }
  // `steps_left`: the plan's steps not yet taken (< 0: unknown, no grace). With a rate,
  // false while those steps would end within budget x (1 + kFinishGrace).
  bool spent(Clock::time_point now, int64_t steps_left = -1) const;
  double rate() const { return rate_; }  // steps/s behind the latest fit (0: none yet)
  double refit_interval_s() const;       // max(30 s, 2 % of the budget)
  double elapsed_s(Clock::time_point now) const;

 private:
  double budget_s_;
  Clock::time_point start_;
  WarmupWindow window_;
  bool planned_;           // a plan exists (read or fitted)
  bool refitting_;         // the plan may still change: not read as an unscaled one
  int64_t first_;          // this call's first iteration
  int64_t since_it_ = -1;  // where the rate window began (-1: not yet)
  Clock::time_point since_t_, last_fit_;
  double rate_ = 0;
};

}  // namespace cullnet::pipeline
