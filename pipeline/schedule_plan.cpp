#include "pipeline/schedule_plan.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <stdexcept>

namespace cullnet::pipeline {

std::string SchedulePlan::describe() const {
  std::string s = std::to_string(iterations) + " iterations";
  if (stage2_iteration >= 0) s += ", stage 2 from " + std::to_string(stage2_iteration);
  if (!lr_steps.empty()) {
    s += ", lr / 10 at ";
    for (size_t i = 0; i < lr_steps.size(); ++i) {
      if (i > 0) s += i + 1 == lr_steps.size() ? " and " : ", ";
      s += std::to_string(lr_steps[i]);
    }
  }
  return s;
}

SchedulePlan epoch_plan(int64_t per_epoch, int epochs, int stage1_epochs,
                        const std::vector<int>& lr_step_epochs) {
  if (per_epoch < 1 || epochs < 1)
    throw std::invalid_argument("schedule: need at least one epoch of at least one step");
  SchedulePlan p;
  p.iterations = per_epoch * epochs;
  p.stage2_iteration = stage1_epochs < 0 ? -1 : per_epoch * std::min(stage1_epochs, epochs);
  for (int e : lr_step_epochs)
    if (e >= 0 && e < epochs) p.lr_steps.push_back(per_epoch * e);
  std::sort(p.lr_steps.begin(), p.lr_steps.end());
  p.lr_steps.erase(std::unique(p.lr_steps.begin(), p.lr_steps.end()), p.lr_steps.end());
  return p;
}

SchedulePlan fit_plan(const SchedulePlan& full, int64_t done, double rate_per_s,
                      double seconds_left, double margin) {
  if (!(rate_per_s > 0) || !std::isfinite(rate_per_s))
    throw std::invalid_argument("schedule: measured rate " + std::to_string(rate_per_s) +
                                " steps/s is not positive");
  if (full.iterations < 1) throw std::invalid_argument("schedule: empty epoch schedule");
  const double fit = static_cast<double>(done) + rate_per_s * std::max(0.0, seconds_left) * margin;
  if (fit >= static_cast<double>(full.iterations)) return full;
  SchedulePlan p;
  p.scaled = true;
  p.iterations = std::max<int64_t>(done + 1, static_cast<int64_t>(std::floor(fit)));
  const double f = static_cast<double>(p.iterations) / static_cast<double>(full.iterations);
  // A switch keeps its fraction of the run, but never falls inside the warm-up already run.
  auto scale = [&](int64_t it) {
    return std::clamp<int64_t>(static_cast<int64_t>(std::llround(static_cast<double>(it) * f)),
                               done, p.iterations);
  };
  p.stage2_iteration = full.stage2_iteration < 0 ? -1 : scale(full.stage2_iteration);
  for (int64_t s : full.lr_steps) {
    const int64_t v = scale(s);
    if (v < p.iterations && (p.lr_steps.empty() || v > p.lr_steps.back())) p.lr_steps.push_back(v);
  }
  return p;
}

SchedulePlan refit_plan(const SchedulePlan& current, const SchedulePlan& full, int64_t done,
                        double rate_per_s, double seconds_left, double margin) {
  if (!(rate_per_s > 0) || !std::isfinite(rate_per_s))
    throw std::invalid_argument("schedule: measured rate " + std::to_string(rate_per_s) +
                                " steps/s is not positive");
  if (full.iterations < 1) throw std::invalid_argument("schedule: empty epoch schedule");
  const double fit = static_cast<double>(done) + rate_per_s * std::max(0.0, seconds_left) * margin;
  SchedulePlan p;
  p.iterations =
      std::clamp<int64_t>(static_cast<int64_t>(std::floor(fit)), done + 1, full.iterations);
  p.scaled = p.iterations < full.iterations;
  const double f = static_cast<double>(p.iterations) / static_cast<double>(full.iterations);
  auto place = [&](int64_t now_at, int64_t full_at) {
    if (now_at >= 0 && now_at <= done) return now_at;  // already in effect: stays
    const int64_t v = static_cast<int64_t>(std::llround(static_cast<double>(full_at) * f));
    return std::clamp<int64_t>(v, done, p.iterations);
  };
  p.stage2_iteration =
      full.stage2_iteration < 0 ? -1 : place(current.stage2_iteration, full.stage2_iteration);
  for (size_t i = 0; i < full.lr_steps.size(); ++i) {
    const int64_t now_at = i < current.lr_steps.size() ? current.lr_steps[i] : -1;
    const int64_t v = place(now_at, full.lr_steps[i]);
    if (v < p.iterations && (p.lr_steps.empty() || v > p.lr_steps.back())) p.lr_steps.push_back(v);
  }
  return p;
}

BudgetFitter::BudgetFitter(double budget_s, Clock::time_point start, const SchedulePlan& stored,
                           int64_t first, WarmupWindow window)
    : budget_s_(budget_s),
      start_(start),
      window_(window),
      planned_(!stored.empty()),
      refitting_(stored.empty() || stored.scaled),
      first_(first),
      since_t_(start),
      last_fit_(start) {
  // A resumed plan measures its refits from this call's first step.
  if (planned_) since_it_ = first;
}

void BudgetFitter::start_steps(Clock::time_point now) {
  since_t_ = now;
  last_fit_ = now;
  if (!planned_ && window_.skip == 0) since_it_ = first_;
}

std::string BudgetFitter::stop_message(const std::string& trainer, int64_t iteration,
                                       const SchedulePlan& plan) const {
  char buf[200];
  std::snprintf(buf, sizeof buf,
                "%s: time budget of %.0f s reached at iteration %lld of the plan's %lld: "
                "schedule NOT finished",
                trainer.c_str(), budget_s_, static_cast<long long>(iteration),
                static_cast<long long>(plan.iterations));
  return buf;
}

double BudgetFitter::refit_interval_s() const {
  return std::max(30.0, 0.02 * budget_s_);
}

double BudgetFitter::elapsed_s(Clock::time_point now) const {
  return std::chrono::duration<double>(now - start_).count();
}

bool BudgetFitter::spent(Clock::time_point now, int64_t steps_left) const {
  if (!active() || !planned_) return false;
  const double elapsed = elapsed_s(now);
  if (elapsed < budget_s_) return false;
  const double limit = budget_s_ * (1 + kFinishGrace);
  if (steps_left < 0 || !(rate_ > 0) || elapsed >= limit) return true;
  // The plan's last steps, if they end within the grace (schedule_plan.h).
  return elapsed + static_cast<double>(steps_left) / rate_ > limit;
}

BudgetFitter::Fit BudgetFitter::after_step(
    int64_t iteration, Clock::time_point now, const SchedulePlan& full, SchedulePlan& schedule,
    const std::function<void(std::vector<double>&)>& average) {
  if (!active() || !refitting_) return Fit::kNone;
  const bool first = !planned_;
  if (first && iteration == first_ + window_.skip) since_it_ = iteration, since_t_ = now;
  const bool due = first ? since_it_ >= 0 && iteration == since_it_ + window_.measure
                         : since_it_ >= 0 && iteration > since_it_ &&
                               now - last_fit_ >= std::chrono::duration<double>(refit_interval_s());
  if (!due) return Fit::kNone;
  const double since = std::max(1e-9, std::chrono::duration<double>(now - since_t_).count());
  std::vector<double> m = {static_cast<double>(iteration - since_it_) / since,
                           budget_s_ - elapsed_s(now)};
  average(m);
  rate_ = m[0];
  schedule = first ? fit_plan(full, iteration, m[0], m[1])
                   : refit_plan(schedule, full, iteration, m[0], m[1]);
  planned_ = true;
  last_fit_ = now;
  return first ? Fit::kFirst : Fit::kRefit;
}

}  // namespace cullnet::pipeline
