// Data-parallel training: the process group (MPI_COMM_WORLD under `mpirun`, or a single
// process) and how a global batch is cut into per-rank shards and micro-batches.
//
// Scheme (synchronous data parallelism, as in PyTorch DDP / Horovod):
//   - every rank starts from rank 0's weights (broadcast());
//   - each global batch of B consecutive items of the epoch's shuffled order is cut into
//     P shards of b = B / P consecutive items, rank r taking positions [r b, (r+1) b);
//   - a shard may be split further into micro-batches of m items whose gradients are
//     accumulated (GradientAccumulator), so one process can reproduce what P ranks do;
//   - before every optimiser step each parameter's gradient becomes the mean over all
//     M = B / m micro-batches of the micro-batch gradients:
//         g = (1 / M) sum_{j < M} g_j                                       (mean of means)
//     every rank first sums its own micro-batches, then average_gradients() sums over
//     ranks (MPI_Allreduce) and scales by 1 / (P * steps). With P = 2 and one step per
//     rank this is (g_0 + g_1) * 0.5 on both sides, bit for bit the same arithmetic as
//     one process accumulating the same two micro-batches.
//   - BatchNorm statistics stay per micro-batch / per rank (they are never exchanged),
//     as in common data-parallel practice: normalisation sees m images, not B.
//
// Without MPI (built without it, or not launched by mpirun) the communicator is one
// process of rank 0 and every collective is the identity.
//
// Failures: MPI's error handler is MPI_ERRORS_RETURN and every call is checked; a failed
// call throws DistributedError naming it. Collectives are nonblocking calls polled
// against a deadline (`timeout_s`), so a rank that hangs or died makes the others throw
// "... did not complete within ... s" instead of waiting forever. After such an error the
// communicator is unusable, and its destructor leaves MPI without MPI_Finalize (a
// finalize would wait for the missing rank); mpirun then ends the whole job.
#pragma once

#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "nn/layer.h"

namespace cullnet::pipeline {

// An MPI call failed or timed out, or the ranks disagree (tensor names, shapes).
class DistributedError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// True when the library was built with MPI (CULLNET_HAVE_MPI).
bool mpi_compiled_in();
// True when this process was started by an MPI launcher (mpirun/mpiexec set
// OMPI_COMM_WORLD_SIZE, PMIX_RANK or PMI_RANK).
bool launched_by_mpi();

struct CommunicatorOptions {
  // Watchdog: a collective that has not completed after this many seconds throws.
  // <= 0: blocking MPI calls without a deadline.
  double timeout_s = 300;
  // Gradients smaller than half of this are packed into float buckets of up to this
  // size, one allreduce each; larger ones are reduced in place, one allreduce each.
  // (bench_allreduce: on one node, messages of a few MiB beat larger ones.)
  int64_t bucket_bytes = int64_t{4} << 20;
  // false: the reference path, one allreduce per parameter tensor (no packing).
  bool bucketed = true;
};

// What the last average_gradients() sent (per rank, one direction).
struct ReduceStats {
  int64_t messages = 0;  // allreduce calls
  int64_t bytes = 0;     // payload bytes
  double seconds = 0;    // wall time of the call, packing included
};

class Communicator {
 public:
  enum class Launch {
    kSingleProcess,    // never touches MPI
    kFromEnvironment,  // MPI_COMM_WORLD when compiled in and launched_by_mpi()
  };

  // kFromEnvironment initialises MPI (MPI_Init_thread, funneled: only the constructing
  // thread may call collectives). At most one MPI communicator per process; a second
  // throws DistributedError. Throws std::invalid_argument for bad options.
  explicit Communicator(Launch launch = Launch::kFromEnvironment,
                        const CommunicatorOptions& options = {});
  ~Communicator();
  Communicator(const Communicator&) = delete;
  Communicator& operator=(const Communicator&) = delete;

  int rank() const { return rank_; }
  int size() const { return size_; }
  bool is_root() const { return rank_ == 0; }
  bool uses_mpi() const { return impl_ != nullptr; }
  const CommunicatorOptions& options() const { return options_; }
  // Runtime switches (bucketed or reference path, bucket size, watchdog), checked as in
  // the constructor. Every rank must set the same.
  void set_options(const CommunicatorOptions& options);
  // "MPI, 2 ranks (this is rank 0)" or "single process".
  std::string description() const;

  // Every tensor's value (parameters and buffers) becomes rank 0's. First checks that
  // all ranks hold the same names and shapes in the same order; otherwise every rank
  // throws DistributedError, naming the first difference where it is seen.
  void broadcast(const std::vector<nn::NamedTensor>& tensors);

  // grad <- scale * sum over ranks of grad, for every parameter (buffers are skipped),
  // with scale = 1 / (size() * local_steps): the mean over all ranks' micro-batches when
  // each rank's grads hold the SUM of its `local_steps` micro-batch gradients.
  void average_gradients(const std::vector<nn::NamedTensor>& tensors, int local_steps = 1);

  // values[i] <- mean over ranks of values[i] (small vectors: loss terms for the log).
  void average(std::vector<double>& values);
  // The largest `value` over ranks (e.g. an error flag that all ranks must agree on).
  int64_t max(int64_t value);
  void barrier();

  const ReduceStats& last_reduce() const { return last_reduce_; }

 private:
  struct Mpi;  // distributed.cpp; only when compiled with MPI

  int rank_ = 0;
  int size_ = 1;
  CommunicatorOptions options_;
  std::unique_ptr<Mpi> impl_;
  ReduceStats last_reduce_;
};

// True on every rank when `local` is true on at least one (a collective: every rank must
// call it at the same point). For decisions that depend on each rank's clock, such as a
// time budget, so that all ranks stop (or switch) at the same step.
bool any_rank(Communicator& comm, bool local);

// The mean factor of average_gradients(): float(1 / n), computed once so the
// distributed and the accumulating single-process paths scale identically.
float mean_scale(int64_t n);

// Sums micro-batch gradients in a buffer of its own: after each micro-batch's backward
// (grads freshly zeroed before it), add() does acc += grad; finish() puts the sum (or,
// with scale != 1, sum * scale) back into grad. Summing separately instead of letting
// backward accumulate into grad keeps the order of additions g_0 + g_1 + ... the same
// as MPI's sum over ranks. Buffers are reused between steps.
class GradientAccumulator {
 public:
  void add(const std::vector<nn::NamedTensor>& tensors);
  // Writes grad = scale * acc (scale 1: plain sum) and resets the count. Throws
  // std::logic_error when nothing was added.
  void finish(const std::vector<nn::NamedTensor>& tensors, float scale = 1.0f);
  int count() const { return count_; }

 private:
  std::vector<nn::Tensor> acc_;  // one per parameter, in order
  int count_ = 0;
};

// How a global batch is cut: B = ranks * per_rank, per_rank = steps * micro.
struct BatchPlan {
  int64_t global = 0;    // B: items per optimiser step, over all ranks
  int ranks = 1;         // P
  int64_t per_rank = 0;  // b = B / P
  int64_t micro = 0;     // m: items per forward/backward
  int64_t steps = 1;     // micro-batches per rank and step: b / m

  // Where rank `rank`'s micro-batch `step` of global batch `batch` starts in the epoch's
  // order (an index into it): batch * B + rank * b + step * m.
  int64_t position(int64_t batch, int rank, int64_t step) const;
  // Global batches in an epoch of `items` items (a final partial batch is dropped).
  int64_t batches_per_epoch(int64_t items) const;
};

// Validates and fills a plan. micro = 0 means micro = per_rank (no accumulation).
// Throws std::invalid_argument naming the values when B < 1, B is not divisible by P,
// or b is not divisible by m.
BatchPlan make_batch_plan(int64_t global_batch, int ranks, int64_t micro_batch = 0);

// The sample indices of rank `rank`'s shard of global batch `batch` (b consecutive
// entries of `order`, the epoch's shuffled order). Throws std::out_of_range when the
// whole global batch does not fit in `order` (a final partial batch is dropped).
std::vector<int> shard_of_batch(const std::vector<int>& order, const BatchPlan& plan, int64_t batch,
                                int rank);

// One line for the user, e.g. "train-kpn: global batch 16 = 2 ranks x 8 (micro-batch 4,
// 2 accumulation steps); lr 0.001 for the global batch (BatchNorm statistics per
// micro-batch of 4)". `batch_norm` false (a network without BatchNorm): no such note.
std::string batch_report(const std::string& tool, const BatchPlan& plan, double lr,
                         bool batch_norm = true);

}  // namespace cullnet::pipeline
