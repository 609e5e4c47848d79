// Training checkpoints: one tensor file (nn/io/tensor_file.h, weights_format.md) holding
//  - the network's metadata and every parameter and buffer (so it also loads as plain
//    weights with nn::models::load_network),
//  - the optimiser state (Sgd::save_state, names under "optim/"),
//  - where training stands: the metadata keys below.
// Randomness needs no saved generator state: every random draw of training is seeded by
// (seed, epoch, batch/image index) (data/loader.h, data/random.h), so the counters ARE the
// RNG state. Written atomically: a crash leaves the previous checkpoint intact.
#pragma once

#include <cstdint>
#include <string>

#include "nn/io/tensor_file.h"

namespace cullnet::pipeline {

struct TrainCounters {
  int64_t epoch = 0;      // the epoch in progress (0-based)
  int64_t batch = 0;      // the next batch of that epoch to run
  int64_t iteration = 0;  // optimiser steps taken so far
  uint64_t seed = 0;      // the run's seed
  std::string kind;       // "kpn" or "cullnet": which trainer wrote it
};

// Metadata keys: train/kind, train/epoch, train/batch, train/iteration, train/seed.
void write_counters(nn::TensorFile& file, const TrainCounters& counters);
// Throws nn::FormatError naming `source` when a key is missing or not a number, or when
// the kind differs from `expected_kind`.
TrainCounters read_counters(const nn::TensorFile& file, const std::string& source,
                            const std::string& expected_kind);

}  // namespace cullnet::pipeline
