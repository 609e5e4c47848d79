// Training checkpoints: one tensor file (nn/io/tensor_file.h, weights_format.md) holding
//  - the network's metadata and every parameter and buffer (so it also loads as plain
//    weights with nn::models::load_network),
//  - the optimiser state (Sgd::save_state, names under "optim/"),
//  - where training stands: the metadata keys below.
// Randomness needs no saved generator state: every random draw of training is seeded by
// (seed, epoch, batch/image index) (data/loader.h, data/random.h), so the counters ARE the
// RNG state. Written atomically: a crash leaves the previous checkpoint intact.
//
// Both trainers (train_kpn.h, train_cull.h) keep their checkpoint through Checkpointer:
// one implementation of saving and of resuming (load, check that it belongs to the same
// run, apply, cut the log back).
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "nn/io/tensor_file.h"
#include "nn/optim/sgd.h"
#include "pipeline/distributed.h"
#include "pipeline/schedule_plan.h"

namespace cullnet::pipeline {

struct TrainCounters {
  int64_t epoch = 0;      // the epoch in progress (0-based)
  int64_t batch = 0;      // the next batch of that epoch to run
  int64_t iteration = 0;  // optimiser steps taken so far
  uint64_t seed = 0;      // the run's seed
  std::string kind;       // "kpn" or "cullnet": which trainer wrote it
  // The loss stage reached, for trainers with a staged loss (KPN: 1 or 2, which a time
  // budget may switch early); 0: none. Written only when > 0.
  int stage = 0;
  // The schedule in iterations (pipeline/schedule_plan.h), once a trainer has fixed it (a
  // time budget shortens it after a warm-up); empty: not fixed yet. A resumed run keeps it.
  SchedulePlan plan;
};

// Metadata keys: train/kind, train/epoch, train/batch, train/iteration, train/seed,
// train/stage when counters.stage > 0, and train/plan_iterations, train/plan_stage2,
// train/plan_lr_steps (comma-separated), train/plan_scaled when the plan is not empty.
void write_counters(nn::TensorFile& file, const TrainCounters& counters);
// Throws nn::FormatError naming `source` when a key is missing or not a number, or when
// the kind differs from `expected_kind`. A missing train/stage reads as 0.
TrainCounters read_counters(const nn::TensorFile& file, const std::string& source,
                            const std::string& expected_kind);

// What a checkpoint must agree with to be resumed: the same trainer, seed, network and
// global batch (the rank count may change, the global batch may not).
struct TrainRun {
  std::string kind;                            // "kpn" or "cullnet"
  uint64_t seed = 0;                           // --seed
  int64_t global_batch = 0;                    // images (patches) per step over all ranks
  std::map<std::string, std::string> network;  // the network's metadata(): arch, width, ...
};

// The checkpoint file of one training run and the JSONL log that goes with it.
class Checkpointer {
 public:
  // `writer`: this process writes files (rank 0 of a data-parallel run); the others only
  // read. `log_path` may be empty (no log).
  Checkpointer(std::string path, std::string log_path, TrainRun run, bool writer);

  // Where training starts. Without `resume`: counters at zero (kind and seed of the run),
  // the network as it is. With `resume`: loads the checkpoint, checks kind, seed, network
  // metadata and global batch against the run (std::invalid_argument naming the file,
  // the key, the checkpoint's value and the requested one; nn::FormatError for a missing,
  // truncated or corrupt file), then copies its weights into `tensors` and its state into
  // `sgd` (all or nothing), and cuts the log back to the checkpoint's iteration. Either
  // way every rank of `comm` then holds rank 0's weights (Communicator::broadcast), and
  // the writer creates the checkpoint's folder when missing (so a trainer should create
  // no output before start() has checked its input). First of all, the writer removes the
  // "<checkpoint>.tmp-<pid>" files a run killed while saving left behind
  // (nn::remove_stale_temporaries), a line on stderr for each.
  TrainCounters start(bool resume, const std::vector<nn::NamedTensor>& tensors, nn::Sgd& sgd,
                      Communicator& comm) const;

  // The counters of the checkpoint when `resume` and it exists (nothing is applied), so a
  // trainer can rebuild its schedule before start(); otherwise default counters.
  TrainCounters peek(bool resume) const;

  // Writes the network metadata, train/global_batch, every tensor, the SGD state and the
  // counters into the checkpoint, atomically. Does nothing when not the writer.
  void save(const std::vector<nn::NamedTensor>& tensors, const nn::Sgd& sgd,
            const TrainCounters& counters) const;

  const std::string& path() const { return path_; }

 private:
  std::string path_, log_path_;
  TrainRun run_;
  bool writer_;
};

// Keeps the lines of a JSONL log whose "iteration" is <= `last` (a resumed run rewrites
// what follows); a line cut short by a kill is dropped. A missing file is left missing.
// Throws std::runtime_error naming the file when it cannot be rewritten.
void truncate_log(const std::string& path, int64_t last);

}  // namespace cullnet::pipeline
