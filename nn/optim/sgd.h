// SGD with momentum and weight decay, in PyTorch's form (torch.optim.SGD with dampening 0,
// no Nesterov), and a step learning-rate schedule:
//
//   d = g + wd * w        (wd only for Parameters with decay == true)
//   v = mu * v + d        (v starts at 0, so the first step has v = d as in PyTorch)
//   w = w - lr * v
//
// The state (momentum buffers by parameter name, step count, epoch, learning rate) goes
// into a TensorFile next to the weights, so a checkpoint resumes bit-identically
// (weights_format.md §9).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "nn/io/tensor_file.h"
#include "nn/layer.h"
#include "nn/optim/step_schedule.h"

namespace cullnet::nn {

struct SgdOptions {
  double momentum = 0.9;       // mu, in [0, 1)
  double weight_decay = 5e-4;  // wd, >= 0
  StepSchedule schedule;
};

class Sgd {
 public:
  // Holds pointers to the parameters of `tensors` (entries with param == nullptr are
  // buffers and are skipped); they must outlive the optimiser. Throws
  // std::invalid_argument for invalid options, duplicate names, or a grad whose shape
  // differs from its value.
  Sgd(const std::vector<NamedTensor>& tensors, const SgdOptions& options);

  // One update of every parameter with lr(); then step_count() grows by one.
  void step();
  void zero_grad();
  // Epoch schedules: the (0-based) epoch about to run. Iteration schedules ignore it.
  void set_epoch(int64_t epoch);
  // Replaces the schedule (a trainer that fits its schedule to a time budget after a
  // warm-up). Throws std::invalid_argument when it is invalid.
  void set_schedule(const StepSchedule& schedule);

  // The rate the next step uses: schedule.lr_at(epoch() or step_count()).
  double lr() const;
  int64_t step_count() const { return step_count_; }
  int64_t epoch() const { return epoch_; }
  const SgdOptions& options() const { return options_; }
  // The momentum buffer v of a parameter; std::out_of_range naming it if there is none.
  const Tensor& momentum(const std::string& name) const;

  // Adds "optim/sgd/momentum/<name>" tensors and the "optim/sgd/..." metadata.
  void save_state(TensorFile& file) const;
  // Restores momentum buffers, step count and epoch, all or nothing. Throws FormatError
  // naming `source` and the problem: a missing momentum buffer or an unknown one (by
  // parameter name), a wrong shape (expected, found), missing or malformed metadata, or
  // settings (momentum, weight decay, schedule) that differ from this optimiser's.
  void load_state(const TensorFile& file, const std::string& source);

 private:
  struct Slot {
    std::string name;
    Parameter* param;
    Tensor v;  // momentum buffer, the parameter's shape
  };
  std::vector<Slot> slots_;
  SgdOptions options_;
  int64_t step_count_ = 0;
  int64_t epoch_ = 0;
};

}  // namespace cullnet::nn
