// What train-kpn and train-cull share between their steps: the update itself (gradients
// averaged over the ranks and checked), the checkpoint at intervals and at an epoch's end,
// a time budget's new plan applied to the run, the budget's hard stop, and the run's end.
// The budget's bookkeeping itself is BudgetFitter's (pipeline/schedule_plan.h); each
// trainer keeps the order of these steps that its loop needs.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "nn/layer.h"
#include "nn/optim/sgd.h"
#include "pipeline/checkpoint.h"
#include "pipeline/distributed.h"
#include "pipeline/progress.h"
#include "pipeline/schedule_plan.h"

namespace cullnet::pipeline {

// The ranks a trainer runs on (the caller's communicator, or one process of its own) and
// its files in out_dir: <name>_checkpoint.cnt, <name>.cnt (the weights), <name>_log.jsonl.
struct TrainerPlace {
  TrainerPlace(Communicator* caller, const std::string& out_dir, const std::string& name);
  TrainerPlace(const TrainerPlace&) = delete;
  TrainerPlace& operator=(const TrainerPlace&) = delete;

  Communicator single_process{Communicator::Launch::kSingleProcess};
  Communicator& comm;
  const bool root;  // this process writes the files
  const std::string checkpoint, weights, log;
};

// The objects of one training call that its loop steps through; all are the trainer's and
// must outlive this. `schedule`: the plan the run follows (a budget changes it); `full`:
// the epoch schedule it is fitted from.
struct TrainLoopParts {
  std::string trainer;  // "train-kpn", "train-cull": the prefix of its messages
  const Checkpointer& checkpoint;
  std::vector<nn::NamedTensor>& tensors;
  nn::Sgd& sgd;
  TrainCounters& counters;
  ProgressBar& bar;
  JsonlLog& log;
  Communicator& comm;
  BudgetFitter& budget;
  const SchedulePlan& full;
  SchedulePlan& schedule;
};

class TrainLoop {
 public:
  using Clock = BudgetFitter::Clock;
  using GradientHook = std::function<void(std::vector<nn::NamedTensor>&)>;

  explicit TrainLoop(const TrainLoopParts& parts) : p_(parts) {}

  // The update, once the rank's gradients of `micro_count` micro-batches are summed in
  // grad: the mean over micro-batches and ranks (a NaN anywhere reaches every rank),
  // stopped with TrainingDiverged naming the last good checkpoint when it is not finite,
  // then the hook (when set), the optimiser's step, and the counters one step on.
  void update(int64_t micro_count, const GradientHook& hook);

  // Writes the checkpoint: weights, optimiser state and counters.
  void save_checkpoint() const;
  // The periodic checkpoint, after every `every` steps.
  void checkpoint_every(int every) const;
  // The epoch is finished: the checkpoint points at the start of the next one.
  void end_epoch();

  // After a step at `now`: the budget fits or refits the schedule when it is time
  // (BudgetFitter::after_step, the ranks agreeing on the rate). A new plan takes effect at
  // once: into the counters (so the checkpoint keeps it), its lr steps to the optimiser,
  // its length to the progress bar, and describe(plan) with the rate to the log. Returns
  // what the budget did, for the trainer's own report.
  BudgetFitter::Fit fit_budget(Clock::time_point now,
                               const std::function<std::string(const SchedulePlan&)>& describe);
  // The budget is over on some rank (so every rank stops at this step); the root says so
  // on stderr. Always false without a budget. The plan's last steps may finish within
  // BudgetFitter::kFinishGrace past the budget (pipeline/schedule_plan.h).
  bool budget_spent(Clock::time_point now) const;

  // The run ends after the step just taken: the progress bar's last line, the checkpoint,
  // and on the root the network's weights (save_weights).
  void finish(const std::function<void()>& save_weights);

 private:
  TrainLoopParts p_;
};

}  // namespace cullnet::pipeline
