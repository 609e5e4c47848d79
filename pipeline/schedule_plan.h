// A training schedule that fits a wall-clock budget.
//
// A budget must scale a schedule, not cut it off: a run stopped before its lr steps (or,
// for the KPN, before its confidence stage) is a different recipe from the one asked for,
// and a slower machine would silently train a worse network. So a trainer with a budget
// measures its own rate over a short warm-up and, when the epoch schedule does not fit,
// shortens it to the iterations that do, keeping every switch at the same fraction of the
// run that it has in the epoch schedule; on a shared machine whose speed changes, it fits
// the plan again from time to time with the rate since the last fit (the paper's KPN: confidence
// stage from 50 %, lr / 10 at 50 % and 75 %; CullNet: lr / 10 at 2/3).
#pragma once

#include <cstdint>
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
// memory and run slower: measured from step skip to step skip + measure.
struct WarmupWindow {
  int64_t skip = 5;
  int64_t measure = 25;
};

}  // namespace cullnet::pipeline
