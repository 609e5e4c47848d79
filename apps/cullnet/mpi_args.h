// Command-line options of data-parallel training (pipeline/distributed.h), shared by
// train-kpn and train-cull: the watchdog timeout and the gradient bucket size.
#pragma once

#include <CLI/CLI.hpp>
#include <cstdint>

#include "pipeline/distributed.h"

namespace cullnet::app {

struct MpiArgs {
  double timeout_s = pipeline::CommunicatorOptions{}.timeout_s;
  double bucket_mib = static_cast<double>(pipeline::CommunicatorOptions{}.bucket_bytes) / (1 << 20);
  bool per_tensor = false;

  pipeline::CommunicatorOptions options() const {
    pipeline::CommunicatorOptions o;
    o.timeout_s = timeout_s;
    o.bucket_bytes = static_cast<int64_t>(bucket_mib * (1 << 20));
    o.bucketed = !per_tensor;
    return o;
  }
};

inline void add_mpi_options(CLI::App* cmd, MpiArgs& a) {
  cmd->add_option("--mpi-timeout", a.timeout_s,
                  "Under mpirun: seconds a collective may wait for the other ranks before the "
                  "job fails (<= 0: wait forever)")
      ->capture_default_str();
  cmd->add_option("--mpi-bucket-mb", a.bucket_mib,
                  "Under mpirun: gradient bucket size in MiB (smaller tensors are packed)")
      ->capture_default_str();
  cmd->add_flag("--mpi-per-tensor", a.per_tensor,
                "Under mpirun: one allreduce per tensor (the reference path) instead of buckets");
}

}  // namespace cullnet::app
