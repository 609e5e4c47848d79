// Threaded data parallelism inside one process (not in the paper): R copies of a network,
// each running whole micro-batches on one core, their gradients summed in micro-batch
// order into the first copy, which the optimiser steps.
//
// Why: at the widths trained on 2 cores (0.125-0.25) most layers have 4-128 channels, and
// splitting every layer over the cores leaves them waiting at the layers' barriers. A whole
// micro-batch per core has no barrier inside the network (docs/benchmarks.md, "Replicas":
// the KPN's step at width 0.125, input 160, batch 8 went from 156 to 209 images/s).
//
// Scheme, for micro-batches j = 0 .. J-1 of one optimiser step:
//   - every replica's values (parameters and buffers) are first set to replica 0's;
//   - in rounds of R, replica r runs micro-batch j = round * R + r on thread r, its grads
//     zeroed before, with one OpenMP thread inside (omp_set_num_threads(1) on that thread);
//   - the gradients are summed as GradientAccumulator sums them (pipeline/distributed.h):
//     g = g_0 + g_1 + ... in the order of j, element by element, so the sum is bit for bit
//     the one of running the J micro-batches one after another on one thread;
//   - replica 0's buffers (BatchNorm's running statistics) become the mean over the
//     replicas that ran a micro-batch. (Run one after another, the running statistics take
//     J momentum steps instead; BatchNorm's batch statistics are per micro-batch either way.)
// R = 1 runs the micro-batches one after another on the calling thread, with the layers'
// own threads: the path without replicas.
#pragma once

#include <cstdint>
#include <functional>
#include <vector>

#include "nn/layer.h"
#include "pipeline/distributed.h"

namespace cullnet::pipeline {

class Replicas {
 public:
  // `tensors[r]`: replica r's collect(); r = 0 is the network the optimiser steps. Every
  // list must hold the same names and shapes in the same order; otherwise throws
  // std::invalid_argument naming the first difference. At least one list.
  explicit Replicas(std::vector<std::vector<nn::NamedTensor>> tensors);

  int count() const { return static_cast<int>(tensors_.size()); }

  // Runs step(r, j) for every micro-batch j in [0, micro_count) as above, and leaves their
  // gradient sum in replica 0's grads. `step` must not touch another replica's network.
  // An exception from a step is rethrown (the one of the lowest replica) once every
  // thread has finished its round; replica 0's grads are then unspecified.
  void run(int64_t micro_count, const std::function<void(int replica, int64_t micro)>& step);

  // Threads the last run() used: min(count(), micro_count, the OpenMP team it got).
  int last_threads() const { return last_threads_; }

 private:
  void run_serial(int64_t micro_count, const std::function<void(int, int64_t)>& step);
  // Thread t of T: its share of every parameter's elements, summed over the replicas of
  // round `round` (into acc_, or in place into replica 0's grad when there is one round).
  void accumulate(int64_t round, int64_t rounds, int64_t micro_count, int t, int threads);
  void copy_values_from_first(int replica);
  void average_buffers(int replicas);

  std::vector<std::vector<nn::NamedTensor>> tensors_;
  std::vector<nn::Tensor> acc_;  // one per parameter of replica 0, when rounds > 1
  GradientAccumulator serial_;   // the micro-batches' sum without threads
  int last_threads_ = 1;
};

// Replicas for `requested` (0: automatic): automatic is the OpenMP thread count where
// the per-rank batch of `micro_count` micro-batches gives each thread one, else 1.
// Throws std::invalid_argument for requested < 0.
int replica_count(int requested, int64_t micro_count, const char* tool);

}  // namespace cullnet::pipeline
