// Each sub-command of the `cullnet` program lives in its own cmd_<name>.cpp and adds
// itself to the CLI11 app here. A command's callback throws on failure; main() prints
// the message and exits 1.
#pragma once

#include <CLI/CLI.hpp>

namespace cullnet::app {

void add_train_kpn_command(CLI::App& app);   // cmd_train_kpn.cpp
void add_bias_command(CLI::App& app);        // cmd_bias.cpp
void add_eval_command(CLI::App& app);        // cmd_eval.cpp
void add_train_cull_command(CLI::App& app);  // cmd_train_cull.cpp
void add_infer_command(CLI::App& app);       // cmd_infer.cpp
void add_info_command(CLI::App& app);
void add_forward_command(CLI::App& app);
void add_convert_darknet_command(CLI::App& app);
void add_synth_command(CLI::App& app);  // cmd_synth.cpp

}  // namespace cullnet::app
