// Step learning-rate schedule (PyTorch's MultiStepLR): the rate is multiplied by gamma at
// every milestone, counted in epochs or in iterations (optimiser steps).
//
//   lr(t) = lr0 * gamma^k,   k = number of milestones m with m <= t
//
// and, optionally, a linear warm-up over the first `warmup_steps` optimiser steps (in
// steps whatever the unit): step s < warmup_steps uses lr(t) * (s + 1) / warmup_steps.
// Training from scratch needs it at the higher rates that learn fastest: without it,
// lr 0.01 made the KPN's first few hundred steps diverge and recover (docs/accuracy.md,
// "Learning rate").
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace cullnet::nn {

enum class ScheduleUnit { kEpoch, kIteration };

std::string to_string(ScheduleUnit unit);  // "epoch", "iteration"
// Inverse of to_string; throws std::invalid_argument naming the string otherwise.
ScheduleUnit parse_schedule_unit(const std::string& s);

struct StepSchedule {
  double lr0 = 1e-3;
  std::vector<int64_t> milestones;  // strictly ascending, >= 0
  double gamma = 0.1;
  ScheduleUnit unit = ScheduleUnit::kEpoch;
  int64_t warmup_steps = 0;  // 0: none

  // Throws std::invalid_argument naming the bad field (lr0 or gamma not finite and > 0,
  // milestones not strictly ascending or negative, warmup_steps negative).
  void validate() const;
  // lr(t), with gamma applied by repeated multiplication so it is the same bit pattern
  // wherever it is computed (a resumed run recomputes it).
  double lr_at(int64_t t) const;
  // The warm-up's factor at optimiser step `step` (0-based): (step + 1) / warmup_steps
  // below warmup_steps, else 1.
  double warmup_factor(int64_t step) const;
};

}  // namespace cullnet::nn
