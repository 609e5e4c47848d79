#include "pipeline/train_loop.h"

#include <algorithm>
#include <cstdio>
#include <filesystem>

#include "pipeline/train_kpn.h"

namespace cullnet::pipeline {

TrainerPlace::TrainerPlace(Communicator* caller, const std::string& out_dir,
                           const std::string& name)
    : comm(caller != nullptr ? *caller : single_process),
      root(comm.is_root()),
      checkpoint((std::filesystem::path(out_dir) / (name + "_checkpoint.cnt")).string()),
      weights((std::filesystem::path(out_dir) / (name + ".cnt")).string()),
      log((std::filesystem::path(out_dir) / (name + "_log.jsonl")).string()) {}

void TrainLoop::update(int64_t micro_count, const GradientHook& hook) {
  const int64_t it = p_.counters.iteration + 1;
  p_.comm.average_gradients(p_.tensors, static_cast<int>(micro_count));
  check_gradients_finite(p_.tensors, it, p_.checkpoint.path());
  if (hook) hook(p_.tensors);
  p_.sgd.step();
  ++p_.counters.iteration;
  ++p_.counters.batch;
}

void TrainLoop::save_checkpoint() const {
  p_.checkpoint.save(p_.tensors, p_.sgd, p_.counters);
}

void TrainLoop::checkpoint_every(int every) const {
  if (p_.counters.iteration % every == 0) save_checkpoint();
}

void TrainLoop::end_epoch() {
  ++p_.counters.epoch;
  p_.counters.batch = 0;
  save_checkpoint();
}

BudgetFitter::Fit TrainLoop::fit_budget(
    Clock::time_point now, const std::function<std::string(const SchedulePlan&)>& describe) {
  const SchedulePlan before = p_.schedule;
  const BudgetFitter::Fit fit =
      p_.budget.after_step(p_.counters.iteration, now, p_.full, p_.schedule,
                           [&](std::vector<double>& m) { p_.comm.average(m); });
  if (fit == BudgetFitter::Fit::kNone) return fit;
  p_.counters.plan = p_.schedule;
  if (p_.schedule.lr_steps != before.lr_steps) {
    nn::StepSchedule fitted = p_.sgd.options().schedule;
    fitted.milestones = p_.schedule.lr_steps;
    p_.sgd.set_schedule(fitted);
  }
  p_.bar.set_total(p_.schedule.iterations);
  p_.log.write(p_.counters.iteration, p_.counters.epoch, {{"rate_it_per_s", p_.budget.rate()}},
               {{"plan", describe(p_.schedule)}});
  return fit;
}

bool TrainLoop::budget_spent(Clock::time_point now) const {
  // Without a budget spent() is false on every rank: no collective is needed to agree.
  const int64_t steps_left = std::max<int64_t>(0, p_.schedule.iterations - p_.counters.iteration);
  if (!p_.budget.active() || !any_rank(p_.comm, p_.budget.spent(now, steps_left))) return false;
  if (p_.comm.is_root())
    std::fprintf(stderr, "\n%s\n",
                 p_.budget.stop_message(p_.trainer, p_.counters.iteration, p_.schedule).c_str());
  return true;
}

void TrainLoop::finish(const std::function<void()>& save_weights) {
  p_.bar.finish();
  save_checkpoint();
  if (p_.comm.is_root()) save_weights();
}

}  // namespace cullnet::pipeline
