// `cullnet convert-darknet IN.weights OUT.cnt [--layers N]`: reads a Darknet .weights
// file (e.g. the ImageNet-pretrained darknet53.conv.74) into a KPN and writes the whole
// network as a weights file: the convolutions the file holds come from it, the rest
// keeps the seeded initialisation. nn/models/darknet_weights.h describes the format.
#include <cstdio>
#include <memory>
#include <string>

#include "commands.h"
#include "nn/models/darknet_weights.h"
#include "nn/models/network_file.h"

namespace cullnet::app {

namespace {

struct ConvertOptions {
  std::string in, out;
  int layers = -1;
  uint64_t seed = 0;
  nn::models::KpnConfig kpn;
};

void run_convert(const ConvertOptions& o) {
  using namespace nn::models;
  KeypointProposalNet net(o.kpn);
  net.init(o.seed);
  const DarknetLoadResult r = load_darknet_weights(o.in, net, o.layers);
  save_network(
      o.out, net,
      {{"darknet_source", o.in},
       {"darknet_convs", std::to_string(r.convs_loaded)},
       {"darknet_version", std::to_string(r.header.major) + "." + std::to_string(r.header.minor) +
                               "." + std::to_string(r.header.revision)},
       {"darknet_seen", std::to_string(r.header.seen)}});
  std::printf(
      "convert-darknet: %s (version %d.%d.%d, %lld-byte header, seen %lld): %d convs, cfg "
      "layers 0..%d%s -> %s\n",
      o.in.c_str(), r.header.major, r.header.minor, r.header.revision,
      static_cast<long long>(r.header.bytes()), static_cast<long long>(r.header.seen),
      r.convs_loaded, r.last_layer,
      r.trailing_bytes ? (", " + std::to_string(r.trailing_bytes) + " bytes ignored").c_str() : "",
      o.out.c_str());
}

}  // namespace

void add_convert_darknet_command(CLI::App& app) {
  auto o = std::make_shared<ConvertOptions>();
  CLI::App* cmd = app.add_subcommand(
      "convert-darknet", "Convert Darknet .weights (e.g. darknet53.conv.74) to a KPN weights file");
  cmd->add_option("in", o->in, "Darknet .weights file")->required();
  cmd->add_option("out", o->out, "KPN weights file to write (.cnt)")->required();
  cmd->add_option("--layers", o->layers,
                  "Conv layers to read (default: every whole layer the file holds)");
  cmd->add_option("--keypoints", o->kpn.keypoints, "KPN keypoints n")->capture_default_str();
  cmd->add_option("--classes", o->kpn.classes, "KPN classes c")->capture_default_str();
  cmd->add_option("--input-size", o->kpn.input_size, "KPN input size")->capture_default_str();
  cmd->add_option("--width", o->kpn.width, "KPN width multiplier (1.0 for Darknet's files)")
      ->capture_default_str();
  cmd->add_option("--seed", o->seed, "Seed of the layers the file does not hold")
      ->capture_default_str();
  cmd->callback([o]() { run_convert(*o); });
}

}  // namespace cullnet::app
