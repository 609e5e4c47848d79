// `cullnet forward --weights W --input X --output Y`: runs the network of a weights file
// (either kind, rebuilt from its metadata) in inference mode on the tensor named "input"
// of X and writes every output tensor to Y: the tool for cross-checking a port against
// another framework.
#include <cstdio>
#include <memory>
#include <string>

#include "commands.h"
#include "nn/io/tensor_file.h"
#include "nn/models/network_file.h"

namespace cullnet::app {

namespace {

struct ForwardOptions {
  std::string weights, input, output;
  bool reference = false;
};

void run_forward(const ForwardOptions& o) {
  nn::models::LoadedNetwork net = nn::models::load_network(o.weights);
  if (net.kpn) net.kpn->set_use_reference(o.reference);
  if (net.cullnet) net.cullnet->set_use_reference(o.reference);
  const nn::TensorFile in = nn::load_tensor_file(o.input);
  const nn::Tensor* x = in.find("input");
  if (!x) {
    std::string names;
    for (const auto& [n, t] : in.tensors) names += (names.empty() ? "" : ", ") + n;
    throw nn::FormatError(o.input + ": no tensor named 'input' (it holds: " +
                          (names.empty() ? "nothing" : names) + ")");
  }
  nn::TensorFile out;
  // No "arch" key: that marks a weights file, and this one holds outputs only.
  out.metadata = {{"network", net.arch()}, {"weights", o.weights}, {"input", o.input}};
  for (const auto& [name, t] : net.forward(*x, o.input)) out.tensors.emplace_back(name, *t);
  nn::save_tensor_file(o.output, out);
  std::printf("forward: %s on %s %s ->", net.arch().c_str(), o.input.c_str(),
              x->shape().str().c_str());
  for (const auto& [name, t] : out.tensors)
    std::printf(" %s %s", name.c_str(), t.shape().str().c_str());
  std::printf(" -> %s\n", o.output.c_str());
}

}  // namespace

void add_forward_command(CLI::App& app) {
  auto o = std::make_shared<ForwardOptions>();
  CLI::App* cmd =
      app.add_subcommand("forward", "Run a network on a tensor file and write every output tensor");
  cmd->add_option("--weights", o->weights, "Network weights file (.cnt)")->required();
  cmd->add_option("--input", o->input, "Tensor file with a tensor named 'input' (N, C, S, S)")
      ->required();
  cmd->add_option("--output", o->output, "Tensor file to write the outputs to")->required();
  cmd->add_flag("--reference", o->reference, "Use the plain reference loops of every layer");
  cmd->callback([o]() { run_forward(*o); });
}

}  // namespace cullnet::app
