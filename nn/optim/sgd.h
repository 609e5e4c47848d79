// The trainers' optimiser, with a step learning-rate schedule (and optional warm-up,
// nn/optim/step_schedule.h). Two algorithms, both in PyTorch's form:
//
// SGD with momentum and weight decay (torch.optim.SGD, dampening 0, no Nesterov): the
// paper's optimiser.
//   d = g + wd * w        (wd only for Parameters with decay == true)
//   v = mu * v + d        (v starts at 0, so the first step has v = d as in PyTorch)
//   w = w - lr * v
//
// Adam (torch.optim.Adam with L2 weight decay, Kingma & Ba 2015), beta1 = mu: the paper
// starts its KPN from ImageNet weights; trained from scratch on two cores, Adam learned
// several times faster per step than SGD at any rate that stayed stable
// (docs/accuracy.md, "Optimiser").
//   d = g + wd * w,  v = mu * v + (1 - mu) d,  u = beta2 * u + (1 - beta2) d^2
//   w = w - lr / (1 - mu^t) * v / (sqrt(u) / sqrt(1 - beta2^t) + eps)   (t: steps, from 1)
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

enum class OptimiserAlgorithm { kSgd, kAdam };

std::string to_string(OptimiserAlgorithm a);  // "sgd", "adam"
// Inverse of to_string; throws std::invalid_argument naming the string otherwise.
OptimiserAlgorithm parse_optimiser_algorithm(const std::string& s);

struct SgdOptions {
  OptimiserAlgorithm algorithm = OptimiserAlgorithm::kSgd;
  double momentum = 0.9;       // mu (Adam's beta1), in [0, 1)
  double weight_decay = 5e-4;  // wd, >= 0
  double beta2 = 0.999;        // Adam only, in [0, 1)
  double eps = 1e-8;           // Adam only, > 0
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
  // Adam's second-moment buffer u of a parameter (empty for SGD); std::out_of_range as above.
  const Tensor& second_moment(const std::string& name) const;

  // Adds "optim/sgd/momentum/<name>" tensors (and Adam's "optim/sgd/second_moment/<name>")
  // and the "optim/sgd/..." metadata.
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
    Tensor u;  // Adam's second moment, the parameter's shape (empty for SGD)
  };
  std::vector<Slot> slots_;
  SgdOptions options_;
  int64_t step_count_ = 0;
  int64_t epoch_ = 0;
};

}  // namespace cullnet::nn
