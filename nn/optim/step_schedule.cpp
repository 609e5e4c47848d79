#include "nn/optim/step_schedule.h"

#include <cmath>
#include <stdexcept>

namespace cullnet::nn {

std::string to_string(ScheduleUnit unit) {
  return unit == ScheduleUnit::kEpoch ? "epoch" : "iteration";
}

ScheduleUnit parse_schedule_unit(const std::string& s) {
  if (s == "epoch") return ScheduleUnit::kEpoch;
  if (s == "iteration") return ScheduleUnit::kIteration;
  throw std::invalid_argument("schedule unit '" + s + "': expected 'epoch' or 'iteration'");
}

void StepSchedule::validate() const {
  if (!std::isfinite(lr0) || lr0 <= 0)
    throw std::invalid_argument("StepSchedule: lr0 = " + std::to_string(lr0) + " must be > 0");
  if (!std::isfinite(gamma) || gamma <= 0)
    throw std::invalid_argument("StepSchedule: gamma = " + std::to_string(gamma) + " must be > 0");
  if (warmup_steps < 0)
    throw std::invalid_argument("StepSchedule: warmup_steps = " + std::to_string(warmup_steps) +
                                " must be >= 0");
  for (size_t i = 0; i < milestones.size(); ++i) {
    if (milestones[i] < 0)
      throw std::invalid_argument("StepSchedule: milestone " + std::to_string(milestones[i]) +
                                  " is negative");
    if (i > 0 && milestones[i] <= milestones[i - 1])
      throw std::invalid_argument("StepSchedule: milestones must be strictly ascending, got " +
                                  std::to_string(milestones[i - 1]) + " then " +
                                  std::to_string(milestones[i]));
  }
}

double StepSchedule::lr_at(int64_t t) const {
  double lr = lr0;
  for (int64_t m : milestones)
    if (m <= t) lr *= gamma;
  return lr;
}

double StepSchedule::warmup_factor(int64_t step) const {
  if (step < 0 || step >= warmup_steps) return 1.0;
  return static_cast<double>(step + 1) / static_cast<double>(warmup_steps);
}

}  // namespace cullnet::nn
