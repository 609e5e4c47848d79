// `cullnet info FILE`: what a tensor file holds. For a network weights file: the
// architecture, hyper-parameters, parameter count, FLOPs at its input size and output
// shapes (nn/models/network_info.h). For any other tensor file: its metadata and tensors.
// `cullnet info --arch kpn|cullnet [...]` describes a network built from options instead.
// Every form ends with the process-wide switches (nn/switches.h): the value in force of
// each and where it came from; `cullnet info` alone prints only them.
#include <cstdio>
#include <memory>
#include <string>

#include "commands.h"
#include "nn/io/tensor_file.h"
#include "nn/models/network_info.h"
#include "nn/switches.h"

namespace cullnet::app {

namespace {

struct InfoOptions {
  std::string file;
  std::string arch;
  nn::models::KpnConfig kpn;
  nn::models::CullNetConfig cullnet;
  double width = 1.0;
  int64_t input_size = 0;  // 0: the network's default
};

void print_plain_file(const std::string& path, const nn::TensorFile& f) {
  std::printf("tensor file %s (no network arch)\nmetadata:\n", path.c_str());
  for (const auto& [k, v] : f.metadata) std::printf("  %s = %s\n", k.c_str(), v.c_str());
  std::printf("tensors (%zu):\n", f.tensors.size());
  for (const auto& [name, t] : f.tensors)
    std::printf("  %s %s\n", name.c_str(), t.shape().str().c_str());
}

// "  CULLNET_GEMM       = eigen (default; one of eigen, eigen_product)", one line a switch.
void print_switches() {
  std::printf("switches:\n");
  for (const nn::Switch* s : nn::all_switches()) {
    std::string values;
    for (const std::string& v : s->values()) values += (values.empty() ? "" : ", ") + v;
    std::printf("  %-18s = %s (%s; one of %s)\n", s->variable().c_str(), s->value().c_str(),
                nn::to_string(s->source()), values.c_str());
  }
}

void describe(const InfoOptions& o) {
  using namespace nn::models;
  LoadedNetwork net;
  if (!o.file.empty()) {
    if (!o.arch.empty()) throw std::invalid_argument("info: give FILE or --arch, not both");
    const nn::TensorFile f = nn::load_tensor_file(o.file);
    if (!f.metadata.count("arch")) {
      print_plain_file(o.file, f);
      return;
    }
    net = load_network(o.file);
  } else if (o.arch == "kpn") {
    KpnConfig c = o.kpn;
    c.width = o.width;
    if (o.input_size) c.input_size = o.input_size;
    net.kpn = std::make_unique<KeypointProposalNet>(c);
    net.metadata = net.kpn->metadata();
  } else if (o.arch == "cullnet") {
    CullNetConfig c = o.cullnet;
    c.width = o.width;
    if (o.input_size) c.input_size = o.input_size;
    net.cullnet = std::make_unique<CullNetResNet>(c);
    net.metadata = net.cullnet->metadata();
  } else {
    throw std::invalid_argument("info: give a FILE, or --arch kpn or --arch cullnet");
  }
  std::fputs(describe_network(net).c_str(), stdout);
}

void run_info(const InfoOptions& o) {
  // The switches first, so that a bad value is reported before any work.
  for (const nn::Switch* s : nn::all_switches()) s->index();
  if (!o.file.empty() || !o.arch.empty()) describe(o);
  print_switches();
}

}  // namespace

void add_info_command(CLI::App& app) {
  auto o = std::make_shared<InfoOptions>();
  CLI::App* cmd = app.add_subcommand(
      "info",
      "Describe a tensor file (a network's architecture, parameters and FLOPs) and the "
      "switches in force");
  cmd->add_option("file", o->file, "Weights or tensor file (.cnt)");
  cmd->add_option("--arch", o->arch, "Describe a network built from options: kpn or cullnet")
      ->check(CLI::IsMember({"kpn", "cullnet"}));
  cmd->add_option("--width", o->width, "With --arch: channel width multiplier")
      ->capture_default_str();
  cmd->add_option("--input-size", o->input_size, "With --arch: input size (default 416 / 112)");
  cmd->add_option("--keypoints", o->kpn.keypoints, "With --arch kpn: keypoints n")
      ->capture_default_str();
  cmd->add_option("--classes", o->kpn.classes, "With --arch kpn: classes c")->capture_default_str();
  cmd->add_option("--channels-per-group", o->cullnet.channels_per_group,
                  "With --arch cullnet: GroupNorm channels per group")
      ->capture_default_str();
  cmd->add_option("--in-channels", o->cullnet.in_channels, "With --arch cullnet: input channels")
      ->capture_default_str();
  cmd->callback([o]() { run_info(*o); });
}

}  // namespace cullnet::app
