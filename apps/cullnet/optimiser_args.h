// The trainers' --optimizer option (nn/optim/sgd.h), shared by train-kpn and train-cull.
#pragma once

#include <CLI/CLI.hpp>
#include <memory>
#include <string>

#include "nn/optim/sgd.h"

namespace cullnet::app {

// Adds --optimizer (sgd | adam, default `initial`) to `cmd`; the returned string holds
// the choice once CLI11 has parsed it (nn::parse_optimiser_algorithm reads it).
inline std::shared_ptr<std::string> add_optimiser_option(CLI::App* cmd,
                                                         nn::OptimiserAlgorithm initial) {
  auto choice = std::make_shared<std::string>(nn::to_string(initial));
  cmd->add_option("--optimizer", *choice,
                  "sgd (the paper's; momentum below) or adam (momentum is then beta1, beta2 "
                  "0.999)")
      ->check(CLI::IsMember({"sgd", "adam"}))
      ->capture_default_str();
  return choice;
}

}  // namespace cullnet::app
